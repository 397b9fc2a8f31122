"""Seam stage of the NDT-RANSAC labeller: coplanar surfaces that a narrow gap separates.

Two cabinet doors, the drawers of a chest, a worktop against a wall unit, a board leaning on a wall: they lie
on one plane (or nearly) and touch in the image, so no plane test tells them apart, and the pixel stage's
boundaries need a depth step or a crease. Between them there is a gap a few millimetres wide through which the
sensor sees something farther away: a thin line of pixels behind the plane. One such pixel is lost in the
noise; a few hundred along a straight line are not. This stage, run on every instance after the others (at
half resolution: 2×2 block means halve the noise, so a gap 1–3 px wide keeps most of its contrast, for a
quarter of the work; the cut itself is made at full resolution):

1. Each instance's pixels (small holes closed, so gap pixels that the fill left out count too) get their
   distance behind the instance plane along the viewing ray, in units of σ(z) (far pixels are noisier).
2. Line candidates: a Hough transform of the blocks more than ``seam_deep_sigma`` robust standard deviations
   behind the plane. A groove gathers its votes in one ρ bin; a candidate must exceed the mean of the bins
   4–6 px either side by ``seam_hough_z`` times its Poisson deviation (a broad patch of deep pixels, a bent or
   noisy region, does not).
3. A candidate is a groove if it is at least ``seam_min_length_px`` long and its pixels (within 1.5 px of
   the line) lie on average at least ``seam_min_depth_m`` and ``seam_sigma`` standard errors behind the
   pixels 3.5–7 px on either side, both sides well filled (so not a line along the instance's border), and
   more of its pixels than of theirs lie over one robust deviation behind the sides' median, by
   ``seam_share_sigma`` binomial standard errors: a gap makes the whole line deep, while a few outliers far
   behind (flying pixels along a hole in real depth maps, which also raise the Hough votes) move only the mean.
4. The instance is cut along its grooves. Pieces of at least the minimum instance area that are at least
   ``seam_min_thickness_px`` thick across the cut become instances of their own (refitted by IRLS); the cut
   pixels and slivers join the nearest piece.

Depth alone decides, so the stage runs with or without RGB; ``seam_split=False`` turns it off.
"""
from __future__ import annotations

import numpy as np

from .geometry import block_mean_2x2, pixel_rays

_SCALE = 2                      # grooves are searched in blocks of 2×2 pixels; lengths below are in pixels
_THETAS = np.deg2rad(np.arange(180.0))  # line normal directions, 1° apart
_COS, _SIN = np.cos(_THETAS), np.sin(_THETAS)
_COS32, _SIN32 = _COS.astype(np.float32), _SIN.astype(np.float32)  # for the Hough votes
_CENTRE_PX = 1.5                # the groove: pixels this close to the line
_SIDE_PX = (3.5, 7.0)           # its surroundings: pixels this far on either side
_SIDE_FILL = 0.8                # each side needs this share of the pixels a full band would have
_MIN_CENTRE_SAMPLES = 10        # a groove needs at least this many (block) samples on its line
_MAX_CANDIDATES = 12            # Hough maxima verified per instance
_CUT_HALF_WIDTH_PX = 1.5        # the cut removes pixels this close to a groove line
_SHARE_DEEP_SD = 1.0            # the share test counts samples this many robust deviations behind the sides
_MIN_INSTANCE_AREAS = 4         # instances smaller than this many minimum instance areas are not searched


def _middle(a: np.ndarray) -> float:
    """The (upper) median of a non-empty array, without np.median's overhead."""
    k = len(a) // 2
    return float(np.partition(a, k)[k])


def _hough(x: np.ndarray, y: np.ndarray, diag: int) -> np.ndarray:
    """(2·diag + 1, 180) vote counts of points (x, y) over lines x·cos θ + y·sin θ = ρ (1-pixel ρ bins)."""
    nt = len(_THETAS)
    rho = x.astype(np.float32)[:, None] * _COS32 + y.astype(np.float32)[:, None] * _SIN32
    idx = (rho + diag).astype(np.int64) * nt + np.arange(nt)
    return np.bincount(idx.ravel(), minlength=(2 * diag + 1) * nt).reshape(2 * diag + 1, nt).astype(np.float64)


def _is_groove(xs, ys, r, behind, sd, c, s, rho, params) -> bool:
    """Step 3 of the module docstring for the line x·c + y·s = rho (half-resolution coordinates of the
    instance box); r: standardised distance behind the plane (robust deviation sd), behind: the same in
    metres."""
    centre_px, (lo, hi) = _CENTRE_PX / _SCALE, np.divide(_SIDE_PX, _SCALE)
    dist = xs * c + ys * s - rho
    near = np.abs(dist) <= hi + 1
    dist, along = dist[near], ys[near] * c - xs[near] * s
    r, behind = r[near], behind[near]
    centre = np.abs(dist) <= centre_px
    n_centre = int(centre.sum())
    if n_centre < _MIN_CENTRE_SAMPLES:
        return False
    t0, t1 = np.percentile(along[centre], [2, 98])  # the groove's extent along the line
    if (t1 - t0) * _SCALE < params.seam_min_length_px:
        return False
    inside = (along >= t0) & (along <= t1)
    side = inside & (np.abs(dist) >= lo) & (np.abs(dist) <= hi)
    left, right = side & (dist < 0), side & (dist > 0)
    n_left, n_right = int(left.sum()), int(right.sum())
    if min(n_left, n_right) < _SIDE_FILL * n_centre * (hi - lo) / (2 * centre_px):  # along the border
        return False
    g = r[centre].mean() - 0.5 * (r[left].mean() + r[right].mean())
    corr = max(params.noise_corr_px / _SCALE ** 2, 1.0)  # blocks per independent noise sample
    se = sd * np.sqrt(corr / n_centre + corr / (2 * min(n_left, n_right)))
    if g < params.seam_sigma * se:
        return False
    if behind[centre].mean() - 0.5 * (behind[left].mean() + behind[right].mean()) < params.seam_min_depth_m:
        return False
    sides = r[left | right]
    cut = _middle(sides) + _SHARE_DEEP_SD * sd
    share_c, share_s = float(np.mean(r[centre] > cut)), float(np.mean(sides > cut))
    n_eff = max(n_centre / corr, 1.0)
    return share_c - share_s >= params.seam_share_sigma * np.sqrt(max(share_s * (1.0 - share_s), 1e-3) / n_eff)


def _samples(reg, depth, rx, ry, plane, params):
    """Half-resolution samples of one instance's box (reg, depth, rx, ry: that box): (xs, ys, r, behind, sd,
    deep, shape) with r the standardised distance behind the plane, behind the same in metres, sd r's robust
    deviation, deep the samples far behind (Hough votes), shape the half-resolution box; None if too few."""
    import cv2

    if reg.shape[0] < 2 * _SCALE or reg.shape[1] < 2 * _SCALE:
        return None
    regc = cv2.morphologyEx(reg.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
    m = (regc & (depth > 0)).astype(np.float32)
    share = block_mean_2x2(m)  # share of each block's pixels that are the instance's, with depth
    ys, xs = np.nonzero(share >= 0.5)  # blocks with at least two of their four pixels
    if len(ys) < 2 * _MIN_CENTRE_SAMPLES:
        return None
    z = (block_mean_2x2(depth.astype(np.float32) * m)[ys, xs] / share[ys, xs]).astype(np.float64)
    # pinhole rays: x/z depends on the column only, y/z on the row only; a block's ray is its two columns' /
    # rows' mean
    ray_x = block_mean_2x2(rx[:1, :].repeat(2, 0))[0]
    ray_y = block_mean_2x2(ry[:, :1].repeat(2, 1))[:, 0]
    nr = plane[0] * ray_x[xs] + plane[1] * ray_y[ys] + plane[2]
    ok = np.abs(nr) > 1e-6
    ys, xs, z, nr = ys[ok], xs[ok], z[ok], nr[ok]
    behind = z + plane[3] / nr  # z − z_plane, metres (n·X + d = 0 along the ray at z_plane = −d / n·ray)
    r = behind / params.noise.sigma(z)
    r_sub = r[::2]  # robust centre and spread from half of the samples
    med = _middle(r_sub)
    sd = 1.4826 * _middle(np.abs(r_sub - med)) + 1e-9
    deep = r - med > params.seam_deep_sigma * sd
    if deep.sum() < _MIN_CENTRE_SAMPLES:
        return None
    return xs, ys, r, behind, sd, deep, share.shape


def _grooves(samples, params) -> list:
    """Groove lines (c, s, rho) in the full-resolution coordinates of one instance's box, from _samples()."""
    xs, ys, r, behind, sd, deep, shape = samples
    diag = int(np.ceil(np.hypot(*shape))) + 1
    votes = _hough(xs[deep], ys[deep], diag)
    # a groove gathers its votes in one ρ bin; the bins 2–3 either side give the local rate without it. Only
    # cells with enough votes to reach the threshold at all are scored (votes − beside ≥ z·√(beside + 1) ≥ z).
    nt = len(_THETAS)
    cand = np.flatnonzero(votes.reshape(-1) >= params.seam_hough_z)
    ri, ti = np.divmod(cand, nt)
    flat, rows = votes.reshape(-1), votes.shape[0]
    beside = np.zeros(len(cand))
    for off in (-3, -2, 2, 3):
        inside = (ri + off >= 0) & (ri + off < rows)
        beside[inside] += flat[cand[inside] + off * nt]
    beside /= 4.0
    score = (votes.reshape(-1)[cand] - beside) / np.sqrt(beside + 1.0)
    keep = score >= params.seam_hough_z
    order = np.argsort(-score[keep], kind="stable")
    ri, ti = ri[keep][order], ti[keep][order]
    lines, tried = [], []
    for r_i, t_i in zip(ri.tolist(), ti.tolist()):
        # a maximum suppresses its neighbourhood (±2 ρ bins, ±4°)
        if any(abs(r_i - a) <= 2 and min(abs(t_i - b), nt - abs(t_i - b)) <= 4 for a, b in tried):
            continue
        if len(tried) >= _MAX_CANDIDATES:
            break
        tried.append((r_i, t_i))
        rho = r_i + 0.5 - diag
        c, s = _COS[t_i], _SIN[t_i]
        if _is_groove(xs, ys, r, behind, sd, c, s, rho, params):
            # block (x, y) covers full-resolution pixels 2x, 2x + 1: x_full = 2·x + 0.5
            lines.append((c, s, _SCALE * rho + 0.5 * (_SCALE - 1) * (c + s)))
            if len(lines) >= params.seam_max_lines:
                break
    return lines


def _pieces(reg, lines, min_area, min_thickness):
    """Cut reg along the lines: (n, owner) with owner (box) = 1..n for reg's pixels (largest piece first), or
    None if fewer than two pieces qualify."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    h, w = reg.shape
    yy, xx = np.mgrid[0:h, 0:w]
    cut = np.zeros((h, w), bool)
    for c, s, rho in lines:
        cut |= np.abs(xx * c + yy * s - rho) <= _CUT_HALF_WIDTH_PX
    n, comp = cv2.connectedComponents((reg & ~cut).astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    size = np.bincount(comp[reg], minlength=n)
    size[0] = 0
    edge = cv2.dilate(cut.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & reg
    cut_len = np.bincount(comp[edge], minlength=n) / 2.0  # a piece's pixels along the cut, both rows
    big = [g for g in np.flatnonzero(size >= min_area) if size[g] >= min_thickness * max(cut_len[g], 1.0)]
    if len(big) < 2:
        return None
    big = sorted(big, key=lambda g: -size[g])
    rank = np.zeros(n, np.int32)
    rank[big] = np.arange(1, len(big) + 1)
    seeds = rank[comp] * reg
    _, (iy, ix) = distance_transform_edt(seeds == 0, return_indices=True)
    return len(big), np.where(reg, seeds[iy, ix], 0)


def split_at_grooves(labels: np.ndarray, planes: list, rms: list, depth: np.ndarray, intrinsics, params,
                     refit) -> tuple[np.ndarray, list, list]:
    """Cut instances along grooves (module docstring).

    labels (H, W) int32 (0 = none, k = planes[k-1]); planes, rms: per-instance lists; depth: cleaned metres
    (0 = missing); refit(ys, xs, plane0) -> (plane, rms, curved). Returns new (labels, planes, rms); new
    instances are appended (the caller sorts by area).
    """
    from scipy.ndimage import find_objects

    from .pixels import min_instance_area

    h, w = labels.shape
    K = len(planes)
    if K == 0:
        return labels, list(planes), list(rms)
    rx, ry = pixel_rays(h, w, intrinsics)
    valid = depth > 0
    min_area = min_instance_area(h, w, params)
    boxes = find_objects(labels, max_label=K)
    labels, planes, rms = labels.copy(), list(planes), list(rms)
    for lab in range(1, K + 1):
        box = boxes[lab - 1]
        if box is None:
            continue
        reg = labels[box] == lab
        if np.count_nonzero(reg) < _MIN_INSTANCE_AREAS * min_area:
            continue
        samples = _samples(reg, depth[box], rx[box], ry[box], planes[lab - 1], params)
        lines = _grooves(samples, params) if samples is not None else []
        if not lines:
            continue
        cut = _pieces(reg, lines, min_area, params.seam_min_thickness_px)
        if cut is None:
            continue
        n, owner = cut
        fits = []
        for k in range(1, n + 1):
            py, px = np.nonzero((owner == k) & valid[box])
            fits.append(refit(py + box[0].start, px + box[1].start, planes[lab - 1]))
        if any(curved for _, _, curved in fits):
            continue
        sub = labels[box]
        planes[lab - 1], rms[lab - 1] = fits[0][0], fits[0][1]
        for k in range(2, n + 1):
            planes.append(fits[k - 1][0])
            rms.append(fits[k - 1][1])
            sub[owner == k] = len(planes)
    return labels, planes, rms


__all__ = ["split_at_grooves"]
