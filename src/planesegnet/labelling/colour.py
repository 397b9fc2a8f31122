"""Colour stage of the NDT-RANSAC labeller: surfaces a few millimetres proud of a plane, told apart by RGB.

A skirting board, a picture, a door trim or a poster stands 5–20 mm off its wall. Under Kinect-like noise
(σ ≈ 1–3 cm at 2–4 m) no pixel or cell test separates it, so the depth stages label it part of the wall. Its
colour usually differs, though, and over the hundreds of pixels inside one colour region a 1 cm offset is
many standard errors. This stage, run when the frame has RGB:

1. Colour edges: Canny on each CIELAB channel of the (lightly blurred) image, OR-ed. If they cover more than
   ``colour_max_edge_fraction`` of the image, the image is noise to this stage (or not of this scene) and the
   stage does not run.
2. For each instance, the connected components (4-connected) of its pixels off the edges are colour regions.
   Each region's mean signed distance to the instance plane (from every second pixel in x and y) is compared
   with its standard error,
   σ̄ / √(n / ``noise_corr_px``) (sensor noise is correlated over a few pixels, so n pixels are worth
   fewer independent samples).
3. A region stands off the plane if that mean is at least ``colour_offset_min_m`` and ``colour_offset_sigma``
   standard errors. The instance's largest region is the plane itself and never stands off.
4. Regions standing off on the same side are joined across the edge pixels between them (a closing of
   ``colour_close_px``). A group of at least the minimum instance area must also stand off the plane pixels
   in a ring of ``colour_ring_px`` around it (same two thresholds): real depth maps warp by several mm over a
   wall, which moves a region and its surroundings alike. It is then refitted by IRLS and, unless curved,
   becomes an instance of its own.

Texture (floor tiles, wood grain, a printed picture) makes many regions, but coplanar regions show no offset
and stay where they are: colour alone never splits a plane, depth has to agree.
"""
from __future__ import annotations

import numpy as np

from .geometry import pixel_rays

_DENSE_MAX_REGIONS = 4_000_000  # components × (instances + 1) up to which region ids are used uncompacted


def colour_edges(rgb: np.ndarray, low: float, high: float, blur_px: float) -> np.ndarray:
    """(H, W) bool edge map: Canny (thresholds ``low`` / ``high`` on 8-bit CIELAB channels) after a Gaussian blur
    of ``blur_px`` pixels (σ), OR-ed over the three channels."""
    import cv2

    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(blur_px))
    lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB)
    edges = np.zeros(img.shape[:2], bool)
    for c in range(3):
        edges |= cv2.Canny(np.ascontiguousarray(lab[:, :, c]), float(low), float(high), L2gradient=True) > 0
    return edges


def split_by_colour(labels: np.ndarray, planes: list, rms: list, depth: np.ndarray, intrinsics, edges: np.ndarray,
                    params, refit) -> tuple[np.ndarray, list, list]:
    """Peel colour regions that stand off their instance's plane into instances of their own (module docstring).

    labels (H, W) int32 (0 = none, k = planes[k-1]); planes, rms: per-instance lists; depth: cleaned metres
    (0 = missing); edges (H, W) bool: colour_edges() of the RGB image registered to depth;
    refit(ys, xs, plane0) -> (plane, rms, curved).
    Returns new (labels, planes, rms); new instances are appended (the caller sorts by area).
    """
    import cv2
    from scipy.ndimage import find_objects

    h, w = labels.shape
    K = len(planes)
    if K == 0:
        return labels, list(planes), list(rms)
    rx, ry = pixel_rays(h, w, intrinsics)
    valid = depth > 0
    P = np.vstack([np.zeros((1, 4)), np.asarray(planes, np.float64).reshape(-1, 4)])
    # colour regions: the pixels of one instance in one 4-connected component off the edges (components are
    # found once for the whole image; a component spanning two instances is two regions: region id =
    # component · (K + 1) + instance; a region may then connect through another instance's speckle)
    inside = (labels > 0) & ~edges
    n, comp = cv2.connectedComponents(inside.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    # region statistics from every second pixel in each direction (neighbouring pixels share most of their
    # noise, so a quarter of them carry nearly all of the information, at a quarter of the cost)
    sub = (slice(None, None, 2), slice(None, None, 2))
    sel = np.nonzero((inside[sub] & valid[sub]).reshape(-1))[0]
    lab_s, z_s = labels[sub].reshape(-1)[sel], depth[sub].reshape(-1)[sel].astype(np.float32)
    code = comp[sub].reshape(-1)[sel].astype(np.int64) * (K + 1) + lab_s
    dense = n * (K + 1) <= _DENSE_MAX_REGIONS  # region ids index arrays directly; else compact them (rare)
    if dense:
        regions, c = np.arange(n * (K + 1)), code
    else:
        regions, c = np.unique(code, return_inverse=True)
    n = len(regions)
    P32 = P.astype(np.float32).T.copy()  # one gather per coefficient (float32 is plenty for mm residuals)
    r_s = (rx[sub].reshape(-1)[sel] * P32[0][lab_s] + ry[sub].reshape(-1)[sel] * P32[1][lab_s]
           + P32[2][lab_s]) * z_s + P32[3][lab_s]  # signed distance to the instance plane, metres
    cnt = 4.0 * np.bincount(c, minlength=n)  # valid pixels, estimated
    owner = regions % (K + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = 4.0 * np.bincount(c, weights=r_s, minlength=n) / cnt
        sig = 4.0 * np.bincount(c, weights=params.noise.sigma(z_s), minlength=n) / cnt
        se = sig / np.sqrt(np.maximum(cnt / params.noise_corr_px, 1.0))
        off = (cnt >= params.colour_min_region_px) & (np.abs(mean) >= params.colour_offset_min_m) \
            & (np.abs(mean) >= params.colour_offset_sigma * se)
    order = np.flatnonzero(cnt)
    order = order[np.argsort(cnt[order], kind="stable")]
    largest = np.full(K + 1, -1, np.int64)
    largest[owner[order]] = order  # the last (largest) region of each instance wins: the plane itself
    off[largest[largest >= 0]] = False
    candidates = np.unique(owner[off])
    candidates = candidates[candidates > 0]
    if not len(candidates):
        return labels, list(planes), list(rms)
    side_of = np.where(off, np.sign(np.nan_to_num(mean)), 0).astype(np.int8)
    off_codes, off_side = regions[off], side_of[off]  # sorted, like regions
    min_group = max(params.min_plane_area_px, int(params.min_plane_area_fraction * h * w))
    close = np.ones((2 * params.colour_close_px + 1,) * 2, np.uint8) if params.colour_close_px > 0 else None
    ring_kernel = np.ones((2 * params.colour_ring_px + 1,) * 2, np.uint8)
    boxes = find_objects(labels, max_label=K)
    labels = labels.copy()
    planes, rms = list(planes), list(rms)
    corr = params.noise_corr_px
    for lab in candidates:
        if boxes[lab - 1] is None:
            continue
        ys, xs = boxes[lab - 1]
        reg = labels[ys, xs] == lab
        ok, z, ee = valid[ys, xs], depth[ys, xs], edges[ys, xs]
        rr = (rx[ys, xs] * P[lab, 0] + ry[ys, xs] * P[lab, 1] + P[lab, 2]) * z + P[lab, 3]  # signed distance, m
        ss = params.noise.sigma(np.where(ok, z, 1.0))
        # side (+1 / -1 / 0) of each pixel's region: look its code up among the regions standing off
        code_px = comp[ys, xs].astype(np.int64) * (K + 1) + lab
        if dense:
            side = side_of[code_px] * reg
        else:
            pos = np.minimum(np.searchsorted(off_codes, code_px), len(off_codes) - 1)
            side = np.where(reg & (off_codes[pos] == code_px), off_side[pos], 0).astype(np.int8)
        for sgn in (1, -1):
            m = (side == sgn).astype(np.uint8)
            if not m.any():
                continue
            if close is not None:
                m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, close)
            m = m.astype(bool) & reg & (side != -sgn)
            ng, groups = cv2.connectedComponents(m.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
            sizes = np.bincount(groups[m & ok], minlength=ng)
            for g in np.flatnonzero(sizes >= min_group):
                if g == 0:
                    continue
                gm = (groups == g) & (labels[ys, xs] == lab)
                gv = gm & ok
                npx = int(gv.sum())
                if npx < min_group:
                    continue
                # confirm against the plane right around the group: slow warps of real depth maps (several
                # mm over a wall) move a region and its surroundings alike, a skirting or picture does not
                ring = cv2.dilate(gm.astype(np.uint8), ring_kernel).astype(bool) & reg & ~gm & ok & (side == 0) & ~ee
                nring = int(ring.sum())
                if nring < params.colour_min_region_px:
                    continue
                dr = float(rr[gv].mean() - rr[ring].mean())
                se2 = (np.square(ss[gv].mean()) / max(npx / corr, 1.0)
                       + np.square(ss[ring].mean()) / max(nring / corr, 1.0))
                if abs(dr) < params.colour_offset_min_m or abs(dr) < params.colour_offset_sigma * np.sqrt(se2):
                    continue
                gy, gx = np.nonzero(gv)
                plane, res, curved = refit(gy + ys.start, gx + xs.start, planes[lab - 1])
                if curved:
                    continue
                planes.append(plane)
                rms.append(res)
                labels[ys, xs][gm] = len(planes)
    return labels, planes, rms


__all__ = ["colour_edges", "split_by_colour"]
