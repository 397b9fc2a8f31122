"""Reports of ``planeseg eval`` and ``planeseg stats``: the JSON object, a console table, a per-image CSV and PNG
plots (matplotlib's object API on the Agg canvas: no display, no global pyplot state)."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..utils.io import atomic_path, write_bytes_atomic


# ---------------------------------------------------------------------------------------------- eval
def build_eval_report(metrics: dict, *, images: int, meta: Optional[dict] = None,
                      failed_images: Sequence = ()) -> dict:
    """The ``planeseg eval --json`` object from merged evaluator output (DESIGN.md keys first).

    AP values are percentages (0-100) as in the paper and detectron2; VOI is in bits; RI and SC in [0, 1].
    """
    box, mask, seg = metrics.get("box", {}), metrics.get("mask", {}), metrics.get("seg", {})
    speed = metrics.get("speed", {})
    report = {
        "box_AP50": box.get("AP50"), "mask_AP50": mask.get("AP50"),
        "box_AP": box.get("AP"), "mask_AP": mask.get("AP"),
        "box_AP75": box.get("AP75"), "mask_AP75": mask.get("AP75"),
        "VOI": seg.get("VOI", {}), "RI": seg.get("RI", {}), "SC": seg.get("SC", {}),
        "fps": speed.get("fps"), "images": images,
        "pixel_conventions": seg.get("conventions", {}),
        "seg_score_threshold": seg.get("score_threshold"),
        "ap_units": "percent",
        "failed_images": [{"image_id": i, "error": msg} for i, msg in failed_images],
        "warnings": list(metrics.get("warnings", [])),
        "metrics": {k: v for k, v in metrics.items() if k not in ("warnings", "pr")},
        "pr_curve": metrics.get("pr"),
    }
    report.update(meta or {})
    return report


def _fmt(value, digits: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return f"{value:.{digits}f}"


def format_eval_table(report: dict) -> str:
    """Readable console table: AP block, then VOI/RI/SC per named pixel convention, then speed."""
    lines = [f"images evaluated: {report['images']}"]
    lines.append("")
    lines.append(f"{'':8}{'AP50':>8}{'AP75':>8}{'AP':>8}   (COCOeval, %, AP = AP@[.5:.95])")
    for key in ("box", "mask"):
        lines.append(f"{key:8}{_fmt(report[f'{key}_AP50'], 2):>8}{_fmt(report[f'{key}_AP75'], 2):>8}"
                     f"{_fmt(report[f'{key}_AP'], 2):>8}")
    conventions = list(report.get("pixel_conventions", {}))
    if conventions:
        lines.append("")
        threshold = report.get("seg_score_threshold")
        lines.append(f"{'pixels':14}{'VOI':>8}{'RI':>8}{'SC':>8}   (VOI in bits, lower is better; "
                     f"predictions with score > {_fmt(threshold, 2)})")
        for c in conventions:
            lines.append(f"{c:14}{_fmt(report['VOI'].get(c), 3):>8}{_fmt(report['RI'].get(c), 3):>8}"
                         f"{_fmt(report['SC'].get(c), 3):>8}")
        for c in conventions:
            lines.append(f"  {c}: {report['pixel_conventions'][c]}")
    lines.append("")
    speed = report.get("metrics", {}).get("speed", {})
    if report.get("fps") is not None:
        lines.append(f"speed: {report['fps']:.2f} FPS ({_fmt(speed.get('ms_median'), 1)} ms median per image, "
                     f"{speed.get('images_timed')} images timed)")
    else:
        lines.append("speed: n/a (scored from a results file)")
    for w in report.get("warnings", []):
        lines.append(f"warning: {w}")
    if report.get("failed_images"):
        lines.append(f"failed images (left out of every metric): {len(report['failed_images'])}")
    return "\n".join(lines)


def write_csv_atomic(path, rows: Sequence[dict]) -> None:
    """Rows (dicts) -> CSV; columns in order of first appearance, empty cells for missing / None values."""
    columns: list[str] = []
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None else (f"{v:.6g}" if isinstance(v, float) else v))
                         for k, v in row.items()})
    write_bytes_atomic(path, buffer.getvalue().encode())


def _new_figure(width_in: float = 6.0, height_in: float = 4.5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save_figure(fig, path) -> None:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")


def plot_pr_curves(path, pr: dict, *, report: Optional[dict] = None, title: str = "plane") -> None:
    """Precision-recall curves (COCOeval's 101-point interpolated precision) for box and mask at IoU 0.5 and 0.75."""
    fig = _new_figure()
    ax = fig.add_subplot(1, 1, 1)
    recall = np.asarray(pr["recall"], dtype=np.float64)
    styles = {"box": "tab:blue", "mask": "tab:orange"}
    for key, color in styles.items():
        for iou, dash in (("50", "-"), ("75", "--")):
            values = pr.get(f"{key}_precision_{iou}")
            if values is None:
                continue
            precision = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
            ap = None if report is None else report.get(f"{key}_AP{iou}")
            label = f"{key} IoU 0.{iou}" + (f" (AP {ap:.1f})" if ap is not None else "")
            ax.plot(recall, precision, dash, color=color, label=label, linewidth=1.6)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision (interpolated)")
    ax.set_title(f"Precision-recall, {title} (COCOeval, 100 detections/image)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    _save_figure(fig, path)


# ---------------------------------------------------------------------------------------------- stats
def format_stats_table(stats: dict, *, source: str) -> str:
    """Table I for one annotation file, plus the counts behind each percentage."""
    rows = [
        ("Overlap (%)", stats["overlap_frames_pct"], f"{stats['frames_with_overlap']} / {stats['images']} frames"),
        ("IoU 25-50 (%)", stats["iou_25_50_pct"],
         f"{stats['pairs_iou_25_50']} / {stats['overlapping_pairs']} overlapping pairs"),
        ("IoU >= 50 (%)", stats["iou_ge_50_pct"],
         f"{stats['pairs_iou_ge_50']} / {stats['overlapping_pairs']} overlapping pairs"),
        ("Large (%)", stats["large_pct"], f"{stats['large_instances']} / {stats['instances']} instances "
                                          f"(> {stats['large_fraction'] * 100:g} % of the frame)"),
        ("planes / image", stats["planes_per_image"], f"{stats['instances']} / {stats['images']}"),
    ]
    lines = [f"dataset statistics of {source} (the paper's Table I)", ""]
    for name, value, detail in rows:
        lines.append(f"{name:16}{_fmt(value, 2):>8}   {detail}")
    lines.append("")
    lines.append("overlapping pair = two boxes of one image with IoU > 0")
    return "\n".join(lines)


def plot_histogram(path, values: np.ndarray, *, bins: np.ndarray, title: str, xlabel: str,
                   marks: Sequence[tuple[float, str]] = ()) -> None:
    """Histogram of ``values`` as a percentage of their count, with labelled dotted lines at ``marks``
    ((x, label) pairs)."""
    fig = _new_figure()
    ax = fig.add_subplot(1, 1, 1)
    values = np.asarray(values, dtype=np.float64)
    if values.size:
        weights = np.full(values.shape, 100.0 / values.size)
        ax.hist(np.clip(values, bins[0], bins[-1]), bins=bins, weights=weights, color="tab:blue",
                edgecolor="white")
    else:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    for m, text in marks:
        ax.axvline(m, color="tab:red", linestyle=":", linewidth=1.2)
        ax.annotate(text, xy=(m, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                    textcoords="offset points", color="tab:red", fontsize=8)
    ax.set_xlim(bins[0], bins[-1])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("share (%)")
    ax.set_title(f"{title} (n = {values.size})")
    ax.grid(True, axis="y", alpha=0.3)
    _save_figure(fig, path)


def plot_statistics(out_dir, *, instance_size_fractions: np.ndarray, overlap_ious: np.ndarray,
                    large_fraction: float) -> list[Path]:
    """instance_sizes.png and pair_iou.png in ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    sizes_path, iou_path = out_dir / "instance_sizes.png", out_dir / "pair_iou.png"
    plot_histogram(sizes_path, np.asarray(instance_size_fractions) * 100.0, bins=np.linspace(0, 100, 41),
                   title="Instance size", xlabel="mask area (% of the frame)",
                   marks=[(large_fraction * 100, f"large > {large_fraction * 100:g} %")])
    plot_histogram(iou_path, overlap_ious, bins=np.linspace(0, 1, 41),
                   title="Box IoU of overlapping pairs (IoU > 0)", xlabel="box IoU",
                   marks=[(0.25, "0.25"), (0.5, "0.5")])
    return [sizes_path, iou_path]
