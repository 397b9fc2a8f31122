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
    """Vertex and normal maps of one frame at the working resolution: vertices (h, w, 3) float32 metres, normals
    (h, w, 3) float32 unit (0 where undefined), fx fy cx cy of the working resolution; ``table`` (h·w, 6) float32
    the two side by side (one gather per ICP iteration), ``samples`` (vertices (N, 3), normals (N, 3)) float64, the
    pixels with a normal on the ``sample_step`` grid (the moving side of ICP)."""

    vertices: np.ndarray
    normals: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    table: np.ndarray = None
    samples: tuple = None


def depth_maps(depth: np.ndarray, K, params: RefineParams) -> DepthMaps:
    h, w = depth.shape
    s = max(1, int(np.ceil(w / params.working_width)))
    d = np.ascontiguousarray(depth[::s, ::s], dtype=np.float32)
    fx, fy, cx, cy = K.fx / s, K.fy / s, K.cx / s, K.cy / s
    hh, ww = d.shape
    u = (np.arange(ww, dtype=np.float32) - cx) / fx
    v = (np.arange(hh, dtype=np.float32) - cy) / fy
    X, Y = u[None, :] * d, v[:, None] * d
    # central differences along x (a) and y (b); n = a × b, written out (np.cross is slow on small arrays)
    ax, ay, az = (np.zeros_like(d) for _ in range(3))
    bx, by, bz = (np.zeros_like(d) for _ in range(3))
    ax[:, 1:-1], ay[:, 1:-1], az[:, 1:-1] = X[:, 2:] - X[:, :-2], Y[:, 2:] - Y[:, :-2], d[:, 2:] - d[:, :-2]
    bx[1:-1], by[1:-1], bz[1:-1] = X[2:] - X[:-2], Y[2:] - Y[:-2], d[2:] - d[:-2]
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    valid = d > 0
    valid[:, 1:-1] &= (d[:, 2:] > 0) & (d[:, :-2] > 0)
    valid[1:-1] &= (d[2:] > 0) & (d[:-2] > 0)
    valid[:, [0, -1]] = False
    valid[[0, -1], :] = False
    # a normal across a depth edge is meaningless: the neighbours must be within 5 % of the centre's depth
    valid &= ~(np.abs(az) > 0.05 * d) & ~(np.abs(bz) > 0.05 * d) & (norm > 0)
    # unit, facing the camera (n · X < 0), zero where undefined
    scale = np.where(valid, 1.0 / np.maximum(norm, 1e-12), 0.0).astype(np.float32)
    scale = np.where(nx * X + ny * Y + nz * d > 0, -scale, scale)
    table = np.empty((hh, ww, 6), np.float32)
    table[..., 0], table[..., 1], table[..., 2] = X * valid, Y * valid, d * valid
    table[..., 3], table[..., 4], table[..., 5] = nx * scale, ny * scale, nz * scale
    step = params.sample_step
    sub = table[::step, ::step].reshape(-1, 6)
    sub = sub[valid[::step, ::step].reshape(-1)].astype(np.float64)
    return DepthMaps(table[..., :3], table[..., 3:], fx, fy, cx, cy, table.reshape(-1, 6), (sub[:, :3], sub[:, 3:]))


def _se3_exp(xi: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(xi[:3].reshape(3, 1))[0]
    T[:3, 3] = xi[3:]
    return T


def _normal_equations(T, samples, ref: DepthMaps, ref_points, cur_points, params: RefineParams, cos_max: float):
    """One Gauss-Newton step's H (6, 6), g (6,), with the ICP residuals r and Huber weights, or None when fewer
    than ``min_points`` correspondences survive."""
    P, n_cur = samples
    h, w = ref.vertices.shape[:2]
    R, t = T[:3, :3], T[:3, 3]
    q = P @ R.T + t
    z = q[:, 2]
    iz = 1.0 / np.where(z > 1e-3, z, np.inf)            # behind the camera: projects to (cx, cy), dropped below
    u = np.rint(q[:, 0] * iz * ref.fx + ref.cx).astype(np.int64)
    v = np.rint(q[:, 1] * iz * ref.fy + ref.cy).astype(np.int64)
    idx = np.flatnonzero((z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
    g = ref.table[v[idx] * w + u[idx]].astype(np.float64)   # (M, 6): reference vertex, normal
    vr, nr = g[:, :3], g[:, 3:]
    qs = q[idx]
    r = np.einsum("ij,ij->i", nr, qs - vr)
    # reference pixel with a normal, near, and the current frame's own normal (rotated) agreeing with it
    keep = (vr[:, 2] > 0) & (np.abs(r) < params.max_distance_m)
    keep &= np.einsum("ij,ij->i", n_cur[idx] @ R.T, nr) > cos_max
    qs, nr, r = qs[keep], nr[keep], r[keep]
    if len(r) < params.min_points:
        return None
    # d r / d (ω, τ) for T ← exp(ξ) T: (q × n, n)
    J = np.empty((len(r), 6))
    J[:, 0] = qs[:, 1] * nr[:, 2] - qs[:, 2] * nr[:, 1]
    J[:, 1] = qs[:, 2] * nr[:, 0] - qs[:, 0] * nr[:, 2]
    J[:, 2] = qs[:, 0] * nr[:, 1] - qs[:, 1] * nr[:, 0]
    J[:, 3:] = nr
    a = np.abs(r)
    wts = np.where(a <= params.huber_m, 1.0, params.huber_m / np.maximum(a, 1e-12))
    Jw = J * wts[:, None]
    H = Jw.T @ J
    g = Jw.T @ r
    if len(ref_points):
        qf = transform_points(T, cur_points)
        e = qf - ref_points                             # (M, 3)
        ea = np.linalg.norm(e, axis=1)
        wf = (params.huber_m / params.feature_sigma_m) ** 2
        wfe = wf * np.where(ea <= params.feature_sigma_m * 3, 1.0, params.feature_sigma_m * 3 / np.maximum(ea, 1e-12))
        # e = q - p, d q / d ω = -[q]×, d q / d τ = I: Σ Jᵢᵀ wᵢ Jᵢ in closed form over the M points, with
        # [q]×ᵀ[q]× = |q|² I - q qᵀ
        S = np.einsum("i,ij,ik->jk", wfe, qf, qf)
        s1 = wfe @ qf
        Qx = np.array([[0, -s1[2], s1[1]], [s1[2], 0, -s1[0]], [-s1[1], s1[0], 0]])   # [Σ w q]×
        H[:3, :3] += np.trace(S) * np.eye(3) - S
        H[:3, 3:] += Qx
        H[3:, :3] -= Qx
        H[3:, 3:] += wfe.sum() * np.eye(3)
        g[:3] += wfe @ np.cross(qf, e)                 # -[q]×ᵀ e = q × e
        g[3:] += wfe @ e
    return H, g, r, wts


def refine_pose(T_ref_cur: np.ndarray, ref: DepthMaps, cur: DepthMaps, ref_points: np.ndarray,
                cur_points: np.ndarray, params: RefineParams) -> tuple[np.ndarray, int, np.ndarray | None]:
    """Refine T_ref_cur. ref_points, cur_points (M, 3): matched feature points (camera frames) with depth in both.
    Returns (T_ref_cur, ICP correspondences used, covariance (6, 6) of (ω, τ) in GTSAM's convention, a
    perturbation on the right, T·exp(ξ)); the input pose and None when too few correspondences.

    The covariance is the Gauss-Newton one, σ̂² H⁻¹ with σ̂² the weighted residual variance, times
    ``correlation_factor``."""
    cos_max = np.cos(np.deg2rad(params.max_normal_angle_deg))
    T = T_ref_cur.copy()
    for _ in range(params.iterations):
        system = _normal_equations(T, cur.samples, ref, ref_points, cur_points, params, cos_max)
        if system is None:
            return T_ref_cur, 0, None
        H, g, r, wts = system
        try:
            xi = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            return T_ref_cur, len(r), None
        T = _se3_exp(xi) @ T
        if np.linalg.norm(xi) < 1e-6:
            break
    used = len(r)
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
