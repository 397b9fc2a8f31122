"""Stages 3–5 of the labeller (``labelling.ndt_ransac``): RANSAC over the planar NDT units (one cell is a
minimal sample, hypotheses scored as matrix products, the best refined by robust refits), curved surfaces
rejected by a quadratic fit, and coplanar planes of separate rounds merged."""
from __future__ import annotations

import math

import numpy as np

from .cells import Cells
from .geometry import plane_from_moments, quadratic_curvature
from .params import NDTRansacParams


class DisjointSets:
    """Union-find over 0..n-1 (path halving), for merging planes and instances."""

    def __init__(self, n: int):
        self.parent = list(range(n))

    def find(self, a: int) -> int:
        parent = self.parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(self, a: int, b: int) -> None:
        self.parent[self.find(a)] = self.find(b)


def _cauchy(r: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.square(r / scale))


def curvature_test(points: np.ndarray, plane: np.ndarray, weights: np.ndarray, params: NDTRansacParams
               ) -> tuple[bool, float]:
    """(curved, κ in 1/m). Curved if the principal curvature κ exceeds ``max_curvature_per_m``, is significant
    at ``curvature_significance`` standard errors, and bends the surface away from its plane by more than
    ``curvature_sag_sigma``·σ over the points' extent (sag = κ·half_extent²/2): spatially correlated sensor noise
    makes small "significant" curvatures on planes, but no sag. ``weights`` are 1/σ² (times robust weights)."""
    if len(points) < 8:
        return False, 0.0
    kappa, se, half, _ = quadratic_curvature(points, plane, weights)
    if not (kappa > params.max_curvature_per_m and kappa > params.curvature_significance * se):
        return False, kappa
    sag = 0.5 * kappa * half * half
    return sag > params.curvature_sag_sigma * float(params.noise.sigma(np.median(points[:, 2]))), kappa


def is_curved(points: np.ndarray, plane: np.ndarray, weights: np.ndarray, params: NDTRansacParams) -> bool:
    return curvature_test(points, plane, weights, params)[0]


def ransac_cells(cells: Cells, params: NDTRansacParams, rng: np.random.Generator
                 ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Extract planes from the planar units. Returns (unit_plane (U,) int, -1 = none; list of (4,) planes)."""
    m = len(cells.count)
    cell_plane = np.full(m, -1, np.int64)
    planes: list[np.ndarray] = []
    remaining = np.ones(m, bool)
    seedable = cells.normal_error <= math.radians(params.seed_max_normal_error_deg)
    tau = params.cell_distance_sigma * cells.sigma
    ang = np.minimum(math.radians(params.inlier_angle_deg) + 2.0 * cells.normal_error,
                     math.radians(params.max_inlier_angle_deg))
    cos_thr = np.where(cells.normal_error > math.radians(params.uninformative_normal_deg), -1.0, np.cos(ang))
    counts = cells.count.astype(np.float64)
    min_points = max(params.min_plane_area_px, 1) * 0.5
    failed = 0
    while len(planes) < params.max_planes and failed < params.max_failed_rounds:
        rem = np.nonzero(remaining)[0]
        pool = rem[seedable[rem]]
        if len(pool) == 0 or len(rem) < params.min_plane_cells:
            break
        k = min(params.hypotheses_per_round, len(pool))
        pw = counts[pool]
        pick = rng.choice(pool, size=k, replace=False, p=pw / pw.sum())
        C, N = cells.mean[rem], cells.normal[rem]
        t_rem, cos_rem = tau[rem], cos_thr[rem]
        Ns = cells.normal[pick]
        ds = cells.offset[pick]
        # all k hypotheses against all remaining cells at once: (k, m) distances and normal cosines
        dist = np.abs(Ns @ C.T + ds[:, None])
        inl = (dist <= t_rem) & ((Ns @ N.T) >= cos_rem)
        score = inl @ counts[rem]
        best = int(np.argmax(score))
        inl_b = inl[best]
        plane = np.concatenate([Ns[best], [ds[best]]])
        for _ in range(params.local_optimisation_steps):
            if inl_b.sum() < 2:
                break
            sel = rem[inl_b]
            r = np.abs(cells.mean[sel] @ plane[:3] + plane[3])
            wgt = counts[sel] * _cauchy(r, tau[sel])
            plane, _ = plane_from_moments(wgt, cells.mean[sel], cells.cov[sel])
            dist_b = np.abs(C @ plane[:3] + plane[3])
            inl_b = (dist_b <= t_rem) & ((N @ plane[:3]) >= cos_rem)
        sel = rem[inl_b]
        grazing = len(sel) and abs(plane[3]) < params.min_view_cosine * np.linalg.norm(
            (counts[sel, None] * cells.mean[sel]).sum(0) / counts[sel].sum())
        if len(sel) < params.min_plane_cells or counts[sel].sum() < min_points or grazing:
            remaining[pick[best]] = False  # this seed leads nowhere; the others stay available
            failed += 1
            continue
        wts = counts[sel] / np.square(cells.sigma[sel])
        if is_curved(cells.mean[sel], plane, wts, params):
            remaining[sel] = False  # curved surface: its cells must not seed or join planes again
            failed += 1
            continue
        failed = 0
        cell_plane[sel] = len(planes)
        remaining[sel] = False
        planes.append(plane)
    return cell_plane, planes


def merge_coplanar(cells: Cells, cell_plane: np.ndarray, planes: list[np.ndarray], params: NDTRansacParams
                   ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Merge planes that are one geometric plane found in separate rounds, refitting merged ones.

    A pair is a candidate if the normals are within ``merge_angle_deg`` and each centroid is within
    ``merge_distance_sigma``·σ of the other plane; it merges if one plane fitted to both sets of units leaves
    their centroids within ``merge_centroid_rms_sigma``·σ RMS (a centroid averages many pixels, so this tells a
    slightly mis-tilted half of a wall from a parallel surface a few centimetres away).
    """
    k = len(planes)
    if k < 2:
        return cell_plane, planes
    P = np.stack(planes)
    counts = cells.count.astype(np.float64)
    cent = np.zeros((k, 3))
    members = [np.nonzero(cell_plane == i)[0] for i in range(k)]
    for i in range(k):
        cent[i] = (counts[members[i], None] * cells.mean[members[i]]).sum(0) / counts[members[i]].sum()
    cos_thr = math.cos(math.radians(params.merge_angle_deg))
    sig = params.noise.sigma(cent[:, 2])
    dist = np.abs(cent @ P[:, :3].T + P[:, 3][None, :])  # (i, j): centroid of i to plane j
    cand = (dist <= params.merge_distance_sigma * sig[:, None]) & \
        (dist.T <= params.merge_distance_sigma * sig[None, :]) & ((P[:, :3] @ P[:, :3].T) >= cos_thr)
    close = np.zeros_like(cand)
    for i, j in zip(*np.nonzero(np.triu(cand, 1))):
        sel = np.concatenate([members[i], members[j]])
        plane, _ = plane_from_moments(counts[sel], cells.mean[sel], cells.cov[sel])
        r = (cells.mean[sel] @ plane[:3] + plane[3]) / cells.sigma[sel]
        close[i, j] = np.sqrt(np.average(r * r, weights=counts[sel])) <= params.merge_centroid_rms_sigma
    find = (sets := DisjointSets(k)).find

    for i, j in zip(*np.nonzero(np.triu(close, 1))):
        sets.union(int(i), int(j))
    roots = sorted({find(i) for i in range(k)})
    if len(roots) == k:
        return cell_plane, planes
    new_id = {r: n for n, r in enumerate(roots)}
    mapping = np.array([new_id[find(i)] for i in range(k)] + [-1])
    cell_plane = mapping[cell_plane]  # -1 indexes the appended -1
    merged = []
    for n in range(len(roots)):
        sel = cell_plane == n
        members = [i for i in range(k) if mapping[i] == n]
        if len(members) == 1:
            merged.append(planes[members[0]])
        else:
            merged.append(plane_from_moments(counts[sel], cells.mean[sel], cells.cov[sel])[0])
    return cell_plane, merged
