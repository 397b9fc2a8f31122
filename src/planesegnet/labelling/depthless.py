"""Training-label rule: depth-less pixels that continue a plane they touch, by colour and geometry.

The depth sensor returns nothing on black screens and glossy plastic, closer than ~0.5 m (a desk top under a
hand-held camera), at grazing angles and in its blind border. The labeller cannot label such pixels, so the
training labels call them ``no_depth`` ignore regions, and COCO's mask IoU counts a detection's pixels there
against it: a model that finds the whole desk top scores as if it had spilled over. Where those pixels plainly
continue a plane, they are that plane. :func:`grow_into_no_depth` gives them to it:

1. Candidates: pixels without depth that no plane covers, off the colour edges (Canny on CIELAB, the colour
   stage's edge map), in 4-connected components that touch the plane: a colour edge (8-connected) closes a
   component off.
2. Each candidate pixel belongs to the nearest surface seen in depth (the closest pixel with depth or on a
   plane: a plane, or anything else: clutter, a fragment); only those nearest a plane can join it. A depth
   hole over a wall corner is split between the two walls, one beside a chair stays ignore.
3. Colour: only its pixels within ``max_colour`` (ΔE, CIELAB) of the mean colour of the plane's pixels near the
   component (``ring_px``) are kept, and of those only the 4-connected parts that touch the plane.
4. Geometry: the pixel's viewing ray meets the plane in front of the camera, closer than ``max_depth_m`` (a floor
   does not grow above the horizon, a wall not round a corner it cannot reach).
5. A plane grows by at most ``max_ratio`` of its own area; a component that would take it past that is left
   as it was (ignore), as is one whose kept part is under ``min_px`` pixels.

``bench/bench_training_labels.py`` measures it against exact synthetic ground truth (sensor dropouts simulated):
what share of the grown pixels belong to the plane, and how the labels' recall changes.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .colour import colour_edges
from .geometry import pixel_rays

_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)  # 4-neighbourhood


@dataclass(frozen=True)
class GrowParams:
    max_colour: float = 10.0       # ΔE (CIELAB) from the plane's colour near the component (--grow-no-depth)
    ring_px: int = 6               # the plane's colour is its mean over its pixels this close to the component
    max_ratio: float = 1.0         # a plane grows by at most this fraction of its own area
    max_depth_m: float = 10.0      # the ray meets the plane closer than this
    min_px: int = 20               # kept parts smaller than this stay ignore
    edge_low: float = 20.0         # colour edges: the colour stage's Canny thresholds and blur
    edge_high: float = 50.0
    edge_blur_px: float = 1.0


def _lab(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 CIELAB (L* 0..100, a*, b* about 0) of an 8-bit RGB image."""
    return cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8).astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)


def plane_depth(plane, rays: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(H, W) float32 depth z at which each pixel's ray meets plane [nx, ny, nz, d] (n·X + d = 0); inf where the
    ray runs parallel to it, negative behind the camera."""
    rx, ry = rays
    n_dot_r = plane[0] * rx + plane[1] * ry + plane[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(np.abs(n_dot_r) > 1e-9, -plane[3] / n_dot_r, np.inf)
    return z.astype(np.float32)


def grow_into_no_depth(masks: list, equations: list, no_depth: np.ndarray, free: np.ndarray, rgb: np.ndarray,
                       intrinsics, params: GrowParams = GrowParams()) -> list:
    """masks: the planes' (H, W) bool masks; equations: their [nx, ny, nz, d]; no_depth, free (H, W) bool (free:
    no instance of the label map there); rgb (H, W, 3) uint8 registered to the depth. Returns the grown masks
    (new arrays where a plane grew; the others as given). The steps are the module docstring's."""
    if not masks:
        return masks
    h, w = no_depth.shape
    owner = np.full((h, w), -1, np.int32)  # the surface a pixel with depth (or a plane pixel) is: plane j, or -1
    for j, m in enumerate(masks):
        owner[m] = j
    covered = owner >= 0
    cand = no_depth & free & ~covered
    if not cand.any():
        return masks
    # nearest surface: each candidate pixel takes the owner of the closest pixel with depth or plane
    src = np.ascontiguousarray(cand.astype(np.uint8))  # 0 = a source pixel
    _, nearest = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    owners = owner[src == 0]
    near_owner = np.where(cand, owners[np.maximum(nearest, 1) - 1], -1)
    edges = colour_edges(rgb, params.edge_low, params.edge_high, params.edge_blur_px)
    lab = _lab(rgb)
    rays = pixel_rays(h, w, intrinsics)
    out = list(masks)
    k = 2 * params.ring_px + 1
    ring_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    for j, m in enumerate(masks):
        region = (near_owner == j) & ~edges
        if not region.any():
            continue
        z = plane_depth(equations[j], rays)
        region &= (z > 0) & (z < params.max_depth_m)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(region.astype(np.uint8), connectivity=4)
        touch = cv2.dilate(m.astype(np.uint8), _CROSS).astype(bool)
        budget = params.max_ratio * m.sum()
        grown = 0
        for c in np.argsort(-stats[:, 4]):
            if c == 0 or stats[c, 4] < params.min_px:
                continue
            x, y, bw, bh = (int(v) for v in stats[c, :4])
            pad = params.ring_px + 1
            y0, y1, x0, x1 = max(y - pad, 0), min(y + bh + pad, h), max(x - pad, 0), min(x + bw + pad, w)
            part = comp[y0:y1, x0:x1] == c
            if not (part & touch[y0:y1, x0:x1]).any():
                continue  # closed off from the plane by a colour edge or another surface
            ring = cv2.dilate(part.astype(np.uint8), ring_kernel).astype(bool) & m[y0:y1, x0:x1]
            if not ring.any():
                continue
            sub = lab[y0:y1, x0:x1]
            keep = part & (np.linalg.norm(sub - sub[ring].mean(0), axis=2) <= params.max_colour)
            # of those, the 4-connected parts that touch the plane
            _, kcomp = cv2.connectedComponents(keep.astype(np.uint8), connectivity=4)
            touching = np.unique(kcomp[touch[y0:y1, x0:x1] & keep])
            keep = np.isin(kcomp, touching[touching > 0])
            size = int(keep.sum())
            if size < params.min_px or grown + size > budget:
                continue
            if out[j] is m:
                out[j] = m.copy()
            out[j][y0:y1, x0:x1] |= keep
            grown += size
    return out


__all__ = ["GrowParams", "grow_into_no_depth", "plane_depth"]
