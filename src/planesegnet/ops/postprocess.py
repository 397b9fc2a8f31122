"""From raw network outputs to Planes: decode, score filter, top-k, suppression, mask assembly, upsampling.

Split in two so each stage can be timed and reused:
    detect()    -> Detections in network-input pixels (cheap: only boxes, scores and coefficients)
    assemble()  -> Planes at the original image size (only the kept detections are assembled and upsampled)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..structures import Planes
from .boxes import crop_masks, decode_boxes
from .letterbox import Letterbox
from .masks import assemble_mask_logits, paste_masks
from .nms import suppress


@dataclass(frozen=True)
class Detections:
    """Kept detections of one image, in network-input pixels. boxes (n, 4) xyxy, scores (n,), coefficients (n, k)."""
    boxes: torch.Tensor
    scores: torch.Tensor
    coefficients: torch.Tensor

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def _possible_candidates(logits: torch.Tensor, conf_threshold: float) -> torch.Tensor:
    """Indices (ascending) of the anchors whose score may exceed ``conf_threshold``: for one class (C + 1 = 2)
    softmax(l)[1] > t only if l1 - l0 > log(t / (1 - t)); the 0.01 margin is ~10^4 times the float error of that
    difference, so no anchor that passes the exact test is skipped. The softmax is then computed on these rows
    only (the softmax over a last dimension of 2 is slow, ~60 ns per row). Several classes: every anchor."""
    n = logits.shape[0]
    if logits.shape[1] != 2 or not 0.0 < conf_threshold < 1.0:
        return torch.arange(n, device=logits.device)
    cut = math.log(conf_threshold / (1.0 - conf_threshold)) - 0.01
    return torch.nonzero(logits[:, 1] - logits[:, 0] > cut).squeeze(1)


def detect(box_deltas: torch.Tensor, class_logits: torch.Tensor, coefficients: torch.Tensor, anchors: torch.Tensor,
           *, nms: str = "ff", conf_threshold: float = 0.05, top_k: int = 200, max_detections: int = 100,
           iou_threshold: float = 0.5, iou_low: float = 0.5, iou_high: float = 0.9, similarity: float = 0.8,
           input_size: tuple[int, int] | None = None) -> Detections:
    """One image. box_deltas (A, 4), class_logits (A, C+1), coefficients (A, k), anchors (A, 4) cxcywh.

    Score = softmax plane probability (the best non-background class for C > 1). Candidates below
    ``conf_threshold`` are dropped, the ``top_k`` best are decoded and suppressed, ``max_detections`` are kept.
    """
    logits = class_logits.float()
    rows = _possible_candidates(logits, conf_threshold)
    scores = torch.softmax(logits[rows], dim=-1)[:, 1:].max(dim=1).values  # row by row: the same bits as all rows
    passed = torch.nonzero(scores > conf_threshold).squeeze(1)
    if passed.numel() > top_k:
        passed = passed[torch.topk(scores[passed], top_k, sorted=False).indices]
    candidates = rows[passed]
    boxes = decode_boxes(box_deltas[candidates].float(), anchors[candidates])
    if input_size is not None:
        h, w = input_size
        boxes[:, 0::2] = boxes[:, 0::2].clamp(0, w)
        boxes[:, 1::2] = boxes[:, 1::2].clamp(0, h)
    cand_scores = scores[passed]
    cand_coef = coefficients[candidates].float()
    keep = suppress(nms, boxes, cand_scores, cand_coef, iou_threshold=iou_threshold, iou_low=iou_low,
                    iou_high=iou_high, similarity=similarity, top_k=top_k)[:max_detections]
    return Detections(boxes[keep], cand_scores[keep], cand_coef[keep])


RESCORE_MODES = ("none", "mask_mean", "maskiou")


def mask_mean_scores(logits: torch.Tensor, boxes_proto: torch.Tensor, *, mask_threshold: float = 0.5
                     ) -> torch.Tensor:
    """Mask quality without a learned head: the mean σ(P Cᵀ) over each mask's own pixels (prototype pixels inside
    its box above ``mask_threshold``); 0 for an empty mask. A confident mask (σ near 1 wherever it is on) scores
    near 1, a hesitant blob near the threshold.

    logits (n, Hp, Wp), boxes_proto (n, 4) xyxy in prototype pixels -> (n,) in [0, 1].
    """
    probs = torch.sigmoid(logits)
    on = crop_masks(probs > mask_threshold, boxes_proto).to(probs.dtype)  # (n, Hp, Wp)
    count = on.sum(dim=(1, 2))
    return torch.where(count > 0, (probs * on).sum(dim=(1, 2)) / count.clamp(min=1.0), torch.zeros_like(count))


def assemble(detections: Detections, prototypes: torch.Tensor, letterbox: Letterbox, *, proto_stride: int,
             mask_threshold: float = 0.5, score_threshold: float = 0.0, rescore: str = "none",
             mask_scorer=None) -> Planes:
    """Masks σ(P Cᵀ) of the kept detections, upsampled straight to the original image, cropped by box, thresholded.

    prototypes (Hp, Wp, k) for this image -> Planes at (letterbox.height, letterbox.width).
    Detections at or below ``score_threshold`` are dropped first (so they are never upsampled).
    rescore: "none" (score = class probability) or "mask_mean" (YOLACT++'s mask re-scoring without its learned
    head: score × ``mask_mean_scores``) or "maskiou" (score × ``mask_scorer(logits (n, Hp, Wp), boxes (n, 4) in
    prototype pixels) -> (n,)``, the learned mask-IoU head); the planes are re-sorted and the threshold applies to
    the new score.
    """
    if rescore not in RESCORE_MODES:
        raise ValueError(f"rescore={rescore!r}: expected one of {', '.join(RESCORE_MODES)}")
    if rescore == "maskiou" and mask_scorer is None:
        raise ValueError("rescore='maskiou' needs a mask_scorer (a model with model.maskiou_head=true)")
    sel = detections.scores > score_threshold
    boxes_in = detections.boxes[sel]
    coef = detections.coefficients[sel]
    scores = detections.scores[sel]
    logits = assemble_mask_logits(prototypes.float(), coef)  # (n, Hp, Wp)
    if rescore != "none" and len(scores):
        # the factor is <= 1, so a detection dropped above could never have passed after re-scoring
        boxes_proto = boxes_in / proto_stride
        factor = (mask_mean_scores(logits, boxes_proto, mask_threshold=mask_threshold) if rescore == "mask_mean"
                  else mask_scorer(logits, boxes_proto).to(scores.dtype))
        scores = scores * factor
        order = torch.argsort(scores, descending=True, stable=True)
        order = order[scores[order] > score_threshold]
        boxes_in, coef, scores, logits = boxes_in[order], coef[order], scores[order], logits[order]
    boxes = letterbox.boxes_to_image(boxes_in)
    step = (letterbox.scale_y / proto_stride, letterbox.scale_x / proto_stride)
    masks = paste_masks(logits, boxes, image_size=(letterbox.height, letterbox.width), step=step,
                        threshold=mask_threshold)
    return Planes(masks=masks, boxes=boxes, scores=scores, coefficients=coef)
