"""Suppression of duplicate detections: greedy NMS, Fast NMS and Fast Feature NMS (the paper's Algorithm 1).

All three take boxes (n, 4) xyxy, scores (n,) and return ``keep``: a 1-D LongTensor of indices into the inputs in
descending score order. Only the ``top_k`` highest-scoring candidates are considered (the paper's n = 200).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .boxes import box_iou


def _top_k(scores: torch.Tensor, top_k: int) -> torch.Tensor:
    """Indices of the top_k scores, descending (stable for equal scores)."""
    order = torch.argsort(scores, descending=True, stable=True)
    return order[:top_k] if top_k and top_k > 0 else order


def _check(boxes: torch.Tensor, scores: torch.Tensor) -> None:
    if boxes.dim() != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"boxes must be (n, 4), got {tuple(boxes.shape)}")
    if scores.dim() != 1 or scores.shape[0] != boxes.shape[0]:
        raise ValueError(f"scores must be (n,) with n = {boxes.shape[0]}, got {tuple(scores.shape)}")


def _max_overlap_with_higher(iou: torch.Tensor) -> torch.Tensor:
    """K of the paper: for each detection j, the largest IoU with any higher-scoring detection i < j.
    iou: (n, n) for score-sorted detections -> (n,)"""
    if iou.shape[0] == 0:
        return iou.new_zeros((0,))
    return iou.triu(diagonal=1).max(dim=0).values


def fast_nms(boxes: torch.Tensor, scores: torch.Tensor, *, iou_threshold: float = 0.5, top_k: int = 200) -> torch.Tensor:
    """Fast NMS (YOLACT): a detection is suppressed if any higher-scoring detection overlaps it by more than
    ``iou_threshold``, even one that is itself suppressed. Matrix operations only.

    boxes (n, 4) xyxy, scores (n,) -> keep (m,) long, descending score.
    """
    _check(boxes, scores)
    order = _top_k(scores, top_k)
    iou = box_iou(boxes[order], boxes[order])
    max_iou = _max_overlap_with_higher(iou)
    return order[max_iou <= iou_threshold]


def fast_feature_nms(boxes: torch.Tensor, scores: torch.Tensor, coefficients: torch.Tensor, *,
                     iou_low: float = 0.5, iou_high: float = 0.7, similarity: float = 0.5,
                     top_k: int = 200) -> torch.Tensor:
    """Fast Feature NMS (PlaneSegNet, Algorithm 1).

    Sort by score, keep the top n; X = pairwise IoU (upper triangle: each detection against the higher-scoring ones);
    K = column max of X. K <= N1 (``iou_low``): keep. K > N2 (``iou_high``): suppress. Otherwise keep the detection
    only if the cosine similarity of its mask coefficients with every higher-scoring detection whose IoU with it
    exceeds N1 is <= T (``similarity``): overlapping boxes whose masks are built differently are different planes.
    Like Fast NMS, the comparison is against all higher-scoring candidates (not only kept ones), so it stays a few
    matrix operations. With ``similarity`` >= 1 it equals Fast NMS with ``iou_threshold = iou_high``.

    boxes (n, 4) xyxy, scores (n,), coefficients (n, k) -> keep (m,) long, descending score.
    """
    _check(boxes, scores)
    if coefficients.dim() != 2 or coefficients.shape[0] != boxes.shape[0]:
        raise ValueError(f"coefficients must be (n, k) with n = {boxes.shape[0]}, got {tuple(coefficients.shape)}")
    if not iou_low <= iou_high:
        raise ValueError(f"iou_low (N1 = {iou_low}) must not exceed iou_high (N2 = {iou_high})")
    order = _top_k(scores, top_k)
    iou = box_iou(boxes[order], boxes[order]).triu_(diagonal=1)  # (n, n): row i higher-scoring than column j
    max_iou = iou.max(dim=0).values if iou.shape[0] else iou.new_zeros((0,))
    coef = nn.functional.normalize(coefficients[order].float(), dim=1)
    cosine = (coef @ coef.T).clamp_(-1.0, 1.0)  # (n, n); clamped so T >= 1 never suppresses by rounding
    # the similarity only counts against higher-scoring detections that overlap by more than N1
    sim = torch.where(iou > iou_low, cosine, torch.full_like(cosine, -2.0))
    max_sim = sim.max(dim=0).values if sim.shape[0] else sim.new_zeros((0,))
    keep = (max_iou <= iou_low) | ((max_iou <= iou_high) & (max_sim <= similarity))
    return order[keep]


def nms(boxes: torch.Tensor, scores: torch.Tensor, *, iou_threshold: float = 0.5, top_k: int = 200) -> torch.Tensor:
    """Classic greedy NMS: a detection is suppressed only by a higher-scoring one that was kept.

    boxes (n, 4) xyxy, scores (n,) -> keep (m,) long, descending score.
    """
    _check(boxes, scores)
    order = _top_k(scores, top_k)
    iou = box_iou(boxes[order], boxes[order])
    # the sequential part in numpy: one torch op per candidate costs ~5 us of dispatch, a numpy op ~1 us
    over = (iou > iou_threshold).cpu().numpy()
    suppressed = np.zeros(order.numel(), dtype=bool)
    keep = []
    for i in range(order.numel()):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= over[i]
    return order[torch.as_tensor(keep, dtype=torch.long, device=order.device)]


def suppress(method: str, boxes, scores, coefficients=None, *, iou_threshold=0.5, iou_low=0.5, iou_high=0.7,
             similarity=0.5, top_k=200) -> torch.Tensor:
    """Dispatch by name: 'ff' | 'fast' | 'greedy' | 'none' (top_k by score only)."""
    if method == "ff":
        return fast_feature_nms(boxes, scores, coefficients, iou_low=iou_low, iou_high=iou_high,
                                similarity=similarity, top_k=top_k)
    if method == "fast":
        return fast_nms(boxes, scores, iou_threshold=iou_threshold, top_k=top_k)
    if method == "greedy":
        return nms(boxes, scores, iou_threshold=iou_threshold, top_k=top_k)
    if method == "none":
        _check(boxes, scores)
        return _top_k(scores, top_k)
    raise ValueError(f"unknown suppression {method!r} (choose ff, fast, greedy or none)")


class FastNMS(nn.Module):
    def __init__(self, *, iou_threshold: float = 0.5, top_k: int = 200):
        super().__init__()
        self.iou_threshold, self.top_k = iou_threshold, top_k

    def forward(self, boxes, scores):
        return fast_nms(boxes, scores, iou_threshold=self.iou_threshold, top_k=self.top_k)


class FastFeatureNMS(nn.Module):
    def __init__(self, *, iou_low: float = 0.5, iou_high: float = 0.7, similarity: float = 0.5, top_k: int = 200):
        super().__init__()
        self.iou_low, self.iou_high, self.similarity, self.top_k = iou_low, iou_high, similarity, top_k

    def forward(self, boxes, scores, coefficients):
        return fast_feature_nms(boxes, scores, coefficients, iou_low=self.iou_low, iou_high=self.iou_high,
                                similarity=self.similarity, top_k=self.top_k)
