"""Training labels against exact plane ground truth: what the label rules (planesegnet/labelling/training_labels.py)
make of the labeller's planes, on synthetic RGB-D frames whose sensor loses depth as a Kinect does (near range,
black and glossy materials, grazing angles, edges, blobs: planesegnet/synth/sensor.py).

    .venv/bin/python bench/bench_training_labels.py                        # 30 frames 640x480, grow ΔE 10
    .venv/bin/python bench/bench_training_labels.py --frames 60 --grow 8,12,16 --json

For each rule set (the default rules, then ``grow_no_depth`` = each --grow value) and each ground-truth plane
covering at least --min-area of the image (COCO's convention: IoU over all pixels, with and without depth):
- recall: share of the planes matched one-to-one (greedy by IoU) by a training-label plane at mask IoU >= 0.5;
- mean IoU: of each plane with its best training-label plane;
- grown: pixels the rule added to the labels (% of all pixels), and its precision: the share of them that lie on
  the ground-truth plane the grown label plane overlaps most;
- no-depth ignore on planes: % of the ground-truth plane pixels that the labels call ``no_depth`` ignore.
Ground truth: ``render_scene(seed, merge_coplanar=True)`` (coplanar faces that touch are one plane, as the depth
labeller labels them).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def match(gt: np.ndarray, ids: list, masks: list) -> tuple[int, list, list]:
    """gt (H, W) int labels, ids: the plane ids to score, masks: label planes -> (one-to-one matches at IoU
    >= 0.5, best IoU of each plane, index of the plane each label mask overlaps most or -1)."""
    g = np.stack([gt == i for i in ids]).reshape(len(ids), -1).astype(np.float32) if ids else np.zeros((0, gt.size))
    p = np.stack(masks).reshape(len(masks), -1).astype(np.float32) if masks else np.zeros((0, gt.size))
    inter = g @ p.T
    iou = inter / np.maximum(g.sum(1)[:, None] + p.sum(1)[None] - inter, 1)
    pairs = sorted(((iou[a, b], a, b) for a in range(len(ids)) for b in range(len(masks)) if iou[a, b] >= 0.5),
                   reverse=True)
    used_g, used_p = set(), set()
    for _, a, b in pairs:
        if a not in used_g and b not in used_p:
            used_g.add(a)
            used_p.add(b)
    best = iou.max(1).tolist() if len(masks) else [0.0] * len(ids)
    owner = [int(np.argmax(inter[:, b])) if len(ids) and inter[:, b].max() > 0 else -1 for b in range(len(masks))]
    return len(used_g), best, owner


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--size", default="640x480")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-area", type=float, default=0.01)
    p.add_argument("--grow", default="10", help="comma-separated grow_no_depth values (ΔE) to compare with off")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    from planesegnet.data.rgbd import Intrinsics
    from planesegnet.labelling.ndt_ransac import NDTRansacParams, frame_rng, segment_planes
    from planesegnet.labelling.training_labels import TrainingLabelRules, frame_training_labels
    from planesegnet.synth import render_scene

    width, height = (int(v) for v in args.size.lower().split("x"))
    settings = [0.0] + [float(v) for v in args.grow.split(",") if v]
    acc = {s: {"planes": 0, "matched": 0, "iou": [], "grown": 0, "grown_right": 0, "nodepth_on_planes": 0,
               "plane_px": 0, "pixels": 0, "ms": []} for s in settings}
    min_px = int(np.ceil(0.002 * width * height))
    for seed in range(args.seed, args.seed + args.frames):
        f = render_scene(seed, width, height, min_instance_pixels=min_px, merge_coplanar=True)
        k = Intrinsics.from_any(f.intrinsics, width=width, height=height)
        seg = segment_planes(f.depth, k, NDTRansacParams(), rng=frame_rng(0, f"synth_{seed}"), rgb=f.rgb)
        gt = f.labels.astype(np.int64)
        areas = np.bincount(gt.ravel())
        ids = [i for i in range(1, len(areas)) if areas[i] >= args.min_area * gt.size]
        label_map = seg.labels.astype(np.uint16)
        base: dict = {}  # the default rules' planes: settings[0] is off
        for s in settings:
            t0 = time.perf_counter()
            lab = frame_training_labels(label_map, f.depth > 0, TrainingLabelRules(grow_no_depth=s), rgb=f.rgb,
                                        equations=list(seg.planes), intrinsics=k)
            a = acc[s]
            a["ms"].append(1000 * (time.perf_counter() - t0))
            if s == 0:
                base = dict(lab.planes)
            masks = [m for _, m in lab.planes]
            n, best, owner = match(gt, ids, masks)
            a["planes"] += len(ids)
            a["matched"] += n
            a["iou"] += best
            for (inst, m), o in zip(lab.planes, owner):
                added = m & ~base[inst]  # what the grow rule added (none with the default rules)
                a["grown"] += int(added.sum())
                if o >= 0:
                    a["grown_right"] += int((added & (gt == ids[o])).sum())
            nd = lab.ignore.get("no_depth")
            on_planes = np.isin(gt, ids)
            a["plane_px"] += int(on_planes.sum())
            a["nodepth_on_planes"] += int((nd & on_planes).sum()) if nd is not None else 0
            a["pixels"] += gt.size
    rows = []
    for s in settings:
        a = acc[s]
        rows.append({"grow_no_depth": s, "planes": a["planes"], "recall": 100 * a["matched"] / max(a["planes"], 1),
                     "mean_iou": float(np.mean(a["iou"])) if a["iou"] else 0.0,
                     "grown_pct": 100 * a["grown"] / max(a["pixels"], 1),
                     "grown_precision": 100 * a["grown_right"] / a["grown"] if a["grown"] else None,
                     "nodepth_ignore_on_planes_pct": 100 * a["nodepth_on_planes"] / max(a["plane_px"], 1),
                     "median_ms": float(np.median(a["ms"]))})
    if args.json:
        print(json.dumps({"frames": args.frames, "size": args.size, "seed": args.seed, "rows": rows}, indent=2))
        return 0
    print(f"{args.frames} synthetic frames {args.size} from seed {args.seed}, planes >= {args.min_area:g} of the image")
    print("| grow_no_depth (ΔE) | planes | recall @ IoU 0.5 | mean IoU | grown (% of pixels) | grown precision | "
          "no-depth ignore on planes | rules ms |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        prec = "–" if r["grown_precision"] is None else f"{r['grown_precision']:.1f} %"
        setting = "off" if r["grow_no_depth"] == 0 else f"{r['grow_no_depth']:g}"
        print(f"| {setting} | {r['planes']} | "
              f"{r['recall']:.1f} % | {r['mean_iou']:.3f} | {r['grown_pct']:.2f} % | {prec} | "
              f"{r['nodepth_ignore_on_planes_pct']:.2f} % | {r['median_ms']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
