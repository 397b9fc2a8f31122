"""Association of a frame's plane observations with the map's planes.

A map plane is a candidate for an observation when, in the frame's camera, their normals agree within
``max_angle_deg`` and their offsets within ``max_offset_m`` plus 3 σ_d of the observation (the gates keep plane
outliers out of the graph: the Python OrientedPlane3Factor takes no robust noise model). Among candidates the one
whose visible map points, projected into the frame, overlap the observation's mask most wins, if the overlap
(intersection over the smaller of the two, on a coarse grid) is at least ``min_overlap``: coplanar but separate
surfaces (two drawer fronts, a door in its wall) pass the gates but do not overlap. Where none of a candidate's
points project into the frame, the observation's centroid must lie within ``near_m`` of the plane's extent.
Each map plane takes at most one observation per frame (best overlap first); the rest become new planes.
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


def _grid(mask_or_points, shape, cell, *, points_uv=None) -> np.ndarray:
    h, w = shape
    gh, gw = (h + cell - 1) // cell, (w + cell - 1) // cell
    if points_uv is not None:
        g = np.zeros((gh, gw), bool)
        g[(points_uv[1] // cell).astype(int), (points_uv[0] // cell).astype(int)] = True
        return cv2.dilate(g.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    m = cv2.resize(mask_or_points.astype(np.uint8), (gw, gh), interpolation=cv2.INTER_AREA)
    return m > 0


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
    obs_grids = {}
    scored = []  # (overlap, obs index, landmark index)
    for li in np.flatnonzero(gated.any(1)):
        lm = landmarks[li]
        cover = _coverage(lm, T_cam_world, depth, K, cell, params)
        for oi in np.flatnonzero(gated[li]):
            o = observations[oi]
            if cover is False:
                c_world = transform_points(T_world_camera, o.points.mean(0, keepdims=True))[0]
                lo, hi = lm.box
                gap = np.maximum(np.maximum(lo - c_world, c_world - hi), 0.0)
                if np.linalg.norm(gap) <= params.near_m:
                    scored.append((params.min_overlap, int(oi), int(li)))
                continue
            if oi not in obs_grids:
                obs_grids[oi] = _grid(o.mask, (h, w), cell)
            inter = np.logical_and(cover, obs_grids[oi]).sum()
            overlap = inter / max(1, min(cover.sum(), obs_grids[oi].sum()))
            if overlap >= params.min_overlap:
                scored.append((float(overlap), int(oi), int(li)))
    result = [None] * len(observations)
    taken = set()
    for overlap, oi, li in sorted(scored, reverse=True):
        if result[oi] is None and li not in taken:
            result[oi] = landmarks[li]
            taken.add(li)
    return result


def _coverage(lm, T_cam_world, depth, K, cell, params):
    """Coverage grid of a landmark's visible points in the frame, or False when none is visible."""
    if len(lm.points) == 0:
        return False
    q = transform_points(T_cam_world, lm.points)
    h, w = depth.shape
    z = q[:, 2]
    front = z > 0.1
    q, z = q[front], z[front]
    u = q[:, 0] / z * K.fx + K.cx
    v = q[:, 1] / z * K.fy + K.cy
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v, z = u[inside], v[inside], z[inside]
    if len(u) == 0:
        return False
    measured = depth[np.rint(v).astype(int), np.rint(u).astype(int)]
    visible = (measured == 0) | (z < measured + params.occlusion_m)
    if visible.sum() < 5:
        return False
    return _grid(None, (h, w), cell, points_uv=(u[visible], v[visible]))
