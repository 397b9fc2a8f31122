"""Box utilities: IoU, anchor box coding, conversions, and the vectorised crop of masks by boxes.

Boxes are xyxy pixels unless the name says otherwise; anchors are (cx, cy, w, h) pixels.
"""
from __future__ import annotations

import torch

# SSD box-coding variances: offsets are divided by 0.1, log-size ratios by 0.2, so both have ~unit scale
BOX_VARIANCES = (0.1, 0.2)


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyxy -> (...)"""
    return (boxes[..., 2] - boxes[..., 0]).clamp(min=0) * (boxes[..., 3] - boxes[..., 1]).clamp(min=0)


def box_iou(boxes_a: torch.Tensor, boxes_b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU. (N, 4), (M, 4) xyxy -> (N, M); batched (B, N, 4), (B, M, 4) -> (B, N, M)."""
    # one coordinate at a time, (N, 1) against (1, M): ~3x faster than broadcasting (N, 1, 2) against (1, M, 2),
    # whose inner dimension of 2 defeats vectorisation (same arithmetic per pair, same bits)
    ax1, ay1, ax2, ay2 = boxes_a.movedim(-1, 0).contiguous()
    bx1, by1, bx2, by2 = boxes_b.movedim(-1, 0).contiguous()
    w = (torch.minimum(ax2[..., :, None], bx2[..., None, :]) - torch.maximum(ax1[..., :, None], bx1[..., None, :]))
    h = (torch.minimum(ay2[..., :, None], by2[..., None, :]) - torch.maximum(ay1[..., :, None], by1[..., None, :]))
    inter = w.clamp(min=0) * h.clamp(min=0)
    union = box_area(boxes_a)[..., :, None] + box_area(boxes_b)[..., None, :] - inter
    return inter / union.clamp(min=1e-9)


def xyxy_to_cxcywh(boxes: torch.Tensor) -> torch.Tensor:
    return torch.cat([(boxes[..., :2] + boxes[..., 2:]) / 2, boxes[..., 2:] - boxes[..., :2]], -1)


def cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    return torch.cat([boxes[..., :2] - boxes[..., 2:] / 2, boxes[..., :2] + boxes[..., 2:] / 2], -1)


def encode_boxes(boxes: torch.Tensor, anchors: torch.Tensor, variances=BOX_VARIANCES) -> torch.Tensor:
    """Regression targets of ``boxes`` (…, 4) xyxy relative to ``anchors`` (…, 4) cxcywh -> (…, 4) deltas."""
    b = xyxy_to_cxcywh(boxes)
    d_xy = (b[..., :2] - anchors[..., :2]) / (variances[0] * anchors[..., 2:])
    d_wh = torch.log(b[..., 2:].clamp(min=1e-6) / anchors[..., 2:]) / variances[1]
    return torch.cat([d_xy, d_wh], -1)


def decode_boxes(deltas: torch.Tensor, anchors: torch.Tensor, variances=BOX_VARIANCES) -> torch.Tensor:
    """Inverse of encode_boxes: (…, 4) deltas, (…, 4) cxcywh anchors -> (…, 4) xyxy."""
    xy = anchors[..., :2] + deltas[..., :2] * variances[0] * anchors[..., 2:]
    # clamp the log-size so a wild prediction cannot overflow exp()
    wh = anchors[..., 2:] * torch.exp((deltas[..., 2:] * variances[1]).clamp(max=8.0))
    return torch.cat([xy - wh / 2, xy + wh / 2], -1)


def crop_masks(masks: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Zero each mask outside its box, vectorised (no per-instance loop).

    masks: (N, H, W) in any dtype; boxes: (N, 4) xyxy in the masks' pixel units (a pixel centre x+0.5 is
    inside when x1 <= x+0.5 < x2). Returns (N, H, W), same dtype.
    """
    n, h, w = masks.shape
    cols = torch.arange(w, device=masks.device, dtype=boxes.dtype).add_(0.5)
    rows = torch.arange(h, device=masks.device, dtype=boxes.dtype).add_(0.5)
    in_x = (cols[None, :] >= boxes[:, 0:1]) & (cols[None, :] < boxes[:, 2:3])  # (N, W)
    in_y = (rows[None, :] >= boxes[:, 1:2]) & (rows[None, :] < boxes[:, 3:4])  # (N, H)
    keep = in_y[:, :, None] & in_x[:, None, :]
    return masks * keep.to(masks.dtype) if masks.dtype != torch.bool else masks & keep
