"""Pictures people look at: overlays of plane masks on images."""
from __future__ import annotations

import colorsys

import cv2
import numpy as np

from .structures import Planes


def palette(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB, well-separated hues (golden-ratio steps), the same colours for the same ids every time."""
    cols = []
    for i in range(n):
        h = (0.61803398875 * (i + 1)) % 1.0
        r, g, b = colorsys.hsv_to_rgb(h, 0.75, 1.0)
        cols.append((int(r * 255), int(g * 255), int(b * 255)))
    return np.asarray(cols, dtype=np.uint8).reshape(-1, 3)


def draw_overlay(rgb: np.ndarray, planes: Planes, *, alpha: float = 0.5, show_scores: bool = True,
                 banner: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB + Planes -> (H, W, 3) uint8 RGB: one colour per plane (highest score on top),
    outlines, and each plane's score at its mask's centre."""
    out = rgb.astype(np.float32).copy()
    labels = planes.to_label_map()  # 1 + index, highest score wins
    colours = palette(len(planes))
    if len(planes):
        lut = np.zeros((len(planes) + 1, 3), np.float32)
        lut[1:] = colours
        covered = labels > 0
        out[covered] = (1 - alpha) * out[covered] + alpha * lut[labels[covered]]
    out = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    if len(planes):
        # outlines: label boundaries
        edge = np.zeros(labels.shape, bool)
        edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
        edge[1:, :] |= labels[1:, :] != labels[:-1, :]
        out[edge] = (255, 255, 255)
    if show_scores:
        scale = max(0.35, min(rgb.shape[:2]) / 900.0)
        thick = max(1, int(round(scale * 2)))
        for i in range(len(planes)):
            ys, xs = np.nonzero(labels == i + 1)
            if len(xs) == 0:
                continue
            x, y = int(np.median(xs)), int(np.median(ys))
            text = f"{planes.scores[i].item():.2f}"
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
            x = min(max(0, x - tw // 2), max(0, out.shape[1] - tw))
            y = min(max(th, y + th // 2), out.shape[0] - 1)
            cv2.putText(out, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
            cv2.putText(out, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, tuple(int(c) for c in colours[i]),
                        thick, cv2.LINE_AA)
    if banner:
        scale = max(0.4, min(rgb.shape[:2]) / 800.0)
        cv2.putText(out, banner, (6, int(22 * scale / 0.6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(out, banner, (6, int(22 * scale / 0.6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 0), 1,
                    cv2.LINE_AA)
    return out
