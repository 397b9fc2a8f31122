"""Stage 1–2 of the labeller (``labelling.ndt_ransac``): the NDT quadtree of a depth map. Square cells of
``cell_size_px`` pixels, their moments pooled exactly into coarser levels, each judged planar by its thickness,
view angle and children; the coarsest planar cell of each branch becomes a RANSAC unit. Also the reshapes between
the image and the per-cell pixel layout that the pixel stages use."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .geometry import eigen_batch, pixel_rays
from .params import NDTRansacParams


def blocks(a: np.ndarray, c: int, gh: int, gw: int) -> np.ndarray:
    """(gh·c, gw·c) -> (gh·gw, c·c): one row per cell, cells in row-major grid order."""
    return a.reshape(gh, c, gw, c).swapaxes(1, 2).reshape(gh * gw, c * c)


def unblocks(b: np.ndarray, c: int, gh: int, gw: int) -> np.ndarray:
    """(gh·gw, c·c) -> (gh·c, gw·c), the inverse of blocks."""
    return b.reshape(gh, gw, c, c).swapaxes(1, 2).reshape(gh * c, gw * c)


def dilate_grid(mask: np.ndarray) -> np.ndarray:
    """(..., gh, gw) bool -> 3×3 (8-neighbour) dilation of each (gh, gw) grid."""
    *lead, gh, gw = mask.shape
    p = np.zeros((*lead, gh + 2, gw + 2), bool)
    p[..., 1:-1, 1:-1] = mask
    out = np.zeros(mask.shape, bool)
    for dy in range(3):
        for dx in range(3):
            out |= p[..., dy:dy + gh, dx:dx + gw]
    return out


@dataclass
class Cells:
    """A quadtree of NDT cells over the image.

    Base grid: gh × gw cells of c × c pixels (M = gh·gw, P = c²), whose pixels are kept for the per-pixel steps.
    Units (U of them) are the planar cells RANSAC works on: the coarsest planar cell of each quadtree branch
    (c·2^l pixels for level l), so large flat areas give few precise units and boundaries fine ones.
    """

    c: int
    gh: int
    gw: int
    z: np.ndarray           # (M, P) float32 depth per base-cell pixel, 0 = missing
    rx: np.ndarray          # (M, P) float32 ray x/z
    ry: np.ndarray          # (M, P) float32 ray y/z
    unit_of_base: np.ndarray  # (M,) int64 unit covering each base cell, -1 = none
    count: np.ndarray       # (U,) valid pixels
    mean: np.ndarray        # (U, 3) float64 centroid, metres
    cov: np.ndarray         # (U, 3, 3) float64 covariance, m²
    normal: np.ndarray      # (U, 3) float64 unit normal, towards the camera
    offset: np.ndarray      # (U,) float64 d of the unit's own plane
    normal_error: np.ndarray  # (U,) radians, predicted normal uncertainty
    sigma: np.ndarray       # (U,) σ(z̄), metres
    level: np.ndarray       # (U,) quadtree level (cell side c·2^level pixels)
    z_smooth: Optional[np.ndarray] = None  # (M, P) float32 local mean depth (fill_smooth_px), 0 = missing


def _pool2x2(count: np.ndarray, mean: np.ndarray, cov: np.ndarray):
    """Exact moments of 2×2 groups of cells: (gh, gw) count, (gh, gw, 3) mean, (gh, gw, 3, 3) covariance ->
    the same for (gh/2, gw/2). Pooled as within-cell covariance + spread of the cell means (stable in float)."""
    gh, gw = count.shape
    n4 = count.reshape(gh // 2, 2, gw // 2, 2).astype(np.float64)
    m4 = mean.reshape(gh // 2, 2, gw // 2, 2, 3)
    c4 = cov.reshape(gh // 2, 2, gw // 2, 2, 3, 3)
    n = n4.sum((1, 3))
    safe = np.maximum(n, 1)
    mu = (n4[..., None] * m4).sum((1, 3)) / safe[..., None]
    dm = m4 - mu[:, None, :, None, :]
    scatter = c4 + dm[..., :, None] * dm[..., None, :]
    C = (n4[..., None, None] * scatter).sum((1, 3)) / safe[..., None, None]
    return n, mu, C


def _children_agree(child_stats, child_side: int, idx: np.ndarray, normal: np.ndarray, mean: np.ndarray,
                    sigma: np.ndarray, parent_gw: int, params: NDTRansacParams) -> np.ndarray:
    """(len(idx),) bool: the 2×2 children of parent cells ``idx`` are planar (where they have enough depth) and
    their centroids lie on the parent's plane. A centroid averages n pixels, so its tolerance σ·√(1/n + s²)
    (s = ``child_centroid_slack``) exposes a small surface inside a large, noisy cell that its thickness hides."""
    cnt, mu, _, planar, _ = child_stats
    py, px = idx // parent_gw, idx % parent_gw
    child_gw = parent_gw * 2
    ok = np.ones(len(idx), bool)
    d = -(normal * mean).sum(1)
    for dy in (0, 1):
        for dx in (0, 1):
            ci = (py * 2 + dy) * child_gw + px * 2 + dx
            n = cnt[ci]
            enough = n >= params.min_cell_valid_fraction * child_side * child_side
            ok &= planar[ci] | ~enough
            has = n >= 3
            dist = np.abs((mu[ci] * normal).sum(1) + d)
            tol = params.child_centroid_sigma * sigma * np.sqrt(1.0 / np.maximum(n, 1)
                                                                + params.child_centroid_slack ** 2)
            ok &= (dist <= tol) | ~has
    return ok


def compute_cells(depth: np.ndarray, intrinsics, params: NDTRansacParams) -> Cells:
    """NDT quadtree of a cleaned depth map (H, W) float32 (see prepare_depth)."""
    c = int(params.cell_size_px)
    levels = max(1, int(params.cell_levels))
    h, w = depth.shape
    top = c << (levels - 1)
    H, W = -(-h // top) * top, -(-w // top) * top
    gh, gw = H // c, W // c
    if (H, W) != (h, w):  # pad with missing depth so the grid covers the image
        depth = np.pad(depth, ((0, H - h), (0, W - w)))
    rx_img, ry_img = pixel_rays(H, W, intrinsics)
    z = blocks(depth, c, gh, gw)
    rx = blocks(rx_img, c, gh, gw)
    ry = blocks(ry_img, c, gh, gw)
    valid = z > 0
    count0 = valid.sum(1)
    m = gh * gw
    mean0 = np.zeros((m, 3))
    cov0 = np.zeros((m, 3, 3))
    sel = np.nonzero(count0 >= 3)[0]
    if len(sel):
        zs, vs, n = z[sel], valid[sel], count0[sel].astype(np.float32)
        # missing pixels have z = 0, hence X = Y = Z = 0: they drop out of the sums by themselves
        X, Y = rx[sel] * zs, ry[sel] * zs
        mx, my, mz = X.sum(1) / n, Y.sum(1) / n, zs.sum(1) / n
        dX = (X - mx[:, None]) * vs
        dY = (Y - my[:, None]) * vs
        dZ = (zs - mz[:, None]) * vs
        cxx, cyy, czz = (dX * dX).sum(1), (dY * dY).sum(1), (dZ * dZ).sum(1)
        cxy, cxz, cyz = (dX * dY).sum(1), (dX * dZ).sum(1), (dY * dZ).sum(1)
        C = np.stack([cxx, cxy, cxz, cxy, cyy, cyz, cxz, cyz, czz], 1).reshape(-1, 3, 3).astype(np.float64)
        cov0[sel] = C / n[:, None, None]
        mean0[sel] = np.stack([mx, my, mz], 1)
    # the quadtree levels, finest first, as grids
    grids = [(count0.reshape(gh, gw).astype(np.float64), mean0.reshape(gh, gw, 3), cov0.reshape(gh, gw, 3, 3))]
    for _ in range(1, levels):
        grids.append(_pool2x2(*grids[-1]))
    noise = params.noise
    f_px = float(np.sqrt(abs(intrinsics.fx * intrinsics.fy)))
    stats = []
    for lev, (cnt, mu, C) in enumerate(grids):
        side = c << lev
        cnt, mu, C = cnt.reshape(-1), mu.reshape(-1, 3), C.reshape(-1, 3, 3)
        ok = cnt >= params.min_cell_valid_fraction * side * side
        planar = np.zeros(len(cnt), bool)
        info = {}
        idx = np.nonzero(ok)[0]
        if len(idx):
            evals, nrm = eigen_batch(C[idx])
            evals = np.maximum(evals, 0.0)
            sig = noise.sigma(mu[idx, 2])
            good = np.sqrt(evals[:, 0]) <= params.cell_thickness_sigma * sig
            flip = (nrm * mu[idx]).sum(1) > 0
            nrm[flip] *= -1
            # normal uncertainty of a plane fit: rho = noise / in-plane spread. The spread is the smaller of the
            # measured λ1 and the cell's footprint (noise inflates λ1 exactly when it matters). The linearised
            # error rho/√n is too optimistic as rho grows (eigenvectors mix, quantisation steps and correlated
            # noise dominate): inflated by (1 + 8 rho²), and above max_normal_rho the normal is uninformative
            foot = side * mu[idx, 2] / f_px
            spread2 = np.minimum(evals[:, 1], foot * foot / 12.0)
            rho = np.sqrt(np.maximum(evals[:, 0], sig * sig) / np.maximum(spread2, 1e-12))
            nerr = np.arctan(rho / np.sqrt(cnt[idx]) * (1.0 + 8.0 * rho * rho))
            nerr[rho > params.max_normal_rho] = np.pi / 2
            # a cell straddling a depth edge is thin across the ray: its (well-defined) normal is perpendicular
            # to the ray. Noise-dominated cells have random normals and are not judged by them
            view_cos = np.abs((nrm * mu[idx]).sum(1)) / np.maximum(np.linalg.norm(mu[idx], axis=1), 1e-9)
            informative = nerr <= math.radians(params.uninformative_normal_deg)
            good &= (view_cos >= params.min_view_cosine) | ~informative
            if lev:
                good &= _children_agree(stats[lev - 1], c << (lev - 1), idx, nrm, mu[idx], sig, gw >> lev, params)
            planar[idx] = good
            info = {"idx": idx, "normal": nrm, "nerr": nerr, "sigma": sig}
        stats.append((cnt, mu, C, planar, info))
    # choose units top-down: a planar cell is a unit unless an ancestor already is
    unit_level, unit_index = [], []
    taken = np.zeros((gh >> (levels - 1), gw >> (levels - 1)), bool)
    for lev in range(levels - 1, -1, -1):
        glh, glw = gh >> lev, gw >> lev
        planar = stats[lev][3].reshape(glh, glw)
        new = planar & ~taken
        ids = np.nonzero(new.reshape(-1))[0]
        unit_level.append(np.full(len(ids), lev))
        unit_index.append(ids)
        taken = taken | new
        if lev:
            taken = np.repeat(np.repeat(taken, 2, 0), 2, 1)
    unit_level = np.concatenate(unit_level)
    unit_index = np.concatenate(unit_index)
    u = len(unit_level)
    count = np.zeros(u)
    mean = np.zeros((u, 3))
    cov = np.zeros((u, 3, 3))
    normal = np.zeros((u, 3))
    nerr = np.zeros(u)
    sigma = np.zeros(u)
    unit_of_base = np.full((gh, gw), -1, np.int64)
    for lev in range(levels):
        sel_u = np.nonzero(unit_level == lev)[0]
        if not len(sel_u):
            continue
        cnt, mu, C, _, info = stats[lev]
        gidx = unit_index[sel_u]
        pos = np.searchsorted(info["idx"], gidx)
        count[sel_u], mean[sel_u], cov[sel_u] = cnt[gidx], mu[gidx], C[gidx]
        normal[sel_u], nerr[sel_u], sigma[sel_u] = info["normal"][pos], info["nerr"][pos], info["sigma"][pos]
        glw = gw >> lev
        gy, gx = gidx // glw, gidx % glw
        side = 1 << lev
        for dy in range(side):  # paint the unit id on the base cells it covers
            for dx in range(side):
                unit_of_base[gy * side + dy, gx * side + dx] = sel_u
    offset = -(normal * mean).sum(1)
    z_smooth = None
    if params.fill_smooth_px > 0:
        import cv2

        from .fine import _box_mean  # the pixel stage's mean over the valid pixels of a window

        r = int(params.fill_smooth_px)
        v = (depth > 0).astype(np.float32)
        vsum = cv2.boxFilter(v, -1, (2 * r + 1, 2 * r + 1), normalize=False, borderType=cv2.BORDER_CONSTANT)
        zs = np.where(depth > 0, _box_mean(depth.astype(np.float32), 1.0 / np.maximum(vsum, 1.0), r), 0.0)
        z_smooth = blocks(zs.astype(np.float32), c, gh, gw)
    return Cells(c, gh, gw, z, rx, ry, unit_of_base.reshape(-1), count, mean, cov, normal, offset, nerr, sigma,
                 unit_level, z_smooth)
