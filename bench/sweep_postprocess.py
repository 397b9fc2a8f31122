"""Sweep what happens after the network, with the model's own re-scoring: the suppression (kind, IoU threshold),
the mask threshold, and two candidates not in the package: suppression by *mask* IoU after a loose box NMS, and
masks refined by a guided filter on the image.

    python bench/sweep_postprocess.py --model M --annotations A.json [--images DIR] [--every K] [--json]
                                      [--only guided]

``bench/sweep_ffnms.py`` sweeps FF-NMS without re-scoring on the synthetic validation set; this one scores every
setting through ``model.predict`` (the re-scoring of the model's config included) with the same COCOeval pipeline as
`planeseg eval` (AP in percent). Choose settings on frames you will not report (e.g. a training split), not on a
hold-out.

Mask-IoU suppression (rows "mask"): the detections that survive greedy box NMS at a loose IoU (0.7 or 0.9) are
assembled at prototype resolution (σ(P Cᵀ) > 0.5 inside the box), ordered by the class score or by the re-scored
one, and a detection is dropped when its mask overlaps a kept one at more than the mask IoU. The idea: two planes
whose boxes overlap heavily (a wall behind a monitor) keep both, while duplicates of one plane, whose masks agree,
go.

Guided-filter refinement (rows "guided r, eps"): each mask's soft crop σ(bilinear(P Cᵀ)) at image resolution is
filtered with the grey image as guide (He, Sun, Tang: "Guided Image Filtering", radius r pixels, regulariser eps
on intensities in [0, 1]) before the threshold, so that a boundary the prototypes (one cell = 8 image pixels for the
lite model on 640×480) place roughly moves to the image edge nearby; "+m" lets the mask grow m pixels past its box.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet import PlaneSegNet  # noqa: E402
from planesegnet.evaluation.coco import GroundTruth  # noqa: E402
from planesegnet.evaluation.evaluator import COCOEvaluator, model_samples  # noqa: E402
from planesegnet.ops.boxes import crop_masks  # noqa: E402
from planesegnet.ops import masks as mask_ops  # noqa: E402
from planesegnet.ops import postprocess  # noqa: E402
from planesegnet.ops.masks import assemble_mask_logits  # noqa: E402
from planesegnet.ops.postprocess import Detections  # noqa: E402


def settings(only: str | None = None):
    """The rows of the sweep; ``only="guided"``: the bundled setting and the guided-filter rows."""
    if only == "guided":
        yield {"nms": "greedy", "iou_threshold": 0.5}
        yield from guided_settings()
        return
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
    yield from guided_settings()


def guided_settings():
    for radius, eps, margin in ((4, 1e-2, 0), (4, 1e-3, 0), (8, 1e-2, 0), (8, 1e-3, 0), (8, 1e-2, 8), (16, 1e-2, 0)):
        yield {"nms": "greedy", "iou_threshold": 0.5, "guided": (radius, eps, margin)}


def guided_filter(guide: np.ndarray, p: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """He et al.'s guided filter of ``p`` by the grey ``guide`` (both float32 (H, W)): the output is locally an
    affine function of the guide, so it follows the guide's edges; where the guide is flat it is the box mean."""
    size = (2 * radius + 1, 2 * radius + 1)

    def mean(a):
        return cv2.boxFilter(a, -1, size, borderType=cv2.BORDER_REFLECT)

    mean_i, mean_p = mean(guide), mean(p)
    a = (mean(guide * p) - mean_i * mean_p) / (mean(guide * guide) - mean_i * mean_i + eps)
    b = mean_p - a * mean_i
    return mean(a) * guide + mean(b)


class GuidedPaste:
    """A stand-in for ``paste_masks`` that refines each soft crop with ``guided_filter`` before the threshold;
    ``image`` (RGB uint8, the frame being predicted) is set before each ``predict``."""

    def __init__(self, radius: int, eps: float, margin: int = 0):
        self.radius, self.eps, self.margin, self.image = radius, eps, margin, None

    def __call__(self, mask_logits, boxes, *, image_size, step, threshold=0.5):
        step_y, step_x = mask_ops._steps(step)
        h, w = image_size
        out = np.zeros((mask_logits.shape[0], h, w), dtype=bool)
        logits = mask_logits.detach().float().contiguous().numpy()
        grey = cv2.cvtColor(self.image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        m = self.margin
        for i, (x1, y1, x2, y2) in enumerate(zip(*mask_ops._box_pixel_ranges(boxes, h, w))):
            if x2 <= x1 or y2 <= y1:
                continue
            x1, y1, x2, y2 = max(0, x1 - m), max(0, y1 - m), min(w, x2 + m), min(h, y2 + m)
            crop = mask_ops.upsample_crop(logits[i], (x1, y1, x2, y2), step_y, step_x)
            soft = (1.0 / (1.0 + np.exp(-crop))).astype(np.float32)
            out[i, y1:y2, x1:x2] = guided_filter(grey[y1:y2, x1:x2], soft, self.radius, self.eps) > threshold
        return torch.from_numpy(out)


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
    ap.add_argument("--only", choices=["guided"], default=None,
                    help="guided: only the bundled setting and the guided-filter rows")
    args = ap.parse_args()

    model = PlaneSegNet.from_pretrained(args.model)
    gt = GroundTruth.load(args.annotations)
    ids = sorted(i.id for i in gt.images)[:: args.every]
    images = Path(args.images) if args.images else Path(args.annotations).resolve().parent
    base, box_detect, predict = model.cfg.post, model.detect, model.predict
    rows = []
    for s in settings(args.only):
        post = {k: v for k, v in s.items() if k not in ("mask_iou", "order", "guided")}
        model.cfg = replace(model.cfg, post=replace(base, **post))
        if "mask_iou" in s:
            def detect(out, index=0, *, nms=None, s=s):
                return mask_iou_suppression(model, box_detect(out, index, nms=nms), out.prototypes[index],
                                            mask_iou=s["mask_iou"], order=s["order"])
            model.detect = detect
        else:
            model.detect = box_detect
        paste = GuidedPaste(*s["guided"]) if "guided" in s else mask_ops.paste_masks
        postprocess.paste_masks = paste

        def predict_frame(rgb, *a, paste=paste, **k):
            if isinstance(paste, GuidedPaste):
                paste.image = rgb
            return predict(rgb, *a, **k)
        model.predict = predict_frame
        evaluator = COCOEvaluator(gt)
        evaluator.reset()
        for sample in model_samples(gt, model, images_dir=images, image_ids=ids):
            evaluator.process(sample)
        m = evaluator.evaluate()
        postprocess.paste_masks, model.predict = mask_ops.paste_masks, predict
        rows.append({**s, "box_AP50": m["box"]["AP50"], "mask_AP50": m["mask"]["AP50"], "mask_AP": m["mask"]["AP"]})
    if args.json:
        print(json.dumps({"images": len(ids), "rescore": base.rescore, "rows": rows}))
        return 0
    print(f"{len(ids)} images, re-scoring {base.rescore}; AP in %")
    print("| suppression | box IoU | mask IoU (order) or refinement | mask threshold "
          "| box AP50 | mask AP50 | mask AP |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        mask = f"{r['mask_iou']} ({r['order']})" if "mask_iou" in r else ""
        if "guided" in r:
            radius, eps, margin = r["guided"]
            mask = f"guided r {radius}, eps {eps}" + (f" +{margin}" if margin else "")
        kind = r["nms"]
        if kind == "ff":
            kind += f" (N1 {base.iou_low}, N2 {base.iou_high}, T {r.get('similarity', base.similarity)})"
        print(f"| {kind} | {r.get('iou_threshold', '')} | {mask} | {r.get('mask_threshold', base.mask_threshold)} "
              f"| {r['box_AP50']:.2f} | {r['mask_AP50']:.2f} | {r['mask_AP']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
