"""Pixel-level refinement of the NDT-RANSAC labeller: small planes that no NDT cell fits inside.

Thin or small surfaces (a shelf board, a book row, a step front) are narrower than the NDT cells, so the cell
RANSAC never sees them, and the per-pixel assignment hands their pixels to a larger plane within the noise
tolerance. This stage finds them as smooth surface patches:

1. A box-filtered point map (window ``fine_window_px``) gives each pixel a local centroid and, from the cross
   product of centroid differences, a normal (integral images: a few full-image passes, no eigenproblems).
2. A pixel is a boundary if it has no depth, if the normals on either side of it differ by more than
   ``fine_crease_deg`` (a crease, or a depth step that the windows blend into a slope), or if its window is seen
   edge-on (``fine_min_view_cosine``: a window straddling a depth jump). Boundaries must show with two window
   sizes (``fine_window_px``, ``fine_window_large_px``), which removes most noise-made ones.
3. Connected components of non-boundary pixels are smooth patches; each one of at least ``fine_min_patch_px``
   pixels is fitted by IRLS and kept if planar (robust RMS within ``fine_max_rms_sigma``·σ, not curved, not
   seen edge-on).
4. A kept patch joins the plane it lies on (centroid within ``fine_same_plane_sigma``·σ and parallel, or its
   pixels explained by that plane); otherwise it becomes a plane of its own. Its pixels within
   ``pixel_distance_sigma``·σ of the plane are labelled; the boundary bands are left to the per-pixel fill.
5. A second round runs on the smooth pixels still unlabelled: a patch that leaked across a weak boundary into a
   larger plane fails its planarity test, but once that plane has taken its pixels the rest is clean.
"""
from __future__ import annotations

import math

import numpy as np

from .geometry import block_mean_2x2, fit_plane_irls, group_by_label, pixel_rays


def _box_mean(a: np.ndarray, inv_vsum: np.ndarray, r: int) -> np.ndarray:
    """Mean of ``a`` (0 where depth is missing) over the valid pixels of each (2r+1)² window."""
    import cv2

    return cv2.boxFilter(a, -1, (2 * r + 1, 2 * r + 1), normalize=False, borderType=cv2.BORDER_CONSTANT) * inv_vsum


def _diff(a: np.ndarray, k: int, axis: int) -> np.ndarray:
    """a[i + k] - a[i - k] along ``axis`` (0 = rows, 1 = columns); 0 within k of the border."""
    out = np.zeros_like(a)
    if axis == 1:
        out[:, k:-k] = a[:, 2 * k:] - a[:, :-2 * k]
    else:
        out[k:-k] = a[2 * k:] - a[:-2 * k]
    return out


def _boundaries(z: np.ndarray, v: np.ndarray, rx: np.ndarray, ry: np.ndarray, r: int, params, noise) -> np.ndarray:
    """(H, W) bool: surface boundaries seen with (2r+1)² windows (see the module docstring)."""
    import cv2

    h, w = z.shape
    k = max(1, r)
    vsum = cv2.boxFilter(v, -1, (2 * r + 1, 2 * r + 1), normalize=False, borderType=cv2.BORDER_CONSTANT)
    inv_vsum = 1.0 / np.maximum(vsum, 1.0)
    mz = _box_mean(z, inv_vsum, r)  # z = 0 where depth is missing, so the sums skip those pixels
    mx = _box_mean(rx * z, inv_vsum, r)
    my = _box_mean(ry * z, inv_vsum, r)
    # local normal = (centroid difference along x) × (centroid difference along y)
    ux, uy, uz = _diff(mx, k, 1), _diff(my, k, 1), _diff(mz, k, 1)
    vx, vy, vz = _diff(mx, k, 0), _diff(my, k, 0), _diff(mz, k, 0)
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    norm = np.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    boundary = (v == 0) | (vsum < 0.6 * (2 * r + 1) ** 2)
    # a window across a depth jump blends both sides into one steep "surface" that contains the viewing ray;
    # its centroids line up with that surface, so only its grazing orientation gives it away
    ray_norm = np.sqrt(rx * rx + ry * ry + 1.0)
    boundary |= np.abs(nx * rx + ny * ry + nz) < params.fine_min_view_cosine * ray_norm
    boundary[:k] = boundary[-k:] = True
    boundary[:, :k] = boundary[:, -k:] = True
    cos_crease = math.cos(math.radians(params.fine_crease_deg))
    for axis in (0, 1):
        # pixel i sees windows at i-k and i+k: their normals must agree (a depth step shows up here too, and
        # in the view test above: the blended normal of a window across it turns)
        sl_a = (slice(None), slice(0, w - 2 * k)) if axis else (slice(0, h - 2 * k), slice(None))
        sl_b = (slice(None), slice(2 * k, w)) if axis else (slice(2 * k, h), slice(None))
        sl_c = (slice(None), slice(k, w - k)) if axis else (slice(k, h - k), slice(None))
        dot = nx[sl_a] * nx[sl_b] + ny[sl_a] * ny[sl_b] + nz[sl_a] * nz[sl_b]
        boundary[sl_c] |= np.abs(dot) < cos_crease
    return boundary


def smooth_patches(depth: np.ndarray, intrinsics, params, noise) -> tuple[np.ndarray, int]:
    """Label smooth patches: returns (components (H, W) int32, 0 = boundary / missing; number of labels).

    Boundaries are found at two window sizes and kept where both agree (plus missing depth): noise makes
    scattered false boundaries with the small window, which the large one does not confirm, while the small
    window keeps true boundaries thin (the large one blurs them into wide bands).
    """
    import cv2

    h, w = depth.shape
    r = int(params.fine_window_px) // 2
    r_large = max(r, int(params.fine_window_large_px) // 2)
    if h <= 4 * r_large + 2 or w <= 4 * r_large + 2:  # too small for windows on both sides of a pixel
        return np.zeros((h, w), np.int32), 1
    rx, ry = pixel_rays(h, w, intrinsics)
    v = (depth > 0).astype(np.float32)
    z = depth.astype(np.float32)
    boundary = _boundaries(z, v, rx, ry, r, params, noise)
    if r_large > r:
        # the large-window boundaries at half resolution (4× cheaper; they only confirm the fine ones)
        h2, w2 = h // 2, w // 2
        v2 = block_mean_2x2(v)  # share of each block's pixels with depth
        z2 = block_mean_2x2(z) / np.maximum(v2, 0.25)  # mean depth of those pixels (z = 0 where missing)
        v2 = (v2 >= 0.5).astype(np.float32)
        z2 *= v2
        rx2 = rx[: 2 * h2 : 2, : 2 * w2 : 2] + 0.5 * (rx[0, 1] - rx[0, 0])
        ry2 = ry[: 2 * h2 : 2, : 2 * w2 : 2] + 0.5 * (ry[1, 0] - ry[0, 0])
        coarse = _boundaries(z2, v2, np.ascontiguousarray(rx2), np.ascontiguousarray(ry2), max(1, r_large // 2),
                             params, noise)
        up = np.ones((h, w), bool)
        up[: 2 * h2, : 2 * w2] = np.repeat(np.repeat(coarse, 2, 0), 2, 1)
        boundary &= up
        boundary |= v == 0
        k = max(1, r)
        boundary[:k] = boundary[-k:] = True
        boundary[:, :k] = boundary[:, -k:] = True
    ncomp, comp = cv2.connectedComponents((~boundary).astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    return comp, ncomp


def _best_plane_share(pts: np.ndarray, sig: np.ndarray, hypotheses: int = 64) -> float:
    """Largest fraction of ``pts`` (m, 3) within 1 σ of one plane through three of them (RANSAC with a fixed
    seed: the result depends only on the points). A tight band: a plane's chord through a cylinder or sphere
    holds few points within it, one of two joined planes most of its own."""
    n = len(pts)
    if n < 3:
        return 1.0
    rng = np.random.default_rng(n)
    idx = rng.integers(0, n, size=(hypotheses, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normal = np.cross(b - a, c - a)
    norm = np.linalg.norm(normal, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return 1.0
    normal = normal[ok] / norm[ok, None]
    offset = -(normal * a[ok]).sum(1)
    inliers = np.abs(pts @ normal.T + offset) <= sig[:, None]
    return float(inliers.mean(0).max())


def fit_patches(depth: np.ndarray, intrinsics, comp: np.ndarray, ncomp: int, params, noise, min_px: int):
    """Fit a plane to every smooth patch of at least ``min_px`` pixels.

    Returns (patches, curved): for the planar patches (robust RMS within ``fine_max_rms_sigma``·σ, not curved,
    not seen edge-on) tuples of (linear pixel indices (n,), plane (4,), centroid (3,), median depth m, a sample
    of about 200 points (m, 3) and their σ (m,)); and the pixel indices of the smoothly curved ones.
    """
    from .ransac import curvature_test

    h, w = depth.shape
    rx, ry = pixel_rays(h, w, intrinsics)
    flat = comp.reshape(-1)
    sizes = np.bincount(flat, minlength=ncomp)
    keep = sizes >= min_px
    keep[0] = False
    big = np.nonzero(keep)[0]
    if not len(big):
        return [], []
    # compact ids (small patches -> 0) so that grouping the pixels is one 16-bit radix sort
    compact = np.zeros(ncomp, np.int64)
    compact[big] = np.arange(1, len(big) + 1)
    order, starts = group_by_label(compact[flat], len(big) + 1)
    zf, rxf, ryf = depth.reshape(-1), rx.reshape(-1), ry.reshape(-1)
    out, curved_px = [], []
    for j in range(1, len(big) + 1):
        lin = order[starts[j]:starts[j + 1]]
        step = max(1, len(lin) // 800)  # 800 points pin a patch's plane far below σ
        sub = lin[::step]
        zz = zf[sub].astype(np.float64)
        pts = np.stack([rxf[sub] * zz, ryf[sub] * zz, zz], 1)
        sig = noise.sigma(zz)
        plane, wts = fit_plane_irls(pts, sigma_m=sig, iterations=2)
        res = (pts @ plane[:3] + plane[3]) / sig
        rms = math.sqrt(float(np.average(res * res, weights=wts)))
        centroid = pts.mean(0)
        cs = max(1, len(pts) // 400)
        # a sphere or a cylinder is one smooth patch that bends away from any plane
        curved, _ = curvature_test(pts[::cs], plane, wts[::cs] / np.square(sig[::cs]), params)
        if curved:
            # a curved surface, or two planes joined through a weak boundary? One plane holds a large share of
            # the latter's points, but only a thin strip of a sphere's or cylinder's
            if _best_plane_share(pts[::cs], sig[::cs]) < params.curved_max_plane_share:
                curved_px.append(lin)
            continue
        if rms > params.fine_max_rms_sigma or abs(plane[3]) < params.min_view_cosine * np.linalg.norm(centroid):
            continue
        few = max(1, len(pts) // 200)
        out.append((lin, plane, centroid, float(np.median(zz)), pts[::few], sig[::few]))
    return out, curved_px


def group_patches(patches: list, planes: list, params, noise) -> tuple[list, list]:
    """Give each patch to the plane it lies on, or make it a plane of its own.

    A patch lies on plane k if its centroid is within (``fine_same_plane_sigma`` + 3/√n)·σ of plane k (n pixels:
    the centroid's own uncertainty) and either their normals are within ``fine_same_angle_deg`` or plane k
    explains the patch's pixels (RMS residual within ``fine_max_rms_sigma``·σ): a small patch's own normal is
    unreliable, its fit to a known plane is not.
    Returns (plane index per patch, extended list of planes).
    """
    planes = list(planes)
    if not patches:
        return [], planes
    owner = []
    P = np.stack(planes) if planes else np.zeros((0, 4))
    cos_same = math.cos(math.radians(params.fine_same_angle_deg))
    for lin, plane, centroid, zmed, sample, sample_sig in patches:
        k = -1
        if len(P):
            off = np.abs(P[:, :3] @ centroid + P[:, 3])
            # the centroid of n noisy pixels is itself uncertain by σ/√n: small patches get that much more room
            near = off <= (params.fine_same_plane_sigma + 3.0 / math.sqrt(len(lin))) * noise.sigma(zmed)
            if near.any():
                idx = np.nonzero(near)[0]
                parallel = np.abs(P[idx, :3] @ plane[:3]) >= cos_same
                res = (sample @ P[idx, :3].T + P[idx, 3]) / sample_sig[:, None]
                explains = np.sqrt(np.mean(res * res, axis=0)) <= params.fine_max_rms_sigma
                ok = parallel | explains
                if ok.any():
                    k = int(idx[ok][np.argmin(off[idx][ok])])
        if k < 0:
            k = len(planes)
            planes.append(plane)
            P = np.vstack([P, plane[None]])  # later patches on the same new plane join it
        owner.append(k)
    return owner, planes


def paint_patches(depth, intrinsics, comp, ncomp, label_img, planes, params) -> tuple[list, list]:
    """Fit the patches of ``comp``, group them with ``planes`` and write their pixels (those within
    ``pixel_distance_sigma``·σ of their plane) into ``label_img`` in place; pixels of smoothly curved patches
    become -2 (no plane). Returns (the extended planes, the indices of the planes that received pixels)."""
    noise = params.noise
    patches, curved = fit_patches(depth, intrinsics, comp, ncomp, params, noise, params.fine_min_patch_px)
    owner, planes = group_patches(patches, planes, params, noise)
    h, w = depth.shape
    rx, ry = pixel_rays(h, w, intrinsics)
    zf, lf, rxf, ryf = depth.reshape(-1), label_img.reshape(-1), rx.reshape(-1), ry.reshape(-1)
    if curved:
        # curved surfaces: no plane may take their pixels (the fill skips -2), nor the boundary band around them,
        # which the patch lost to the window size
        import cv2

        veto = np.zeros(h * w, bool)
        veto[np.concatenate(curved)] = True
        size = 2 * (int(params.fine_window_large_px) // 2) + 1
        kern = np.ones((size, size), np.uint8)
        # the band pixel belongs to the curved surface if its depth lies within the curved pixels' depths
        # nearby (±10 %): a wall seen beside a cylinder is much farther and keeps its pixels
        zc = np.where(veto, zf, 0).astype(np.float32).reshape(h, w)
        z_hi = cv2.dilate(zc, kern).reshape(-1)
        z_lo = cv2.erode(np.where(veto.reshape(h, w), zc, np.float32(1e9)), kern).reshape(-1)
        band = (comp.reshape(-1) == 0) & (lf == -1) & (zf > 0) & (zf <= 1.1 * z_hi) & (zf >= 0.9 * z_lo)
        lf[veto | band] = -2
    for (lin, *_), g in zip(patches, owner):
        pl = planes[g]
        zz = zf[lin]
        r = np.abs(zz * (pl[0] * rxf[lin] + pl[1] * ryf[lin] + pl[2]) + pl[3])
        ok = r <= params.pixel_distance_sigma * noise.sigma(zz)
        lf[lin[ok]] = g
    return planes, sorted(set(owner))

