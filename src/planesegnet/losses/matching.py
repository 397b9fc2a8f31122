"""Anchor matching as pure functions: an IoU matrix in, one ground-truth index per anchor out.

    matched_idxs = match_anchors(box_iou(gt_boxes, anchors_xyxy), pos_iou=0.5, neg_iou=0.4)
    matched_idxs[a] = g >= 0      anchor a learns ground truth g (a positive)
                    = BACKGROUND  anchor a is background (IoU < neg_iou with every ground truth)
                    = IGNORE      anchor a is in between and takes part in no loss

No out-parameters, no global state: the result is returned, the inputs are left untouched.
"""
from __future__ import annotations

from typing import Sequence

import torch

from ..ops.boxes import box_iou, cxcywh_to_xyxy

BACKGROUND = -1
IGNORE = -2


def match_anchors(iou: torch.Tensor, *, pos_iou: float = 0.5, neg_iou: float = 0.4,
                  force_best: bool = True) -> torch.Tensor:
    """SSD / YOLACT matching of anchors to ground truths.

    iou: (G, A) IoU of each ground truth with each anchor. Returns matched_idxs (A,) int64:
    - the ground truth of highest IoU where that IoU >= ``pos_iou``;
    - ``BACKGROUND`` (-1) where the highest IoU is < ``neg_iou``; ``IGNORE`` (-2) in between;
    - with ``force_best``, every ground truth is also forced onto its own best anchor (even below ``pos_iou``), so
      no plane goes unlearnt because no anchor fits it well. When two ground truths share a best anchor, they are
      served in decreasing order of that best IoU and the later one takes its best anchor not yet taken.
      A ground truth whose best IoU is 0 (no anchor touches it) is not forced.
    """
    if iou.dim() != 2:
        raise ValueError(f"iou must be (G, A), got shape {tuple(iou.shape)}")
    if not pos_iou >= neg_iou:
        raise ValueError(f"pos_iou ({pos_iou}) must be >= neg_iou ({neg_iou})")
    g, a = iou.shape
    if g == 0:
        return torch.full((a,), BACKGROUND, dtype=torch.long, device=iou.device)
    # per anchor: (A,), (A,); reducing the short axis of a transposed copy is ~100x faster on CPU than max(dim=0)
    best_iou, matched = iou.t().contiguous().max(dim=1)
    matched = matched.clone()
    matched[best_iou < pos_iou] = IGNORE
    matched[best_iou < neg_iou] = BACKGROUND
    if not force_best or a == 0:
        return matched
    gt_best_iou, gt_best_anchor = iou.max(dim=1)  # per ground truth: (G,), (G,)
    valid = gt_best_iou > 0
    if torch.unique(gt_best_anchor[valid]).numel() == int(valid.sum()):
        # the usual case: every ground truth has its own best anchor, no conflict to resolve
        matched[gt_best_anchor[valid]] = torch.arange(g, device=iou.device)[valid]
        return matched
    taken = torch.zeros(a, dtype=torch.bool, device=iou.device)
    for gt in torch.argsort(gt_best_iou, descending=True, stable=True).tolist():
        row = iou[gt].masked_fill(taken, -1.0)
        anchor = int(row.argmax())
        if row[anchor] <= 0:
            continue
        matched[anchor] = gt
        taken[anchor] = True
    return matched


def match_batch(gt_boxes: Sequence[torch.Tensor], anchors: torch.Tensor, *, pos_iou: float = 0.5,
                neg_iou: float = 0.4) -> torch.Tensor:
    """match_anchors for each image of a batch.

    gt_boxes: B tensors (G_b, 4) xyxy in input pixels; anchors: (A, 4) cx, cy, w, h in input pixels.
    Returns matched_idxs (B, A) int64 (indices into each image's own ground truths, or BACKGROUND / IGNORE).
    """
    anchors_xyxy = cxcywh_to_xyxy(anchors)
    rows = [match_anchors(box_iou(boxes.to(anchors_xyxy), anchors_xyxy), pos_iou=pos_iou, neg_iou=neg_iou)
            for boxes in gt_boxes]
    if not rows:
        return torch.zeros((0, anchors.shape[0]), dtype=torch.long, device=anchors.device)
    return torch.stack(rows)
