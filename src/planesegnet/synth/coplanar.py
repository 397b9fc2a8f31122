"""One instance per visible plane instead of one per face: coplanar surfaces that touch in the image are merged.

The scene generator builds a row of cabinet doors, a chest's drawer fronts or two desks pushed together as
separate boxes, so each front face is its own :class:`~planesegnet.synth.scene.Surface` and, by default, its own
ground-truth instance. The depth labeller (``planeseg label``), which makes the labels of the real frames, sees a
plane: its seam stage cuts such a row only where the gap between the faces shows in the depth map, which the
few-millimetre gaps of kitchen fronts do not beyond a metre or so (docs/BENCHMARKS.md, "Real rooms: the depth
field of view"). ``merge_coplanar_surfaces`` gives synthetic frames that convention:

- two visible surfaces are **coplanar** if their camera-frame normals are within ``angle_deg`` and their plane
  offsets within ``offset_m`` (the fronts of one carcass are exactly coplanar; 1 cm keeps a 12 mm raised panel
  or a door proud of its frame apart);
- they **touch** if a pixel of one lies within ``gap_px`` + 1 pixels (8-neighbourhood steps, so a gap of up to
  ``gap_px`` pixels of something else between them) of a pixel of the other;
- coplanar surfaces that touch, directly or through a chain of such surfaces, become one instance.
"""
from __future__ import annotations

import math

import numpy as np

DEFAULT_ANGLE_DEG = 2.0
DEFAULT_OFFSET_M = 0.01


def default_gap_px(width: int) -> int:
    """Widest gap bridged: 2 pixels of a 640-pixel-wide image (at 2 m and a 525 px focal length, 7.6 mm),
    scaled with the width, at least 1."""
    return max(1, int(round(2 * width / 640)))


def touching_pairs(surf: np.ndarray, gap_px: int) -> np.ndarray:
    """(n, 2) int64 unique pairs (a < b) of surface ids (>= 0 in ``surf``, (H, W) int) with pixels at most
    ``gap_px`` + 1 steps apart in x and in y (a square neighbourhood)."""
    if gap_px < 0:
        raise ValueError(f"gap_px must be >= 0, got {gap_px}")
    h, w = surf.shape
    reach = gap_px + 1
    s = surf.astype(np.int64)
    base = int(s.max()) + 1 if s.size else 1
    keys = []
    for dy in range(0, reach + 1):
        for dx in range(-reach, reach + 1):
            if dy == 0 and dx <= 0:
                continue  # each offset once: the other half of the square gives the same pairs
            a = s[0:h - dy, max(0, -dx):w - max(0, dx)]
            b = s[dy:h, max(0, dx):w - max(0, -dx)]
            ok = (a >= 0) & (b >= 0) & (a != b)
            if ok.any():
                lo, hi = np.minimum(a[ok], b[ok]), np.maximum(a[ok], b[ok])
                keys.append(np.unique(lo * base + hi))
    if not keys:
        return np.zeros((0, 2), np.int64)
    k = np.unique(np.concatenate(keys))
    return np.stack([k // base, k % base], axis=1)


def merge_coplanar_surfaces(surf: np.ndarray, planes: np.ndarray, *, gap_px: int,
                            angle_deg: float = DEFAULT_ANGLE_DEG, offset_m: float = DEFAULT_OFFSET_M) -> np.ndarray:
    """(S,) int: a group id per surface, the smallest surface id of its group (surfaces merged as the module
    docstring says). ``surf`` (H, W) int: surface id per pixel, < 0 for none; ``planes`` (S, 4) camera-frame
    [n, d] of each surface, oriented so d >= 0 (``render.camera_geometry``)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    S = len(planes)
    pairs = touching_pairs(surf, gap_px)
    n = planes[:, :3] / np.maximum(np.linalg.norm(planes[:, :3], axis=1, keepdims=True), 1e-12)
    a, b = pairs[:, 0], pairs[:, 1]
    same = ((n[a] * n[b]).sum(1) >= math.cos(math.radians(angle_deg))) & \
           (np.abs(planes[a, 3] - planes[b, 3]) <= offset_m)
    edges = pairs[same]
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(S, S))
    _, component = connected_components(graph, directed=False)
    smallest = np.full(component.max() + 1 if S else 0, S, dtype=np.int64)
    np.minimum.at(smallest, component, np.arange(S))
    return smallest[component]


def merge_settings(width: int) -> dict:
    """The tolerances ``planeseg synth --merge-coplanar`` merges with at this image width (recorded in its
    ``annotations.json``): keyword arguments of :func:`merge_coplanar_surfaces`."""
    return {"angle_deg": DEFAULT_ANGLE_DEG, "offset_m": DEFAULT_OFFSET_M, "gap_px": default_gap_px(width)}
