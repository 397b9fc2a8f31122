"""Anchor coverage: how many ground-truth planes have an anchor that fits them (IoU >= 0.5), per anchor variant.

    .venv/bin/python bench/bench_anchors.py --config planesegnet_lite \\
        --data synth=/work/data/val_1pct.json --data tum=/work/data/labels_tum_fr1_rpy/annotations_train.json
    .venv/bin/python bench/bench_anchors.py --config planesegnet_lite --min-area 0.01 --json \\
        --variant spo=2,ar=1:0.5:2 --data 7scenes=/work/data/labels_7scenes/annotations.json

For each dataset the ground-truth boxes (crowd / ignore regions left out) are mapped into the network input by
the letterbox of inference (``ops.letterbox``: resized at the top-left, as training without augmentation does),
planes under ``--min-area`` of the image or under the config's ``train.min_instance_area_px`` at the input are left
out (they are not targets). Then, with the matching of training (``losses.matching.match_anchors``, pos IoU 0.5,
no forced anchors):

- covered (%):      planes whose best anchor has IoU >= 0.5 (the rest are learnt only from their forced anchor)
- median positives: anchors assigned to a plane (IoU >= 0.5 and it is that anchor's best plane), median over planes
- p10 best IoU:     10th percentile over planes of the best anchor IoU

Cost of a variant: anchors per location (k), anchors in total, and the GFLOP of the head's prediction convs
(3x3 convs from the head width to k·(4 + classes + 1 + prototypes) outputs at every P3-P7 location), the part of
the network that grows with k; the rest of the network does not change.

A variant is ``spo=S,ar=A:B:...[,ref=R]`` (scales per octave, aspect ratios w/h, anchor reference size).
Default variants: spo 1/2/3 x aspect ratio sets {1, 1/2, 2}, + {1/3, 3}, + {1/3, 3, 1/4, 4}, at the config's
anchor reference or at each of ``--refs`` (anchor sizes are scaled by min(input H, W) / reference: at 320x240 the
lite config's 550 makes them 0.44x YOLACT's, i.e. 1.3 strides instead of 3; reference 240 keeps YOLACT's sizes).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.config import load_config  # noqa: E402
from planesegnet.losses.matching import match_anchors  # noqa: E402
from planesegnet.model.anchors import generate_anchors  # noqa: E402
from planesegnet.model.network import PlaneSegModel  # noqa: E402
from planesegnet.ops.boxes import box_iou, cxcywh_to_xyxy  # noqa: E402
from planesegnet.ops.letterbox import Letterbox  # noqa: E402
from planesegnet.utils.io import read_json  # noqa: E402

ASPECT_SETS = {"3": (1.0, 0.5, 2.0), "5": (1.0, 0.5, 2.0, 1 / 3, 3.0), "7": (1.0, 0.5, 2.0, 1 / 3, 3.0, 0.25, 4.0)}


@dataclass(frozen=True)
class Variant:
    scales_per_octave: int
    aspect_ratios: tuple
    reference: int

    @property
    def name(self) -> str:
        ar = ":".join(_fmt_ratio(a) for a in self.aspect_ratios)
        return f"spo={self.scales_per_octave},ar={ar},ref={self.reference}"

    @property
    def per_location(self) -> int:
        return self.scales_per_octave * len(self.aspect_ratios)


def _fmt_ratio(a: float) -> str:
    if a >= 1:
        return f"{a:g}"
    return f"1/{1 / a:g}"


def parse_variant(text: str, default_reference: int) -> Variant:
    fields = dict(part.split("=", 1) for part in text.split(","))
    spo = int(fields.get("spo", 1))
    ar = tuple(float(eval_ratio(x)) for x in fields.get("ar", "1:0.5:2").split(":"))
    return Variant(spo, ar, int(fields.get("ref", default_reference)))


def eval_ratio(text: str) -> float:
    if "/" in text:
        num, den = text.split("/")
        return float(num) / float(den)
    return float(text)


def load_boxes(path: Path, input_size: tuple[int, int], *, min_area: float, min_input_px: int) -> list[np.ndarray]:
    """Per image: (N, 4) xyxy ground-truth boxes in network-input pixels (non-crowd, large enough)."""
    data = read_json(path)
    per_image = {img["id"]: [] for img in data["images"]}
    sizes = {img["id"]: (img["height"], img["width"]) for img in data["images"]}
    for a in data["annotations"]:
        if a.get("iscrowd", 0) or a["image_id"] not in per_image:
            continue
        h, w = sizes[a["image_id"]]
        if a["area"] < min_area * h * w:
            continue
        lb = Letterbox.fit(h, w, *input_size)
        if a["area"] * lb.scale_x * lb.scale_y < min_input_px:
            continue
        x, y, bw, bh = a["bbox"]
        per_image[a["image_id"]].append([x * lb.scale_x, y * lb.scale_y, (x + bw) * lb.scale_x,
                                         (y + bh) * lb.scale_y])
    return [np.asarray(v, np.float32).reshape(-1, 4) for v in per_image.values()]


def coverage(boxes_per_image: list[np.ndarray], anchors_xyxy: torch.Tensor, pos_iou: float, neg_iou: float) -> dict:
    best, positives = [], []
    for boxes in boxes_per_image:
        if len(boxes) == 0:
            continue
        iou = box_iou(torch.from_numpy(boxes), anchors_xyxy)  # (G, A)
        best.append(iou.max(dim=1).values.numpy())
        matched = match_anchors(iou, pos_iou=pos_iou, neg_iou=neg_iou, force_best=False)
        counts = torch.bincount(matched[matched >= 0], minlength=len(boxes)).numpy()
        positives.append(counts)
    best = np.concatenate(best) if best else np.zeros(0)
    positives = np.concatenate(positives) if positives else np.zeros(0)
    return {"planes": int(len(best)), "covered_pct": round(100.0 * float((best >= pos_iou).mean()), 1) if len(best)
            else None, "median_positives": float(np.median(positives)) if len(best) else None,
            "p10_best_iou": round(float(np.percentile(best, 10)), 3) if len(best) else None}


def prediction_gflop(feature_sizes, head_channels: int, per_location: int, num_classes: int, k: int) -> float:
    cells = sum(h * w for h, w in feature_sizes)
    outputs = per_location * (4 + num_classes + 1 + k)
    return 2.0 * 9 * head_channels * outputs * cells / 1e9


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="planesegnet_lite", help="model config (name or YAML)")
    ap.add_argument("--data", action="append", required=True, metavar="NAME=A.json",
                    help="a COCO annotation file to measure, repeatable")
    ap.add_argument("--variant", action="append", default=None, metavar="spo=S,ar=A:B[,ref=R]",
                    help="anchor variant, repeatable (default: spo 1/2/3 x 3/5/7 aspect ratios)")
    ap.add_argument("--refs", default=None, metavar="R,R,...",
                    help="default variants at these anchor reference sizes (default: the config's)")
    ap.add_argument("--min-area", type=float, default=0.01, help="planes below this image fraction are left out")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    m = cfg.model
    input_size = (m.input.height, m.input.width)
    feature_sizes = PlaneSegModel.feature_sizes(None, *input_size)  # conv arithmetic only (uses no weights)
    min_px = int(getattr(cfg.train, "min_instance_area_px", 16))
    if args.variant:
        variants = [parse_variant(v, m.head.anchor_reference) for v in args.variant]
    else:
        refs = [int(r) for r in args.refs.split(",")] if args.refs else [m.head.anchor_reference]
        variants = [Variant(s, ASPECT_SETS[a], r) for r in refs for s in (1, 2, 3) for a in ("3", "5", "7")]
    current = Variant(m.head.scales_per_octave, tuple(m.head.aspect_ratios), m.head.anchor_reference)
    datasets = {}
    for item in args.data:
        name, _, path = item.partition("=")
        datasets[name] = load_boxes(Path(path), input_size, min_area=args.min_area, min_input_px=min_px)
    rows = []
    for v in variants:
        anchors = generate_anchors(feature_sizes, image_size=input_size, sizes=m.head.anchor_sizes,
                                   scales_per_octave=v.scales_per_octave, aspect_ratios=v.aspect_ratios,
                                   reference=v.reference)
        xyxy = cxcywh_to_xyxy(anchors)
        row = {"variant": v.name, "config_default": v == current, "per_location": v.per_location,
               "anchors": int(len(anchors)),
               "pred_gflop": round(prediction_gflop(feature_sizes, m.head.channels, v.per_location, m.num_classes,
                                                    m.protonet.num_prototypes), 3),
               "data": {name: coverage(boxes, xyxy, cfg.train.loss.pos_iou, cfg.train.loss.neg_iou)
                        for name, boxes in datasets.items()}}
        rows.append(row)
        if not (args.json or args.markdown):
            cells = "  ".join(f"{n}: {d['covered_pct']}% / {d['median_positives']:g} / {d['p10_best_iou']}"
                              for n, d in row["data"].items())
            print(f"{v.name:<40} k={v.per_location:<2} A={row['anchors']:<6} {row['pred_gflop']:.3f} GFLOP  {cells}",
                  flush=True)
    if args.markdown:
        names = list(datasets)
        print("| anchor reference | scales / octave | aspect ratios (w/h) | anchors / location | anchors | "
              "prediction GFLOP | " + " | ".join(f"{n}: covered % / median positives" for n in names) + " |")
        print("|" + "---|" * (6 + len(names)))
        for v, row in zip(variants, rows):
            ar = ", ".join(_fmt_ratio(a) for a in v.aspect_ratios)
            mark = " (config)" if row["config_default"] else ""
            print(f"| {v.reference}{mark} | {v.scales_per_octave} | {ar} | {v.per_location} | {row['anchors']:,} | "
                  f"{row['pred_gflop']:.2f} | " + " | ".join(
                      f"{row['data'][n]['covered_pct']:.1f} / {row['data'][n]['median_positives']:g}" for n in names)
                  + " |")
        print("planes: " + ", ".join(f"{n} {sum(len(b) for b in boxes):,}" for n, boxes in datasets.items()))
    if args.json:
        print(json.dumps({"config": args.config, "input": list(input_size), "min_area": args.min_area,
                          "planes": {n: sum(len(b) for b in boxes) for n, boxes in datasets.items()},
                          "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
