"""Mask assembly M = σ(P Cᵀ), cropping by box, and exact upsampling from prototype resolution to the image.

Coordinate convention (used by training too): prototype pixel (i, j) covers the network-input pixels
[j·s, (j+1)·s) × [i·s, (i+1)·s), s = the prototype stride (4 or 8). A letterboxed image of scale ``scale``
(input pixels per original pixel, placed at the top-left) maps original pixel centre x + 0.5 to input
coordinate (x + 0.5)·scale and to prototype coordinate (x + 0.5)·scale / s.
"""
from __future__ import annotations

import math

import numpy as np
import torch


def assemble_mask_logits(prototypes: torch.Tensor, coefficients: torch.Tensor) -> torch.Tensor:
    """P Cᵀ before the sigmoid. prototypes (Hp, Wp, k), coefficients (n, k) -> (n, Hp, Wp) contiguous."""
    hp, wp, k = prototypes.shape
    logits = prototypes.reshape(hp * wp, k) @ coefficients.T  # (Hp·Wp, n)
    # (Hp·Wp, n) -> (n, Hp, Wp); contiguous() matters: interpolation on the permuted view is 4x slower
    return logits.T.reshape(-1, hp, wp).contiguous()


def assemble_masks(prototypes: torch.Tensor, coefficients: torch.Tensor, boxes: torch.Tensor | None = None,
                   *, stride: float = 1.0) -> torch.Tensor:
    """M = σ(P Cᵀ), optionally zeroed outside each box (boxes in input pixels; ``stride`` = input px per proto px).

    prototypes (Hp, Wp, k), coefficients (n, k), boxes (n, 4) xyxy -> (n, Hp, Wp) in [0, 1].
    """
    masks = torch.sigmoid(assemble_mask_logits(prototypes, coefficients))
    if boxes is not None:
        from .boxes import crop_masks
        masks = crop_masks(masks, boxes / stride)
    return masks


def _linear_taps(n_out: int, n_in: int, step: float, device):
    """Bilinear taps for output samples at source coordinate (o + 0.5)·step - 0.5 (half-pixel convention, edges
    clamped). Returns (i0, i1, w1): (n_out,) long, long, float."""
    src = (torch.arange(n_out, device=device, dtype=torch.float64) + 0.5) * step - 0.5
    src = src.clamp(0, n_in - 1)
    i0 = src.floor().long().clamp(max=n_in - 1)
    i1 = (i0 + 1).clamp(max=n_in - 1)
    w1 = (src - i0).float()
    return i0, i1, w1


def _box_pixel_ranges(boxes: torch.Tensor, h: int, w: int):
    """Integer pixel ranges [x1, x2) × [y1, y2) of pixels whose centre lies in each box (x1 <= x + 0.5 < x2)."""
    b = boxes.detach().cpu().double()
    x1 = (b[:, 0] - 0.5).ceil().clamp(0, w).long().tolist()
    x2 = (b[:, 2] - 0.5).ceil().clamp(0, w).long().tolist()
    y1 = (b[:, 1] - 0.5).ceil().clamp(0, h).long().tolist()
    y2 = (b[:, 3] - 0.5).ceil().clamp(0, h).long().tolist()
    return x1, y1, x2, y2


def _steps(step) -> tuple[float, float]:
    if isinstance(step, (tuple, list)):
        return float(step[0]), float(step[1])
    return float(step), float(step)


def _logit_cut(threshold: float) -> float:
    # sigmoid(v) > t  <=>  v > logit(t): compare logits, no sigmoid over the full-resolution crops
    t = float(threshold)
    return float("inf") if t >= 1 else (-float("inf") if t <= 0 else math.log(t / (1 - t)))


def paste_masks(mask_logits: torch.Tensor, boxes: torch.Tensor, *, image_size: tuple[int, int],
                step, threshold: float = 0.5) -> torch.Tensor:
    """Upsample prototype-resolution mask logits to the image, crop by box and threshold (bilinear, half-pixel).

    mask_logits: (n, Hp, Wp) (P Cᵀ before the sigmoid); boxes: (n, 4) xyxy in image pixels;
    image_size: (H, W); step: prototype pixels per image pixel (scale / stride), one number or (step_y, step_x).
    Returns (n, H, W) bool: sigmoid(bilinear(logits)) > threshold inside the box, False outside.

    Only the box region of each mask is interpolated (masks are cropped anyway), so the cost follows the total box
    area, not n·H·W. On CPU each crop is one OpenCV warpAffine (sub-pixel positions quantised to 1/32 of a prototype
    pixel, exact for power-of-two factors); elsewhere the separable torch reference below is used.
    """
    if mask_logits.device.type != "cpu":
        return paste_masks_reference(mask_logits, boxes, image_size=image_size, step=step, threshold=threshold)
    step_y, step_x = _steps(step)
    n = mask_logits.shape[0]
    h, w = image_size
    out = np.zeros((n, h, w), dtype=bool)
    cut = _logit_cut(threshold)
    logits = mask_logits.detach().float().contiguous().numpy()
    for i, (x1, y1, x2, y2) in enumerate(zip(*_box_pixel_ranges(boxes, h, w))):
        if x2 <= x1 or y2 <= y1:
            continue
        crop = upsample_crop(logits[i], (x1, y1, x2, y2), step_y, step_x)
        np.greater(crop, cut, out=out[i, y1:y2, x1:x2])  # straight into the mask: no temporary bool crop
    return torch.from_numpy(out)


def upsample_crop(logits: np.ndarray, window: tuple[int, int, int, int], step_y: float, step_x: float) -> np.ndarray:
    """The image pixels x1 <= x < x2, y1 <= y < y2 of one (Hp, Wp) float32 logit map, bilinear with half-pixel
    centres (OpenCV warpAffine, edges replicated): (y2 - y1, x2 - x1) float32."""
    import cv2

    x1, y1, x2, y2 = window
    # inverse map: crop pixel (u, v) -> source ((x1 + u + 0.5)·step - 0.5, (y1 + v + 0.5)·step - 0.5)
    inverse = np.array([[step_x, 0.0, (x1 + 0.5) * step_x - 0.5],
                        [0.0, step_y, (y1 + 0.5) * step_y - 0.5]], dtype=np.float64)
    return cv2.warpAffine(logits, inverse, (x2 - x1, y2 - y1),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def paste_masks_reference(mask_logits: torch.Tensor, boxes: torch.Tensor, *, image_size: tuple[int, int],
                          step, threshold: float = 0.5) -> torch.Tensor:
    """paste_masks in plain torch, exactly bilinear (any device); the reference the fast path is tested against."""
    n = mask_logits.shape[0]
    h, w = image_size
    hp, wp = mask_logits.shape[1:]
    out = torch.zeros((n, h, w), dtype=torch.bool, device=mask_logits.device)
    if n == 0:
        return out
    cut = _logit_cut(threshold)
    step_y, step_x = _steps(step)
    ry0, ry1, wy = _linear_taps(h, hp, step_y, mask_logits.device)
    cx0, cx1, wx = _linear_taps(w, wp, step_x, mask_logits.device)
    for i, (x1, y1, x2, y2) in enumerate(zip(*_box_pixel_ranges(boxes, h, w))):
        if x2 <= x1 or y2 <= y1:
            continue
        rows, cols = slice(y1, y2), slice(x1, x2)
        m = mask_logits[i]
        sub = torch.lerp(m[ry0[rows]], m[ry1[rows]], wy[rows, None])  # (h_box, Wp)
        full = torch.lerp(sub[:, cx0[cols]], sub[:, cx1[cols]], wx[cols])  # (h_box, w_box)
        out[i, rows, cols] = full > cut
    return out
