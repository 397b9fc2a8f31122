"""Anchor matching as pure functions: an IoU matrix in, one ground-truth index per anchor out.

    matched_idxs = match_anchors(box_iou(gt_boxes, anchors_xyxy), pos_iou=0.5, neg_iou=0.4)
    matched_idxs[a] = g >= 0      anchor a learns ground truth g (a positive)
                    = BACKGROUND  anchor a is background (IoU < neg_iou with every ground truth)
                    = IGNORE      anchor a is in between and takes part in no loss

Ignore regions (``iscrowd`` annotations, an (H, W) mask per image): an anchor that is not a positive and whose box
lies mostly inside the region (``ignore_fraction`` >= ``ignore_ioa``, the intersection over the *anchor's* area)
becomes IGNORE, so hard-negative mining cannot pick it. A positive stays a positive (a real plane wins over an
ignore region, as with Detectron's crowd boxes).

No out-parameters, no global state: the result is returned, the inputs are left untouched.
"""
from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F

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


def ignore_fraction(boxes: torch.Tensor, ignore: torch.Tensor) -> torch.Tensor:
    """Fraction of each box's pixels that lie in the ignore mask (intersection over the box's own area).

    boxes (A, 4) xyxy input pixels; ignore (H, W) or (N, H, W) bool. A pixel belongs to a box when its centre does
    (pixel j covers [j, j+1): j in [ceil(x1 - 0.5), ceil(x2 - 0.5))); pixels of a box beyond the image count in its
    area, not as ignored. Returns (A,) or (N, A) float32 in [0, 1] (0 for a box that holds no pixel centre).
    One integral image per mask, four look-ups per box.
    """
    single = ignore.dim() == 2
    masks = ignore[None] if single else ignore
    n, h, w = masks.shape
    integral = _integral_images(masks)  # (N, H+1, W+1)
    lo = torch.ceil(boxes[:, :2].float() - 0.5)  # (A, 2) first pixel column, row
    hi = torch.ceil(boxes[:, 2:].float() - 0.5)  # (A, 2) one past the last
    area = (hi - lo).clamp(min=0).prod(dim=1)  # (A,)
    x1, x2 = (v.clamp(0, w).long() for v in (lo[:, 0], hi[:, 0]))
    y1, y2 = (v.clamp(0, h).long() for v in (lo[:, 1], hi[:, 1]))
    flat = integral.reshape(n, -1)  # (N, (H+1)·(W+1)): one gather per corner for every mask at once
    row = w + 1
    inside = (flat[:, y2 * row + x2] - flat[:, y1 * row + x2] - flat[:, y2 * row + x1] + flat[:, y1 * row + x1])
    fraction = inside.float() / area.clamp(min=1.0)
    return fraction[0] if single else fraction


def _integral_images(masks: torch.Tensor) -> torch.Tensor:
    """(N, H, W) bool -> (N, H+1, W+1) int32 summed-area tables with a zero first row and column."""
    if masks.device.type == "cpu":
        # OpenCV's integral is ~15x faster than two torch cumsums on a CPU (0.07 vs 0.9 ms at 320 × 240)
        rows = [cv2.integral(np.ascontiguousarray(m).view(np.uint8)) for m in masks.numpy()]
        return torch.from_numpy(np.stack(rows))
    return F.pad(masks.to(torch.int32).cumsum(1, dtype=torch.int32).cumsum(2, dtype=torch.int32), (1, 0, 1, 0))


def ignore_anchors(matched_idxs: torch.Tensor, anchors_xyxy: torch.Tensor, ignore: Optional[torch.Tensor], *,
                   ignore_ioa: float = 0.5) -> torch.Tensor:
    """matched_idxs (A,) with every non-positive anchor whose box lies at least ``ignore_ioa`` in the ignore mask
    (H, W) bool set to IGNORE; unchanged (the same tensor) when ``ignore`` is None or empty."""
    if ignore is None or not bool(ignore.any()):
        return matched_idxs
    inside = ignore_fraction(anchors_xyxy, ignore.to(anchors_xyxy.device)) >= ignore_ioa
    return torch.where(inside & (matched_idxs < 0), torch.full_like(matched_idxs, IGNORE), matched_idxs)


def match_batch(gt_boxes: Sequence[torch.Tensor], anchors: torch.Tensor, *, pos_iou: float = 0.5,
                neg_iou: float = 0.4, ignore_masks: Optional[Sequence[Optional[torch.Tensor]]] = None,
                ignore_ioa: float = 0.5) -> torch.Tensor:
    """match_anchors for each image of a batch, then ``ignore_anchors`` with each image's ignore mask.

    gt_boxes: B tensors (G_b, 4) xyxy in input pixels; anchors: (A, 4) cx, cy, w, h in input pixels;
    ignore_masks: B (H, W) bool masks or None (no ignore region). Returns matched_idxs (B, A) int64 (indices into
    each image's own ground truths, or BACKGROUND / IGNORE).
    """
    anchors_xyxy = cxcywh_to_xyxy(anchors)
    rows = [match_anchors(box_iou(boxes.to(anchors_xyxy), anchors_xyxy), pos_iou=pos_iou, neg_iou=neg_iou)
            for boxes in gt_boxes]
    if ignore_masks is not None and len(ignore_masks) != len(rows):
        raise ValueError(f"{len(ignore_masks)} ignore masks for {len(rows)} images")
    with_ignore = [i for i, m in enumerate(ignore_masks or ()) if m is not None and bool(m.any())]
    if with_ignore:
        # one integral image per mask, the anchors' pixel ranges computed once for the batch
        masks = torch.stack([ignore_masks[i].to(anchors_xyxy.device) for i in with_ignore])
        inside = ignore_fraction(anchors_xyxy, masks) >= ignore_ioa  # (N, A)
        for k, i in enumerate(with_ignore):
            rows[i] = torch.where(inside[k] & (rows[i] < 0), torch.full_like(rows[i], IGNORE), rows[i])
    if not rows:
        return torch.zeros((0, anchors.shape[0]), dtype=torch.long, device=anchors.device)
    return torch.stack(rows)
