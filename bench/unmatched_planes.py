"""Why the ground-truth planes of a label file are not matched: each plane (iscrowd 0) gets one reason, judged on
the model's detections with score >= --score (COCO AP counts every detection, so the default is low).

    python bench/unmatched_planes.py /work/data/labels_7scenes_fov/training_labels.json [--model FILE] \
        [--every 4] [--score 0.05]

Reasons, first that applies:
  matched                    a detection has mask IoU >= 0.5 with it
  ok if ignore pixels void   one would have, were its pixels in the label's ignore regions (iscrowd) left out of
                             the detection's mask (the --void-pixels convention of planeseg eval, docs/METRICS.md)
  split by predictions       >= 2 detections lie mostly (>= 60 %) inside it and together reach IoU >= 0.5
  merged with another plane  the detection covering most of it covers >= 50 % of another plane too
  missed                     no detection covers 30 % of it
  poor shape                 the rest: the best detection covers part of it, with the wrong outline
Also: the detections matched to no plane, by where most of their pixels lie. Shares are of planes and of plane
area (a large plane weighs more).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def reasons(gt: np.ndarray, ignore: np.ndarray, pred: np.ndarray) -> tuple[list[str], np.ndarray]:
    """gt (G, H, W) bool planes, ignore (H, W) bool, pred (P, H, W) bool detections -> (a reason per plane,
    the (G, P) mask IoU of planes and detections)."""
    g32, p32 = gt.reshape(len(gt), -1).astype(np.float32), pred.reshape(len(pred), -1).astype(np.float32)
    inter = g32 @ p32.T
    gs, ps = g32.sum(1), p32.sum(1)
    iou = inter / np.maximum(gs[:, None] + ps[None] - inter, 1)
    ps_void = (p32 * ~ignore.reshape(1, -1)).sum(1)
    iou_void = inter / np.maximum(gs[:, None] + ps_void[None] - inter, 1)
    out = []
    for g in range(len(gt)):
        if len(pred) == 0:
            out.append("missed")
            continue
        cover = inter[g] / max(gs[g], 1)
        best = int(np.argmax(cover))
        inside = [j for j in range(len(pred)) if inter[g, j] >= 0.6 * ps[j] and cover[j] >= 0.1]
        union = pred[inside].any(0) if inside else None
        if iou[g].max() >= 0.5:
            out.append("matched")
        elif iou_void[g].max() >= 0.5:
            out.append("ok if ignore pixels void")
        elif len(inside) >= 2 and (union & gt[g]).sum() >= 0.5 * (union | gt[g]).sum():
            out.append("split by predictions")
        elif cover[best] >= 0.5 and any(inter[h, best] >= 0.5 * gs[h] for h in range(len(gt)) if h != g):
            out.append("merged with another plane")
        elif cover[best] < 0.3:
            out.append("missed")
        else:
            out.append("poor shape")
    return out, iou


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("annotations", type=Path)
    p.add_argument("--model", default=None, help="model file (default: the bundled model)")
    p.add_argument("--images", type=Path, default=None, help="image root (default: the annotation file's folder)")
    p.add_argument("--every", type=int, default=1, help="every N-th image (bench_real.py scores every 4th of 7-Scenes)")
    p.add_argument("--score", type=float, default=0.05)
    args = p.parse_args(argv)

    from PIL import Image

    from planesegnet import PlaneSegNet
    from planesegnet.utils.rle import decode

    data = json.loads(args.annotations.read_text())
    root = args.images or args.annotations.parent
    model = PlaneSegNet.from_pretrained(args.model)
    by_image: dict = {}
    for a in data["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    count, area, unmatched = Counter(), Counter(), Counter()
    for i, im in enumerate(data["images"]):
        if i % args.every:
            continue
        rgb = np.asarray(Image.open(root / im["file_name"]).convert("RGB"))
        anns = by_image.get(im["id"], [])
        masks = [decode(a["segmentation"]).astype(bool) for a in anns if not a.get("iscrowd")]
        gt = np.stack(masks) if masks else np.zeros((0, *rgb.shape[:2]), bool)
        ignore = np.zeros(rgb.shape[:2], bool)
        for a in anns:
            if a.get("iscrowd"):
                ignore |= decode(a["segmentation"]).astype(bool)
        planes = model.predict(rgb, score_threshold=args.score)
        pred = planes.masks.numpy().astype(bool) if len(planes) else np.zeros((0, *rgb.shape[:2]), bool)
        why_planes, iou = reasons(gt, ignore, pred)
        for g, why in enumerate(why_planes):
            count[why] += 1
            area[why] += float(gt[g].mean())
        labelled = gt.any(0)
        for j in range(len(pred)):
            if len(gt) and iou[:, j].max() >= 0.5:
                continue
            n = max(int(pred[j].sum()), 1)
            on_ignore = (pred[j] & ignore & ~labelled).sum() / n
            on_planes = (pred[j] & labelled).sum() / n
            unmatched["mostly on labelled planes" if on_planes >= 0.5 else "mostly on ignore regions"
                      if on_ignore >= 0.5 else "mostly unlabelled" if 1 - on_planes - on_ignore >= 0.5
                      else "mixed"] += 1
    total, total_area = sum(count.values()), sum(area.values())
    print(f"{args.annotations} (every {args.every}), detections with score >= {args.score}: {total} planes")
    print("| reason | planes | share | share of plane area |\n|---|---|---|---|")
    for why, n in count.most_common():
        print(f"| {why} | {n} | {100 * n / total:.1f} % | {100 * area[why] / total_area:.1f} % |")
    print("detections matched to no plane:", ", ".join(f"{k} {v}" for k, v in unmatched.most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
