"""YOLACT++ anchors: one set per FPN level P3–P7, centred on each feature-map cell."""
from __future__ import annotations

import math
from functools import lru_cache

import torch


def anchor_shapes(*, size: float, scales_per_octave: int, aspect_ratios) -> list[tuple[float, float]]:
    """(w, h) in pixels of the anchors of one location, scales outer, aspect ratios inner.
    aspect ratio a = w / h at constant area: w = s·sqrt(a), h = s / sqrt(a) (as YOLACT)."""
    shapes = []
    for j in range(scales_per_octave):
        s = size * 2 ** (j / scales_per_octave)
        for a in aspect_ratios:
            shapes.append((s * math.sqrt(a), s / math.sqrt(a)))
    return shapes


def generate_anchors(feature_sizes, *, image_size: tuple[int, int], sizes, scales_per_octave: int,
                     aspect_ratios, reference: int = 550) -> torch.Tensor:
    """All anchors of an input image, in the order the heads emit predictions: level, row, column, anchor.

    feature_sizes: [(h_l, w_l)] for P3..P7; image_size: (H, W) of the network input.
    Sizes are multiplied by min(H, W) / reference so that a config tuned at 550 keeps its relative scales.
    Returns (A, 4) cx, cy, w, h in input pixels.
    """
    height, width = image_size
    factor = min(height, width) / float(reference)
    per_level = []
    for (h_l, w_l), size in zip(feature_sizes, sizes):
        shapes = torch.tensor(anchor_shapes(size=size * factor, scales_per_octave=scales_per_octave,
                                            aspect_ratios=aspect_ratios), dtype=torch.float32)  # (K, 2)
        # centres spread uniformly over the input (cell i covers [i, i+1) · W / w_l)
        cx = (torch.arange(w_l, dtype=torch.float32) + 0.5) * (width / w_l)
        cy = (torch.arange(h_l, dtype=torch.float32) + 0.5) * (height / h_l)
        cyy, cxx = torch.meshgrid(cy, cx, indexing="ij")  # (h_l, w_l)
        centres = torch.stack([cxx, cyy], -1)[:, :, None, :].expand(h_l, w_l, len(shapes), 2)
        wh = shapes[None, None].expand(h_l, w_l, len(shapes), 2)
        per_level.append(torch.cat([centres, wh], -1).reshape(-1, 4))  # (h_l·w_l·K, 4)
    return torch.cat(per_level, 0)


@lru_cache(maxsize=16)
def _cached(feature_sizes, image_size, sizes, scales_per_octave, aspect_ratios, reference):
    return generate_anchors(feature_sizes, image_size=image_size, sizes=sizes, scales_per_octave=scales_per_octave,
                            aspect_ratios=aspect_ratios, reference=reference)


def cached_anchors(feature_sizes, *, image_size, sizes, scales_per_octave, aspect_ratios, reference=550):
    """generate_anchors, memoised per shape (the anchors of a fixed input size never change)."""
    return _cached(tuple(map(tuple, feature_sizes)), tuple(image_size), tuple(sizes), int(scales_per_octave),
                   tuple(aspect_ratios), int(reference))
