"""How far could better splitting take the labeller? Oracles that let the ground truth decide.

Used by ``bench_labeller.py --oracles``. Each oracle starts from the labeller's output and splits its instances
with the help of the exact synthetic ground truth, so its recall is an upper bound for any rule that makes the
same kind of cut without the ground truth:

- ``perfect_splits``: every instance cut along the ground-truth boundaries (pieces under ``min_px`` stay with
  the instance's largest piece) — the bound for splitting of any kind;
- ``colour_region_oracle``: an instance's colour regions (components of the pixels off ``colour_edges``, the
  colour stage's candidates) become instances when the ground truth under them differs from that under the
  instance's largest region — the bound for cutting along colour edges;
- ``perfect_merges``: instances that lie (≥ 80 %) on one ground-truth plane joined — the bound for merging;
- ``colour_line_oracle``: straight thin dark or bright lines inside an instance (Hessian of CIELAB L, a Hough
  transform with orientation-consistent votes; the kind of line a gap between two cabinet doors draws) are cut
  along (``planesegnet.labelling.seams``' piece rules) when the ground truth 4 px to either side differs along
  most of the line — the bound for cutting along colour lines.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, find_objects

from planesegnet.labelling.colour import colour_edges
from planesegnet.labelling.pixels import min_instance_area
from planesegnet.labelling.seams import _pieces


def _min_area(params, shape) -> int:
    return min_instance_area(*shape, params)


def perfect_splits(pred: np.ndarray, gt: np.ndarray, min_px: int) -> np.ndarray:
    """pred cut along gt's boundaries; pieces under min_px pixels go to the prediction's largest piece."""
    key = pred.astype(np.int64) * (int(gt.max()) + 1) + gt
    keys, inv, cnt = np.unique(key.ravel(), return_inverse=True, return_counts=True)
    owner = keys // (int(gt.max()) + 1)
    new = np.arange(1, len(keys) + 1)
    for p in np.unique(owner[owner > 0]):
        mine = np.flatnonzero(owner == p)
        big = mine[np.argmax(cnt[mine])]
        new[mine[cnt[mine] < min_px]] = new[big]
    new[owner == 0] = 0
    return new[inv].reshape(pred.shape)


def perfect_merges(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, purity: float = 0.8) -> np.ndarray:
    """Instances with >= purity of their valid pixels on one ground-truth plane joined with the others on it."""
    K = int(pred.max())
    t = np.bincount(gt[valid].astype(np.int64) * (K + 1) + pred[valid], minlength=(int(gt.max()) + 1) * (K + 1))
    t = t.reshape(-1, K + 1)
    target = np.arange(K + 1)
    first = {}
    for p in range(1, K + 1):
        col = t[:, p]
        g = int(np.argmax(col))
        if col.sum() and g > 0 and col[g] >= purity * col.sum():
            target[p] = first.setdefault(g, p)
    return target[pred]


def _majority(gt_pixels: np.ndarray) -> int:
    return int(np.bincount(gt_pixels).argmax())


def colour_region_oracle(pred, gt, rgb, params, low=10.0, high=30.0) -> np.ndarray:
    """Colour regions of each instance whose ground truth differs from the instance's main region's, split off."""
    h, w = pred.shape
    min_group = _min_area(params, (h, w))
    edges = colour_edges(rgb, low, high, params.colour_blur_px)
    inside = (pred > 0) & ~edges
    _, comp = cv2.connectedComponents(inside.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    K = int(pred.max())
    key = np.where(inside, comp.astype(np.int64) * (K + 1) + pred, -1)
    keys, inv, cnt = np.unique(key.ravel(), return_inverse=True, return_counts=True)
    inv = inv.reshape(h, w)
    out, nxt = pred.copy(), K + 1
    owner = np.where(keys >= 0, keys % (K + 1), 0)
    for p in np.unique(owner[owner > 0]):
        mine = np.flatnonzero((owner == p) & (keys >= 0))
        main = mine[np.argmax(cnt[mine])]
        g_main = _majority(gt[inv == main])
        for r in mine[cnt[mine] >= min_group]:
            if r == main:
                continue
            m = inv == r
            g = _majority(gt[m])
            if g and g != g_main:
                out[m] = nxt
                nxt += 1
    on_edge = (pred > 0) & edges  # edge pixels: the nearest region pixel of the same instance
    if on_edge.any():
        _, (iy, ix) = distance_transform_edt(~inside, return_indices=True)
        same = on_edge & (pred[iy, ix] == pred)
        out[same] = out[iy, ix][same]
    return out


def thin_lines(rgb, sigma_px=1.0, min_curvature=2.0, ratio=2.0, side_px=3, symmetry=0.5, min_contrast=3.0):
    """Thin dark or bright line pixels: (mask, normal angle in radians) from the Hessian of CIELAB L."""
    L = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)[:, :, 0].astype(np.float32)
    g = cv2.GaussianBlur(L, (0, 0), sigma_px)
    ixx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    iyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    ixy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    half = np.sqrt(((ixx - iyy) * 0.5) ** 2 + ixy ** 2)
    l1, l2 = (ixx + iyy) * 0.5 + half, (ixx + iyy) * 0.5 - half
    first = np.abs(l1) >= np.abs(l2)
    big, small = np.where(first, l1, l2), np.where(first, l2, l1)
    ang = 0.5 * np.arctan2(2 * ixy, ixx - iyy) + np.where(first, 0.0, np.pi / 2)
    ys, xs = np.nonzero((np.abs(big) >= min_curvature) & (np.abs(big) >= ratio * np.abs(small)))
    H, W = L.shape
    ex, ey = np.cos(ang[ys, xs]), np.sin(ang[ys, xs])

    def at(o):
        return g[np.clip(np.round(ys + o * ey).astype(int), 0, H - 1), np.clip(np.round(xs + o * ex).astype(int), 0, W - 1)]

    a, b, c = at(side_px), at(-side_px), g[ys, xs]
    contrast = np.abs(c - 0.5 * (a + b))
    keep = (np.abs(a - b) <= symmetry * contrast) & (contrast >= min_contrast)  # a line, not a step edge
    mask = np.zeros((H, W), bool)
    mask[ys[keep], xs[keep]] = True
    return mask, ang


def _chord(reg, c, s, rho):
    """Pixel positions (x, y) of the line x·c + y·s = rho inside reg."""
    H0, W0 = reg.shape
    t = np.arange(-np.hypot(H0, W0), np.hypot(H0, W0), 1.0)
    px, py = rho * c - t * s, rho * s + t * c
    inb = (px >= 0) & (px < W0 - 0.5) & (py >= 0) & (py < H0 - 0.5)
    px, py = px[inb], py[inb]
    on = reg[np.round(py).astype(int), np.round(px).astype(int)]
    return px[on], py[on]


def line_candidates(mask, phi, reg, n_theta=180, spread=2, min_len=30, coverage=0.3, ang_tol_deg=10.0,
                    max_lines=10):
    """Straight lines (c, s, rho) through reg covered by mask pixels along >= coverage of their chord."""
    ys, xs = np.nonzero(mask)
    if len(ys) < min_len:
        return []
    phi = np.mod(phi[ys, xs], np.pi)
    th = np.deg2rad(np.arange(n_theta) * 180.0 / n_theta)
    ct, st = np.cos(th), np.sin(th)
    tb = np.round(phi / np.pi * n_theta).astype(np.int64) % n_theta
    diag = int(np.ceil(np.hypot(*reg.shape) / 2.0)) + 1
    acc = np.zeros((2 * diag + 2) * n_theta)
    for d in range(-spread, spread + 1):  # each pixel votes near its own orientation only
        t = np.mod(tb + d, n_theta)
        rho = (xs * ct[t] + ys * st[t]) / 2.0 + diag
        np.add.at(acc, rho.astype(np.int64) * n_theta + t, 1.0)
    acc = acc.reshape(-1, n_theta)
    out = []
    for _ in range(max_lines * 3):
        ri, ti = divmod(int(np.argmax(acc)), n_theta)
        if acc[ri, ti] < min_len * 0.3:
            break
        acc[max(ri - 3, 0):ri + 4][:, [(ti + d) % n_theta for d in range(-5, 6)]] = 0
        rho, c, s = (ri + 0.5 - diag) * 2.0, ct[ti], st[ti]
        length = len(_chord(reg, c, s, rho)[0])
        if length < min_len:
            continue
        dist = xs * c + ys * s - rho
        dang = np.abs(np.mod(phi - th[ti] + np.pi / 2, np.pi) - np.pi / 2)
        near = (np.abs(dist) <= 1.5) & (dang <= np.deg2rad(ang_tol_deg))
        covered = len(np.unique(np.round(-xs[near] * s + ys[near] * c).astype(int)))
        if covered >= coverage * length:
            out.append((c, s, rho))
    return out


def colour_line_oracle(pred, gt, rgb, params, side_px=4, agree=0.6) -> np.ndarray:
    """Instances cut along the thin colour lines across which the ground truth differs."""
    mask, phi = thin_lines(rgb)
    min_area = _min_area(params, pred.shape)
    K = int(pred.max())
    out, nxt = pred.copy(), K + 1
    for lab, box in enumerate(find_objects(pred, max_label=K), start=1):
        if box is None:
            continue
        reg = pred[box] == lab
        if reg.sum() < 4 * min_area:
            continue
        g = gt[box]
        H0, W0 = reg.shape
        good = []
        for c, s, rho in line_candidates(mask[box] & reg, phi[box], reg):
            px, py = _chord(reg, c, s, rho)

            def at(o):
                X = np.clip(np.round(px + o * c).astype(int), 0, W0 - 1)
                Y = np.clip(np.round(py + o * s).astype(int), 0, H0 - 1)
                return g[Y, X], reg[Y, X]

            (a, ra), (b, rb) = at(side_px), at(-side_px)
            ok = ra & rb & (a > 0) & (b > 0)
            if ok.sum() >= 10 and (a[ok] != b[ok]).mean() >= agree:
                good.append((c, s, rho))
        cut = _pieces(reg, good, min_area, params.seam_min_thickness_px) if good else None
        if cut is None:
            continue
        n, owner = cut
        sub = out[box]
        for k in range(2, n + 1):
            sub[owner == k] = nxt
            nxt += 1
    return out


def oracles(pred, gt, rgb, depth, params) -> dict:
    """name -> oracle labels for one frame (rgb may be None: colour oracles are skipped)."""
    valid = depth > 0
    res = {"perfect splits": perfect_splits(pred, gt, _min_area(params, pred.shape)),
           "perfect merges": perfect_merges(pred, gt, valid)}
    if rgb is not None:
        regions = colour_region_oracle(pred, gt, rgb, params)
        res["colour regions (oracle)"] = regions
        res["colour lines (oracle)"] = colour_line_oracle(pred, gt, rgb, params)
        both = colour_line_oracle(regions, gt, rgb, params)
        res["colour regions, then lines (oracle)"] = both
        res["both, then perfect merges"] = perfect_merges(both, gt, valid)
    return res
