"""Geometry shared by the NDT-RANSAC labeller and plane fitting for predictions.

Conventions: camera axes OpenCV (x right, y down, z forward); a plane is [nx, ny, nz, d] with n·X + d = 0,
|n| = 1 and d ≥ 0 (the normal points towards the camera side); depth in metres, 0 = missing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Optional, Union

import numpy as np

ArrayLike = Union[np.ndarray, float]


@dataclass(frozen=True)
class DepthNoise:
    """Axial depth noise of a structured-light / ToF sensor: σ(z) = floor_m + quadratic_per_m · z².

    The z² term is the disparity quantisation / triangulation error of Kinect-type sensors (about 1.4–2 mm at
    1 m, 1.5–2 cm at 3 m); ``floor_m`` covers what does not shrink with range.
    """

    floor_m: float = 0.001
    quadratic_per_m: float = 0.0015

    def sigma(self, z_m: ArrayLike) -> ArrayLike:
        """σ in metres for depth ``z_m`` (metres), same shape as ``z_m``."""
        return self.floor_m + self.quadratic_per_m * np.square(z_m)


@lru_cache(maxsize=8)
def _rays(height: int, width: int, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    u = (np.arange(width, dtype=np.float64) - cx) / fx
    v = (np.arange(height, dtype=np.float64) - cy) / fy
    rx = np.broadcast_to(u[None, :], (height, width)).astype(np.float32)
    ry = np.broadcast_to(v[:, None], (height, width)).astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def pixel_rays(height: int, width: int, intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 x/z and y/z of each pixel's viewing ray (read-only, cached): X = z·(rx, ry, 1)."""
    k = intrinsics
    return _rays(int(height), int(width), float(k.fx), float(k.fy), float(k.cx), float(k.cy))


def backproject(depth: np.ndarray, intrinsics, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """(H, W) metres [+ (H, W) bool mask] -> (N, 3) float32 points of the valid (depth > 0) pixels in mask."""
    h, w = depth.shape
    rx, ry = pixel_rays(h, w, intrinsics)
    sel = depth > 0 if mask is None else (depth > 0) & mask
    z = depth[sel]
    return np.stack([rx[sel] * z, ry[sel] * z, z], 1).astype(np.float32)


def smallest_eigenvector(C: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix, in closed form (trigonometric
    eigenvalues, then the largest cross product of two rows of C - λ0 I): several times faster than
    np.linalg.eigh for one small matrix, which the robust fits call many times. Falls back to eigh when the
    two smallest eigenvalues (nearly) coincide."""
    (a, b, c), (_, d, e), (_, _, f) = np.asarray(C, np.float64).tolist()
    q = (a + d + f) / 3.0
    p1 = b * b + c * c + e * e
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * p1
    if p2 > 0:
        p = math.sqrt(p2 / 6.0)
        # det((C - qI) / p) / 2, clamped against rounding
        A, D, F = (a - q) / p, (d - q) / p, (f - q) / p
        B, Cc, E = b / p, c / p, e / p
        r = 0.5 * (A * (D * F - E * E) - B * (B * F - E * Cc) + Cc * (B * E - D * Cc))
        r = min(1.0, max(-1.0, r))
        lam = q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)
        r0 = (a - lam, b, c)
        r1 = (b, d - lam, e)
        r2 = (c, e, f - lam)
        best, best_n = None, 0.0
        for u, v in ((r0, r1), (r0, r2), (r1, r2)):
            x = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
            n2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
            if n2 > best_n:
                best, best_n = x, n2
        scale = max(abs(a), abs(d), abs(f), math.sqrt(p1), 1e-300)
        if best is not None and best_n > (1e-10 * scale * scale) ** 2:
            n = math.sqrt(best_n)
            return np.array([best[0] / n, best[1] / n, best[2] / n])
    return np.linalg.eigh(np.asarray(C, np.float64))[1][:, 0]


def eigen_batch(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (N, 3), ascending, and unit eigenvectors of the smallest (N, 3) of symmetric 3×3 matrices
    (N, 3, 3): the closed form of :func:`smallest_eigenvector`, vectorised (np.linalg.eigh solves one small
    LAPACK problem per matrix, several times slower for the thousands of NDT cells of a frame). Matrices whose
    two smallest eigenvalues (nearly) coincide go to eigh."""
    C = np.asarray(C, np.float64)
    a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 0, 2]
    d, e, f = C[:, 1, 1], C[:, 1, 2], C[:, 2, 2]
    q = (a + d + f) / 3.0
    p1 = b * b + c * c + e * e
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ip = np.where(p > 0, 1.0 / p, 0.0)
        A, D, F, B, Cc, E = (a - q) * ip, (d - q) * ip, (f - q) * ip, b * ip, c * ip, e * ip
        r = np.clip(0.5 * (A * (D * F - E * E) - B * (B * F - E * Cc) + Cc * (B * E - D * Cc)), -1.0, 1.0)
        phi = np.arccos(r) / 3.0
        lam2 = q + 2.0 * p * np.cos(phi)
        lam0 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
        lam1 = 3.0 * q - lam0 - lam2
        rows = C - lam0[:, None, None] * np.eye(3)
        best = np.zeros((len(C), 3))
        best_n = np.zeros(len(C))
        for i, j in ((0, 1), (0, 2), (1, 2)):
            x = np.cross(rows[:, i], rows[:, j])
            n2 = (x * x).sum(1)
            better = n2 > best_n
            best[better], best_n[better] = x[better], n2[better]
        scale = np.maximum.reduce([np.abs(a), np.abs(d), np.abs(f), np.sqrt(p1), np.full(len(C), 1e-300)])
        ok = (p > 0) & (best_n > (1e-10 * scale * scale) ** 2)
        normal = best / np.sqrt(np.where(ok, best_n, 1.0))[:, None]
    evals = np.stack([lam0, lam1, lam2], 1)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        w, v = np.linalg.eigh(C[bad])
        evals[bad], normal[bad] = w, v[:, :, 0]
    return evals, normal


def orient_plane(normal: np.ndarray, offset: float) -> np.ndarray:
    """(3,), d -> (4,) float64 [n, d] with |n| = 1 and d ≥ 0."""
    n = np.asarray(normal, np.float64)
    norm = np.linalg.norm(n)
    n, d = n / norm, float(offset) / norm
    if d < 0:
        n, d = -n, -d
    return np.array([n[0], n[1], n[2], d])


def plane_from_moments(weight: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane of the union of point sets given by their moments.

    weight (M,) point counts (or robust weights × counts), mean (M, 3), cov (M, 3, 3) per-set covariance.
    Returns (plane (4,) float64 with d ≥ 0, eigenvalues (3,) ascending of the pooled covariance in m²).
    """
    w = np.asarray(weight, np.float64)
    total = w.sum()
    mu = (w[:, None] * mean).sum(0) / total
    dm = mean - mu
    # pooled scatter = within-set covariances + between-set spread of the means
    scatter = np.einsum("m,mij->ij", w, cov) + np.einsum("m,mi,mj->ij", w, dm, dm)
    evals, evecs = np.linalg.eigh(scatter / total)
    n = evecs[:, 0]
    return orient_plane(n, -n @ mu), evals


def fit_plane_irls(points: np.ndarray, *, sigma_m: ArrayLike, iterations: int = 4,
                   cauchy_scale: float = 2.0, initial: Optional[np.ndarray] = None,
                   max_points: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """Robust total-least-squares plane by iteratively reweighted least squares (Cauchy weights).

    points (N, 3) metres; sigma_m scalar or (N,) per-point noise in metres (the residual scale);
    weights w = 1 / (1 + (r / (cauchy_scale·σ))²). ``initial`` (4,) starts from a known plane instead of
    the unweighted fit. More than ``max_points`` points are subsampled with a fixed stride (deterministic).
    Returns (plane (4,) float64 [nx, ny, nz, d] with d ≥ 0, weights (N',) of the points used). Needs N ≥ 3.
    """
    p = np.asarray(points, np.float64)
    sig = np.broadcast_to(np.asarray(sigma_m, np.float64), (len(p),))
    if len(p) > max_points:
        step = int(np.ceil(len(p) / max_points))
        p, sig = p[::step], sig[::step]
    if len(p) < 3:
        raise ValueError("fit_plane_irls needs at least 3 points")

    def weights_for(plane):
        r = p @ plane[:3] + plane[3]
        return 1.0 / (1.0 + np.square(r / (cauchy_scale * sig)))

    plane = None if initial is None else orient_plane(initial[:3], initial[3])
    w = np.ones(len(p)) if plane is None else weights_for(plane)
    for _ in range(max(1, iterations)):
        ws = w.sum()
        if not ws > 0:  # every point rejected by the initial plane: start over unweighted
            w = np.ones(len(p))
            ws = float(len(p))
        mu = (w[:, None] * p).sum(0) / ws
        q = p - mu
        cov = (q * w[:, None]).T @ q / ws
        n = smallest_eigenvector(cov)
        plane = orient_plane(n, -n @ mu)
        w = weights_for(plane)
    return plane, w


def block_mean_2x2(a: np.ndarray) -> np.ndarray:
    """Means over 2×2 pixel blocks of a float32 image (an odd last row / column is dropped); OpenCV's area
    resize, several times faster than a numpy reshape-and-sum."""
    import cv2

    h, w = a.shape[0] // 2, a.shape[1] // 2
    return cv2.resize(np.ascontiguousarray(a[:2 * h, :2 * w], dtype=np.float32), (w, h),
                      interpolation=cv2.INTER_AREA)


def _cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~15 µs of argument handling per call; this is called for
    every patch and instance)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane with normal ``normal`` (3,)."""
    n = [float(x) for x in np.asarray(normal, np.float64)[:3]]
    a = (1.0, 0.0, 0.0) if abs(n[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = _cross(n, a)
    e1 /= math.sqrt(float(e1 @ e1))
    return e1, _cross(n, e1)


def quadratic_curvature(points: np.ndarray, plane: np.ndarray, weights: Optional[np.ndarray] = None
                        ) -> tuple[float, float, float]:
    """Fit residual r = c0 + c1 u + c2 v + c3 u² + c4 uv + c5 v² over in-plane coordinates (u, v).

    points (N, 3) m, plane (4,), weights (N,) (inverse variances). Returns (largest |principal curvature| in
    1/m, its standard error in 1/m, the half-extent of the points along that direction in m, the weighted RMS
    residual of the quadratic fit (in σ when the weights are 1/σ²)). A flat surface gives curvature ≈ 0 within
    its error; a sphere of radius R gives 1/R and a quadratic RMS at the noise level, two planes meeting at a
    crease a curvature with an RMS above it.
    """
    p = np.asarray(points, np.float64)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, np.float64)
    e1, e2 = plane_basis(plane[:3])
    c = (w[:, None] * p).sum(0) / w.sum()
    q = p - c
    u, v = q @ e1, q @ e2
    r = p @ plane[:3] + plane[3]
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], 1)
    Aw = A * w[:, None]
    try:  # weighted normal equations (6×6): cheaper than lstsq and they give the covariance too
        ata_inv = np.linalg.inv(Aw.T @ A)
    except np.linalg.LinAlgError:
        return 0.0, np.inf, 0.0, np.inf
    coef = ata_inv @ (Aw.T @ r)
    resid = r - A @ coef
    dof = max(len(p) - 6, 1)
    s2 = float((resid * w) @ resid) / dof
    # principal curvatures: eigenvalues of the 2×2 Hessian [[2c3, c4], [c4, 2c5]], in closed form
    h11, h12, h22 = 2 * float(coef[3]), float(coef[4]), 2 * float(coef[5])
    mid, rad = 0.5 * (h11 + h22), math.hypot(0.5 * (h11 - h22), h12)
    kappa = mid + rad if abs(mid + rad) >= abs(mid - rad) else mid - rad
    # its eigenvector e, for the first-order error of κ = e^T H e
    if abs(h12) > 1e-15:
        e = np.array([h12, kappa - h11])
        e /= np.linalg.norm(e)
    else:  # already diagonal
        e = np.array([1.0, 0.0]) if abs(h11) >= abs(h22) else np.array([0.0, 1.0])
    g = np.array([0, 0, 0, 2 * e[0] ** 2, 2 * e[0] * e[1], 2 * e[1] ** 2])
    se = float(np.sqrt(max(g @ ata_inv @ g * s2, 0.0)))
    along = u * e[0] + v * e[1]
    half_extent = float(0.5 * (along.max() - along.min())) if len(p) > 1 else 0.0
    return abs(kappa), se, half_extent, math.sqrt(s2)


def estimate_depth_noise(depth: np.ndarray, *, row_step: int = 2, stride: int = 4) -> Optional[float]:
    """Estimate b of σ(z) = b·z² (1/metre) from a depth map (H, W) metres, 0 = missing.

    Along image rows and columns the depth of a smooth surface is locally linear, so the second difference
    z[i-s] - 2 z[i] + z[i+s] is noise with variance 6 σ². Normalised by z² it estimates b. The stride s = 4
    also sees noise correlated over a few pixels, as real structured-light depth is (its disparity comes from
    correlation windows) and resized depth maps are; at s = 1 such noise largely cancels. Depth edges are
    outliers: the largest 10 % are trimmed (the trimmed RMS of a Gaussian is 0.79 σ). Trimmed RMS rather than
    the median absolute deviation, because quantised depth has mostly-zero differences whose MAD is 0.
    Returns None with fewer than 1000 usable triples.
    """
    z = np.asarray(depth, np.float32)
    parts = []
    for a in (z[::row_step], z[:, ::row_step].T):
        l, c, r = a[:, :-2 * stride], a[:, stride:-stride], a[:, 2 * stride:]
        ok = (l > 0) & (c > 0) & (r > 0)
        cc = c[ok]
        parts.append((l[ok] - 2 * cc + r[ok]) / (cc * cc))
    q = np.abs(np.concatenate(parts))
    if len(q) < 1000:
        return None
    cut = np.partition(q, int(0.9 * (len(q) - 1)))[int(0.9 * (len(q) - 1))]
    kept = q[q <= cut]
    return float(np.sqrt(np.mean(np.square(kept.astype(np.float64)))) / 0.79 / np.sqrt(6.0))


def group_by_label(labels: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels grouped by label in one pass: labels (N,) ints in [0, n_labels) -> (order (N,), starts
    (n_labels + 1,)) with the indices of label j at order[starts[j]:starts[j + 1]], each group ascending.
    Uses numpy's O(N) radix sort when the labels fit in 16 bits; when most labels are 0 (the background: pixels
    of no patch, unassigned pixels), only the others are sorted, which gives the same order."""
    labels = np.asarray(labels)
    sizes = np.bincount(labels, minlength=n_labels)

    def stable_order(a):
        return np.argsort(a.astype(np.uint16) if n_labels <= 1 << 16 else a, kind="stable")

    if 2 * sizes[0] > len(labels):
        rest = np.flatnonzero(labels)
        order = np.concatenate([np.flatnonzero(labels == 0), rest[stable_order(labels[rest])]])
    else:
        order = stable_order(labels)
    return order, np.concatenate([[0], np.cumsum(sizes)])
