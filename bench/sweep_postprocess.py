"""Sweep what happens after the network, with the model's own re-scoring: the suppression (kind, IoU threshold),
the mask threshold, and a candidate not in the package, suppression by *mask* IoU after a loose box NMS.

    python bench/sweep_postprocess.py --model M --annotations A.json [--images DIR] [--every K] [--json]

``bench/sweep_ffnms.py`` sweeps FF-NMS without re-scoring on the synthetic validation set; this one scores every
setting through ``model.predict`` (the re-scoring of the model's config included) with the same COCOeval pipeline as
`planeseg eval` (AP in percent). Choose settings on frames you will not report (e.g. a training split), not on a
hold-out.

Mask-IoU suppression (rows "mask"): the detections that survive greedy box NMS at a loose IoU (0.7 or 0.9) are
assembled at prototype resolution (σ(P Cᵀ) > 0.5 inside the box), ordered by the class score or by the re-scored
one, and a detection is dropped when its mask overlaps a kept one at more than the mask IoU. The idea: two planes
whose boxes overlap heavily (a wall behind a monitor) keep both, while duplicates of one plane, whose masks agree,
go.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet import PlaneSegNet  # noqa: E402
from planesegnet.evaluation.coco import GroundTruth  # noqa: E402
from planesegnet.evaluation.evaluator import COCOEvaluator, model_samples  # noqa: E402
from planesegnet.ops.boxes import crop_masks  # noqa: E402
from planesegnet.ops.masks import assemble_mask_logits  # noqa: E402
from planesegnet.ops.postprocess import Detections  # noqa: E402


def settings():
    for t in (0.4, 0.5, 0.6, 0.7):
        yield {"nms": "greedy", "iou_threshold": t}
    yield {"nms": "fast", "iou_threshold": 0.5}
    yield {"nms": "ff"}
    yield {"nms": "ff", "similarity": 0.8}
    for m in (0.4, 0.45, 0.55):
        yield {"nms": "greedy", "iou_threshold": 0.5, "mask_threshold": m}
    for box in (0.7, 0.9):
        for mask_iou in (0.3, 0.5, 0.7):
            for order in ("score", "rescored"):
                yield {"nms": "greedy", "iou_threshold": box, "mask_iou": mask_iou, "order": order}


def mask_iou_suppression(model: PlaneSegNet, det: Detections, prototypes: torch.Tensor, *, mask_iou: float,
                         order: str) -> Detections:
    """Greedy suppression of ``det`` by the IoU of their masks at prototype resolution (see the module text)."""
    if len(det) == 0:
        return det
    stride = model.network.proto_stride
    logits = assemble_mask_logits(prototypes.float(), det.coefficients)
    boxes = det.boxes / stride
    flat = crop_masks(logits > 0, boxes).reshape(len(det), -1).float()
    score = det.scores
    if order == "rescored":
        with torch.inference_mode():
            score = det.scores * model.network.maskiou.score(logits, boxes)
    inter = flat @ flat.T
    area = flat.sum(dim=1)
    iou = inter / (area[:, None] + area[None, :] - inter).clamp(min=1.0)
    keep: list[int] = []
    for i in torch.argsort(score, descending=True).tolist():
        if all(float(iou[i, j]) <= mask_iou for j in keep):
            keep.append(i)
    keep_t = torch.tensor(keep, dtype=torch.long)
    return Detections(det.boxes[keep_t], det.scores[keep_t], det.coefficients[keep_t])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="model file (default: the bundled model)")
    ap.add_argument("--annotations", required=True)
    ap.add_argument("--images", default=None, help="image root (default: the annotation file's folder)")
    ap.add_argument("--every", type=int, default=1, help="every K-th image, by id")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    model = PlaneSegNet.from_pretrained(args.model)
    gt = GroundTruth.load(args.annotations)
    ids = sorted(i.id for i in gt.images)[:: args.every]
    images = Path(args.images) if args.images else Path(args.annotations).resolve().parent
    base, box_detect = model.cfg.post, model.detect
    rows = []
    for s in settings():
        post = {k: v for k, v in s.items() if k not in ("mask_iou", "order")}
        model.cfg = replace(model.cfg, post=replace(base, **post))
        if "mask_iou" in s:
            def detect(out, index=0, *, nms=None, s=s):
                return mask_iou_suppression(model, box_detect(out, index, nms=nms), out.prototypes[index],
                                            mask_iou=s["mask_iou"], order=s["order"])
            model.detect = detect
        else:
            model.detect = box_detect
        evaluator = COCOEvaluator(gt)
        evaluator.reset()
        for sample in model_samples(gt, model, images_dir=images, image_ids=ids):
            evaluator.process(sample)
        m = evaluator.evaluate()
        rows.append({**s, "box_AP50": m["box"]["AP50"], "mask_AP50": m["mask"]["AP50"], "mask_AP": m["mask"]["AP"]})
    if args.json:
        print(json.dumps({"images": len(ids), "rescore": base.rescore, "rows": rows}))
        return 0
    print(f"{len(ids)} images, re-scoring {base.rescore}; AP in %")
    print("| suppression | box IoU | mask IoU (order) | mask threshold | box AP50 | mask AP50 | mask AP |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        mask = f"{r['mask_iou']} ({r['order']})" if "mask_iou" in r else ""
        kind = r["nms"]
        if kind == "ff":
            kind += f" (N1 {base.iou_low}, N2 {base.iou_high}, T {r.get('similarity', base.similarity)})"
        print(f"| {kind} | {r.get('iou_threshold', '')} | {mask} | {r.get('mask_threshold', base.mask_threshold)} "
              f"| {r['box_AP50']:.2f} | {r['mask_AP50']:.2f} | {r['mask_AP']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
