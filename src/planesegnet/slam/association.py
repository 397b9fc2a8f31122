"""Association of a frame's plane observations with the map's planes.

A map plane is a candidate for an observation when, in the frame's camera, their normals agree within
``max_angle_deg`` and their offsets within ``max_offset_m`` plus 3 σ_d of the observation (the gates keep plane
outliers out of the graph: the Python OrientedPlane3Factor takes no robust noise model). Among candidates the one
whose visible map points, projected into the frame, overlap the observation's mask most wins, if the overlap
(intersection over the smaller of the two, on a coarse grid) is at least ``min_overlap``: coplanar but separate
surfaces (two drawer fronts, a door in its wall) pass the gates but do not overlap. Where none of a candidate's
points project into the frame, the observation's centroid must lie within ``near_m`` of the plane's extent.
Each observation takes its best candidate. With ``one_per_plane`` a map plane takes at most one observation per
frame (best overlap first) and the rest become new planes; by default a plane may take several (a wall the
segmenter cuts in two behind an armchair: both pieces are the one map plane, once merged, slam/map.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import transform_points


@dataclass
class AssociationParams:
    max_angle_deg: float = 12.0
    max_offset_m: float = 0.06
    min_overlap: float = 0.3
    grid_px: int = 8                 # coverage grid cell at 640 px width (scaled with the width)
    occlusion_m: float = 0.1         # projected map points this far behind the measured depth are hidden
    near_m: float = 0.3
    one_per_plane: bool = False      # True: at most one observation per map plane and frame


def _grid(mask, shape, cell) -> np.ndarray:
    """A mask on the coverage grid: cells with any of its pixels."""
    h, w = shape
    gh, gw = (h + cell - 1) // cell, (w + cell - 1) // cell
    return cv2.resize(mask.astype(np.uint8), (gw, gh), interpolation=cv2.INTER_AREA) > 0


def associate(observations, landmarks, T_world_camera: np.ndarray, depth: np.ndarray, K,
              params: AssociationParams) -> list:
    """List of the matched landmark (or None) per observation. ``landmarks``: objects with ``plane`` (4,) world,
    ``points`` (P, 3) world and ``box`` ((3,), (3,)) world extent."""
    if not observations or not landmarks:
        return [None] * len(observations)
    h, w = depth.shape
    cell = max(2, int(round(params.grid_px * w / 640)))
    cos_max = np.cos(np.deg2rad(params.max_angle_deg))
    T_cam_world = np.linalg.inv(T_world_camera)
    # the gates for every (landmark, observation) pair at once: landmark planes in the camera frame
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    lm_planes = np.array([lm.plane for lm in landmarks], np.float64)
    n_cam = lm_planes[:, :3] @ R                                   # Rᵀ n per row
    d_cam = lm_planes[:, 3] + lm_planes[:, :3] @ t
    obs_planes = np.array([o.plane for o in observations], np.float64)
    cos = n_cam @ obs_planes[:, :3].T                              # (L, O)
    d_lm = np.where(cos > 0, d_cam[:, None], -d_cam[:, None])
    sigma_d = np.array([o.sigmas[2] for o in observations])
    gated = (np.abs(cos) >= cos_max) & (np.abs(d_lm - obs_planes[None, :, 3]) <= params.max_offset_m + 3 * sigma_d)
    rows = np.flatnonzero(gated.any(1))
    if not len(rows):
        return [None] * len(observations)
    covers = _coverages([landmarks[li] for li in rows], T_cam_world, depth, K, cell, params)   # (R, gh, gw)
    seen = covers.reshape(len(rows), -1).any(1)
    cols = np.flatnonzero(gated[rows[seen]].any(0)) if seen.any() else np.zeros(0, int)
    grids = np.stack([_grid(observations[oi].mask, (h, w), cell) for oi in cols]) if len(cols) else None
    if grids is not None:
        C = covers[seen].reshape(int(seen.sum()), -1).astype(np.float32)
        G = grids.reshape(len(cols), -1).astype(np.float32)
        inter = C @ G.T                          # cell counts, exact in float32 (< 2^24)
        smaller = np.maximum(1, np.minimum(C.sum(1)[:, None], G.sum(1)[None, :]))
        overlap = inter / smaller
        row_of = {int(r): k for k, r in enumerate(np.flatnonzero(seen))}
        col_of = {int(c): k for k, c in enumerate(cols)}
    scored = []  # (overlap, obs index, landmark index)
    for k, li in enumerate(rows):
        lm = landmarks[li]
        for oi in np.flatnonzero(gated[li]):
            if not seen[k]:
                # none of the landmark's points visible here: near its extent instead
                c_world = transform_points(T_world_camera, observations[oi].points.mean(0, keepdims=True))[0]
                lo, hi = lm.box
                gap = np.maximum(np.maximum(lo - c_world, c_world - hi), 0.0)
                if np.linalg.norm(gap) <= params.near_m:
                    scored.append((params.min_overlap, int(oi), int(li)))
                continue
            ov = float(overlap[row_of[k], col_of[int(oi)]])
            if ov >= params.min_overlap:
                scored.append((ov, int(oi), int(li)))
    result = [None] * len(observations)
    taken = set()
    for overlap, oi, li in sorted(scored, reverse=True):
        if result[oi] is None and not (params.one_per_plane and li in taken):
            result[oi] = landmarks[li]
            taken.add(li)
    return result


def _coverages(lms, T_cam_world, depth, K, cell, params) -> np.ndarray:
    """Coverage grids (len(lms), gh, gw) bool of each landmark's visible points in the frame, all landmarks
    projected at once; a landmark with fewer than 5 visible points gets an empty grid (not seen)."""
    h, w = depth.shape
    gh, gw = (h + cell - 1) // cell, (w + cell - 1) // cell
    grids = np.zeros((len(lms), gh + 2, gw + 2), bool)  # one cell of padding for the 3×3 dilation
    counts = [len(lm.points) for lm in lms]
    if not sum(counts):
        return grids[:, 1:-1, 1:-1]
    owner = np.repeat(np.arange(len(lms)), counts)
    q = transform_points(T_cam_world, np.concatenate([lm.points for lm in lms if len(lm.points)]))
    z = q[:, 2]
    front = z > 0.1
    q, z, owner = q[front], z[front], owner[front]
    u = q[:, 0] / z * K.fx + K.cx
    v = q[:, 1] / z * K.fy + K.cy
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v, z, owner = u[inside], v[inside], z[inside], owner[inside]
    measured = depth[np.rint(v).astype(int), np.rint(u).astype(int)]
    visible = (measured == 0) | (z < measured + params.occlusion_m)
    u, v, owner = u[visible], v[visible], owner[visible]
    enough = np.bincount(owner, minlength=len(lms)) >= 5
    keep = enough[owner]
    grids[owner[keep], (v[keep] // cell).astype(int) + 1, (u[keep] // cell).astype(int) + 1] = True
    out = np.zeros((len(lms), gh, gw), bool)
    for dy in range(3):
        for dx in range(3):
            out |= grids[:, dy:dy + gh, dx:dx + gw]
    return out
