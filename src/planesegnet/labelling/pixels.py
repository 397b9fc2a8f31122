"""Stages 7–9 of the labeller (``labelling.ndt_ransac``): pixels given to the planes of their cell
neighbourhood, planes found twice merged on their pixels, each plane split into connected instances (bridged
through occluders and narrow depth gaps), and each instance refitted on its own pixels."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .cells import Cells, blocks, dilate_grid, unblocks
from .geometry import group_by_label, pixel_rays
from .params import NDTRansacParams
from .ransac import DisjointSets, is_curved

_CONNECTIVITY = 8
_BRIDGE_KERNEL = np.ones((7, 7), np.uint8)  # missing depth within 3 px of an occluder counts as occluder
_GAP_KERNEL = np.ones((5, 5), np.uint8)     # missing-depth gaps up to ~4 px wide inside a plane are bridged


def fill_pixels(cells: Cells, label_img: np.ndarray, unit_plane: np.ndarray, planes: list,
                params: NDTRansacParams, only: Optional[list] = None) -> np.ndarray:
    """Assign the still unassigned pixels with depth: each goes to the closest plane among those present in
    its 3×3 base-cell neighbourhood (by pixels already labelled or by RANSAC units), if within
    ``pixel_distance_sigma``·σ(z). label_img (H, W) int32, -1 = none; returns the filled copy. ``only``
    restricts the candidates to those plane indices (the others were tried on these pixels before)."""
    h, w = label_img.shape
    c, gh, gw = cells.c, cells.gh, cells.gw
    n_planes = len(planes)
    if n_planes == 0:
        return label_img
    lab = np.full((gh * c, gw * c), -1, np.int32)
    lab[:h, :w] = label_img
    lab_b = blocks(lab, c, gh, gw)
    m, p = lab_b.shape
    z = cells.z
    todo = (lab_b == -1) & (z > 0)  # -2 marks pixels of curved surfaces, which no plane may take
    # which planes each base cell already holds: one bincount over (cell, label + 1)
    key = (np.arange(m)[:, None] * (n_planes + 1) + (np.maximum(lab_b, -1) + 1)).reshape(-1)
    present = np.bincount(key, minlength=m * (n_planes + 1)).reshape(m, n_planes + 1)[:, 1:] > 0
    base_unit_plane = np.append(unit_plane, -1)[cells.unit_of_base]
    # work on the list of pixels to fill only (usually a small share of the image), not on whole cells
    t_cell, t_pos = np.nonzero(todo)
    if not len(t_cell):
        return label_img
    tz = z[t_cell, t_pos]
    tzs = None
    if cells.z_smooth is not None:
        tzs = cells.z_smooth[t_cell, t_pos]
        tzs = np.where(tzs > 0, tzs, tz)
    trx, try_ = cells.rx[t_cell, t_pos], cells.ry[t_cell, t_pos]
    inv_tau = 1.0 / (params.pixel_distance_sigma * params.noise.sigma(tz))
    best = np.full(len(t_cell), np.inf, np.float32)
    choice = np.full(len(t_cell), -1, np.int32)
    # todo pixels come out of np.nonzero grouped by cell: cell i holds entries start[i] : start[i] + count[i]
    count = np.bincount(t_cell, minlength=m)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    todo_cells = count > 0
    ks = np.arange(n_planes) if only is None else np.asarray(only, np.int64)
    # the cells each plane may fill: those around a cell that holds it, all planes in one dilation
    cand = present[:, ks].T | (base_unit_plane[None, :] == ks[:, None])  # (len(ks), m)
    reach = dilate_grid(cand.reshape(-1, gh, gw)).reshape(len(ks), m) & todo_cells
    for i, k in enumerate(ks.tolist()):
        cc = np.flatnonzero(reach[i])
        if not len(cc):
            continue
        n_sel = count[cc]
        # the entries of the candidate cells, without touching the others: ranges start[cc] + 0..n_sel-1
        sel = np.repeat(start[cc] - np.concatenate([[0], np.cumsum(n_sel)[:-1]]), n_sel) + np.arange(n_sel.sum())
        n = np.asarray(planes[k], np.float32)
        nr = n[0] * trx[sel] + n[1] * try_[sel] + n[2]
        r = np.abs(tz[sel] * nr + n[3]) * inv_tau[sel]
        # choose by the local mean depth (less noise), admit by the pixel's own depth
        key = r if tzs is None else np.abs(tzs[sel] * nr + n[3]) * inv_tau[sel]
        better = (key < best[sel]) & (r <= 1.0)
        upd = sel[better]
        best[upd] = key[better]
        choice[upd] = k
    out = lab_b.copy()
    got = choice >= 0
    out[t_cell[got], t_pos[got]] = choice[got]
    return unblocks(out, c, gh, gw)[:h, :w]


def _components(mask: np.ndarray, bridge: Optional[np.ndarray]) -> tuple[int, np.ndarray]:
    import cv2

    support = mask if bridge is None else (mask | bridge)
    n, comp = cv2.connectedComponents(support.astype(np.uint8), connectivity=_CONNECTIVITY, ltype=cv2.CV_32S)
    return n, comp


def merge_labelled_planes(label_img: np.ndarray, depth: np.ndarray, intrinsics, planes: list,
                          params: NDTRansacParams) -> tuple[np.ndarray, list]:
    """Merge planes (after the pixel stages) that are one geometric plane, judged on their pixels.

    Candidates: normals within ``merge_angle_deg`` and each centroid within ``merge_distance_sigma``·σ of the
    other plane. Merged if a joint robust fit leaves both pixel sets' mean residuals within
    (``fine_same_plane_sigma`` + 3/√n)·σ (means over n pixels: a picture 2 cm proud of a wall stays apart).
    Returns (label_img with merged ids, planes; merged planes refitted).
    """
    from .geometry import fit_plane_irls

    k = len(planes)
    if k < 2:
        return label_img, planes
    h, w = label_img.shape
    rx, ry = pixel_rays(h, w, intrinsics)
    order, starts = group_by_label(label_img.reshape(-1) + 1, k + 1)
    zf, rxf, ryf = depth.reshape(-1), rx.reshape(-1), ry.reshape(-1)
    pts, cent, counts = [], np.zeros((k, 3)), np.diff(starts)[1:]
    for i in range(k):
        lin = order[starts[i + 1]:starts[i + 2]]
        lin = lin[:: max(1, len(lin) // 1000)]
        z = zf[lin].astype(np.float64)
        p = np.stack([rxf[lin] * z, ryf[lin] * z, z], 1)
        pts.append(p)
        cent[i] = p.mean(0) if len(p) else np.nan
    P = np.stack(planes)
    sig = params.noise.sigma(cent[:, 2])
    dist = np.abs(cent @ P[:, :3].T + P[:, 3][None, :])
    cos_thr = math.cos(math.radians(params.merge_angle_deg))
    with np.errstate(invalid="ignore"):
        cand = (dist <= params.merge_distance_sigma * sig[:, None]) & \
            (dist.T <= params.merge_distance_sigma * sig[None, :]) & ((P[:, :3] @ P[:, :3].T) >= cos_thr)
    find = (sets := DisjointSets(k)).find

    for i, j in zip(*np.nonzero(np.triu(cand, 1))):
        if len(pts[i]) < 3 or len(pts[j]) < 3 or find(int(i)) == find(int(j)):
            continue
        both = np.concatenate([pts[i], pts[j]])
        s_both = params.noise.sigma(both[:, 2])
        joint, _ = fit_plane_irls(both, sigma_m=s_both, iterations=2)
        ok = True
        for q, n_px in ((pts[i], counts[i]), (pts[j], counts[j])):
            mean_r = abs(float(np.mean(q @ joint[:3] + joint[3])))
            tol = params.fine_same_plane_sigma + 3.0 / math.sqrt(max(min(n_px, len(q)), 1))
            ok &= mean_r <= tol * float(params.noise.sigma(np.median(q[:, 2])))
        if ok:
            sets.union(int(i), int(j))
    roots = sorted({find(i) for i in range(k)})
    if len(roots) == k:
        return label_img, planes
    new_id = {r: n for n, r in enumerate(roots)}
    mapping = np.array([new_id[find(i)] for i in range(k)] + [-1], np.int32)
    merged = []
    for n, r in enumerate(roots):
        members = [i for i in range(k) if find(i) == r]
        if len(members) == 1:
            merged.append(planes[members[0]])
        else:
            q = np.concatenate([pts[i] for i in members])
            merged.append(fit_plane_irls(q, sigma_m=params.noise.sigma(q[:, 2]), iterations=2)[0])
    return mapping[label_img], merged


def min_instance_area(h: int, w: int, params: NDTRansacParams) -> int:
    return max(params.min_plane_area_px, int(round(params.min_plane_area_fraction * h * w)))


def split_instances(label_img: np.ndarray, depth: np.ndarray, intrinsics, planes: list[np.ndarray],
                    params: NDTRansacParams) -> list[np.ndarray]:
    """Per plane, connected components of its pixels (bridged through occluders / missing depth) ->
    list of (ys, xs) index arrays, one per instance of at least the minimum area."""
    import cv2

    h, w = label_img.shape
    min_area = min_instance_area(h, w, params)
    rx, ry = pixel_rays(h, w, intrinsics)
    # per-pixel terms of the occluder test that do not depend on the plane, once for all planes (their crops
    # overlap); the same elementwise operations as per crop, so the same values
    tau_img = params.pixel_distance_sigma * params.noise.sigma(depth)
    valid, hole = depth > 0, (label_img < 0) & (depth <= 0)
    # rays vary along one axis each (rx by column, ry by row): n·ray of a crop from one row and one column of
    # them, still (n0·rx + n1·ry) + n2 per pixel, in the dtypes of the full-grid expression
    rx_col, ry_row = rx[0], ry[:, 0]
    instances = []
    # pixels grouped by plane, one pass instead of one comparison per plane
    order, starts = group_by_label(label_img.reshape(-1) + 1, len(planes) + 1)
    sizes = np.diff(starts)
    for k, plane in enumerate(planes):
        if sizes[k + 1] < min_area:
            continue
        lin = order[starts[k + 1]:starts[k + 2]]
        ys, xs = lin // w, lin % w
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        crop = np.zeros((y1 - y0, x1 - x0), bool)
        crop[ys - y0, xs - x0] = True
        n, comp = _components(crop, None)
        if n <= 2:  # already one piece: nothing to split or bridge
            instances.append((ys, xs))
            continue
        bridge = None
        if params.bridge_occlusions:
            box = (slice(y0, y1), slice(x0, x1))
            zc = depth[box]
            nr = (plane[0] * rx_col[x0:x1])[None, :] + (plane[1] * ry_row[y0:y1])[:, None]
            nr += plane[2]
            resid = zc * nr
            resid += plane[3]
            # occluder: the viewing ray meets the plane (n·ray < 0) behind the observed point (residual > τ)
            occluding = (label_img[box] != k) & valid[box] & (nr < 0) & (resid > tau_img[box])
            # depth-less pixels bridge next to an occluder (its shadow / silhouette) and across gaps of a few
            # pixels (dropout lines, speckle); a wide hole is no evidence that the plane continues
            near = cv2.dilate(occluding.astype(np.uint8), _BRIDGE_KERNEL) > 0
            closed = cv2.morphologyEx(crop.astype(np.uint8), cv2.MORPH_CLOSE, _GAP_KERNEL) > 0
            bridge = occluding | (hole[box] & (near | closed))
        n, comp = _components(crop, bridge)
        if n <= 2:  # one component (label 1) besides the background
            instances.append((ys, xs))
            continue
        comp_of = comp[ys - y0, xs - x0]
        comp_sizes = np.bincount(comp_of, minlength=n)
        for cid in np.nonzero(comp_sizes >= min_area)[0]:
            sel = comp_of == cid
            instances.append((ys[sel], xs[sel]))
    return instances


def refit_instance(ys, xs, depth, intrinsics, plane0, params) -> tuple[np.ndarray, float, bool]:
    """IRLS refit on the instance's pixels; returns (plane, robust rms metres, curved?)."""
    from .geometry import fit_plane_irls

    h, w = depth.shape
    rx, ry = pixel_rays(h, w, intrinsics)
    step = max(1, len(ys) // params.max_fit_points)  # a few thousand points fix a plane to well below σ
    ys, xs = ys[::step], xs[::step]
    z = depth[ys, xs].astype(np.float64)
    pts = np.stack([rx[ys, xs] * z, ry[ys, xs] * z, z], 1)
    sig = params.noise.sigma(z)
    plane, wts = fit_plane_irls(pts, sigma_m=sig, iterations=params.irls_iterations, initial=plane0)
    r = pts @ plane[:3] + plane[3]
    rms = float(np.sqrt(np.average(np.square(r), weights=wts)))
    sub = max(1, len(pts) // 800)
    # robust weights: pixels the fill took from a neighbouring face along a crease must not pass for curvature
    curved = is_curved(pts[::sub], plane, wts[::sub] / np.square(sig[::sub]), params)
    return plane, rms, curved
