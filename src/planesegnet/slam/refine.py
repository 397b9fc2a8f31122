"""Pose refinement: projective point-to-plane ICP on the depth maps, with the matched ORB points as extra
point-to-point terms, started from the RANSAC PnP pose (tracking.py).

ORB keypoints are located to about a pixel and their depth is as noisy as the sensor, so a PnP pose from ~100
inliers is good to a few millimetres; thousands of depth pixels constrain the pose much better wherever the
surfaces are not all parallel. The matched features keep the problem well posed where they are (one wall seen
alone leaves ICP free to slide along it). Gauss-Newton on se(3) with Huber weights, a few iterations.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import transform_points


@dataclass
class RefineParams:
    working_width: int = 320          # depth maps are subsampled to at most this width
    sample_step: int = 2              # every 2nd pixel (of the working resolution) of the current frame
    iterations: int = 8
    max_distance_m: float = 0.05      # ICP correspondences farther apart are dropped
    max_normal_angle_deg: float = 30.0
    huber_m: float = 0.01             # point-to-plane Huber scale, about the sensor noise at 2 m
    feature_sigma_m: float = 0.02     # point-to-point weight of a matched feature relative to the ICP terms
    min_points: int = 200
    correlation_factor: float = 25.0  # ICP residuals of neighbouring pixels are not independent: inflate Σ


@dataclass
class DepthMaps:
    """Vertex and normal maps of one frame at the working resolution: vertices (h, w, 3) metres, normals
    (h, w, 3) unit (0 where undefined), fx fy cx cy of the working resolution."""

    vertices: np.ndarray
    normals: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float


def depth_maps(depth: np.ndarray, K, params: RefineParams) -> DepthMaps:
    h, w = depth.shape
    s = max(1, int(np.ceil(w / params.working_width)))
    d = depth[::s, ::s].astype(np.float32) if s > 1 else depth.astype(np.float32)
    fx, fy, cx, cy = K.fx / s, K.fy / s, K.cx / s, K.cy / s
    hh, ww = d.shape
    u = (np.arange(ww, dtype=np.float32) - cx) / fx
    v = (np.arange(hh, dtype=np.float32) - cy) / fy
    V = np.stack([u[None, :] * d, v[:, None] * d, d], -1)
    dx = np.zeros_like(V)
    dy = np.zeros_like(V)
    dx[:, 1:-1] = V[:, 2:] - V[:, :-2]
    dy[1:-1] = V[2:] - V[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    valid = (d > 0)
    valid[:, 1:-1] &= (d[:, 2:] > 0) & (d[:, :-2] > 0)
    valid[1:-1] &= (d[2:] > 0) & (d[:-2] > 0)
    # a normal across a depth edge is meaningless: the neighbours must be within 5 % of the centre's depth
    edge = np.zeros_like(valid)
    edge[:, 1:-1] |= np.abs(d[:, 2:] - d[:, :-2]) > 0.05 * d[:, 1:-1]
    edge[1:-1] |= np.abs(d[2:] - d[:-2]) > 0.05 * d[1:-1]
    valid &= ~edge & (norm[..., 0] > 0)
    n = np.where(valid[..., None], n / np.maximum(norm, 1e-12), 0.0)
    n = np.where((np.sum(n * V, -1, keepdims=True) > 0), -n, n)  # facing the camera
    V = np.where(valid[..., None], V, 0.0)
    return DepthMaps(V.astype(np.float64), n.astype(np.float64), fx, fy, cx, cy)


def _se3_exp(xi: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(xi[:3].reshape(3, 1))[0]
    T[:3, 3] = xi[3:]
    return T


def refine_pose(T_ref_cur: np.ndarray, ref: DepthMaps, cur: DepthMaps, ref_points: np.ndarray,
                cur_points: np.ndarray, params: RefineParams) -> tuple[np.ndarray, int, np.ndarray | None]:
    """Refine T_ref_cur. ref_points, cur_points (M, 3): matched feature points (camera frames) with depth in both.
    Returns (T_ref_cur, ICP correspondences used, covariance (6, 6) of (ω, τ) in GTSAM's convention, a
    perturbation on the right, T·exp(ξ)); the input pose and None when too few correspondences.

    The covariance is the Gauss-Newton one, σ̂² H⁻¹ with σ̂² the weighted residual variance, times
    ``correlation_factor``."""
    step = params.sample_step
    P = cur.vertices[::step, ::step].reshape(-1, 3)
    has = P[:, 2] > 0
    P = P[has]
    n_cur = cur.normals[::step, ::step].reshape(-1, 3)[has]
    h, w = ref.vertices.shape[:2]
    cos_max = np.cos(np.deg2rad(params.max_normal_angle_deg))
    T = T_ref_cur.copy()
    wf = (params.huber_m / params.feature_sigma_m) ** 2
    used = 0
    for it in range(params.iterations):
        q = transform_points(T, P)
        z = q[:, 2]
        front = z > 1e-3
        u = np.rint(q[:, 0] / np.where(front, z, 1) * ref.fx + ref.cx).astype(np.int64)
        v = np.rint(q[:, 1] / np.where(front, z, 1) * ref.fy + ref.cy).astype(np.int64)
        ok = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        idx = np.flatnonzero(ok)
        vr = ref.vertices[v[idx], u[idx]]
        nr = ref.normals[v[idx], u[idx]]
        qs = q[idx]
        r = np.sum(nr * (qs - vr), 1)
        keep = (vr[:, 2] > 0) & (np.abs(r) < params.max_distance_m) & (np.sum(nr * nr, 1) > 0.5)
        # the current frame's own normal, rotated, must agree with the reference normal
        keep &= np.sum((n_cur[idx] @ T[:3, :3].T) * nr, 1) > cos_max
        qs, nr, r = qs[keep], nr[keep], r[keep]
        used = len(r)
        if used < params.min_points:
            return T_ref_cur, used, None
        J = np.concatenate([np.cross(qs, nr), nr], 1)      # d r / d (ω, τ) for T ← exp(ξ) T
        a = np.abs(r)
        wts = np.where(a <= params.huber_m, 1.0, params.huber_m / np.maximum(a, 1e-12))
        H = (J * wts[:, None]).T @ J
        g = (J * wts[:, None]).T @ r
        if len(ref_points):
            qf = transform_points(T, cur_points)
            e = qf - ref_points                             # (M, 3)
            ea = np.linalg.norm(e, axis=1)
            wfe = wf * np.where(ea <= params.feature_sigma_m * 3, 1.0,
                                params.feature_sigma_m * 3 / np.maximum(ea, 1e-12))
            for k in range(3):
                # d e_k / d ω = (q × e_k-axis), d e_k / d τ = e_k-axis
                axis = np.zeros(3)
                axis[k] = 1.0
                Jk = np.concatenate([np.cross(qf, axis), np.broadcast_to(axis, qf.shape)], 1)
                H += (Jk * wfe[:, None]).T @ Jk
                g += (Jk * wfe[:, None]).T @ e[:, k]
        try:
            xi = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            return T_ref_cur, used, None
        T = _se3_exp(xi) @ T
        if np.linalg.norm(xi) < 1e-6:
            break
    variance = float(np.sum(wts * r * r) / max(np.sum(wts) - 6, 1))
    try:
        cov_left = params.correlation_factor * variance * np.linalg.inv(H + 1e-9 * np.eye(6))
    except np.linalg.LinAlgError:
        return T, used, None
    # left perturbation exp(ξ)·T = T·exp(Ad(T⁻¹) ξ): Σ_right = Ad(T⁻¹) Σ_left Ad(T⁻¹)ᵀ, Ad = [[R, 0], [t^ R, R]]
    Ti = np.linalg.inv(T)
    R, t = Ti[:3, :3], Ti[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = tx @ R
    return T, used, Ad @ cov_left @ Ad.T
