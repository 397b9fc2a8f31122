"""Public entry points of the labeller: ``label_frame`` (one RGB-D frame -> Planes) and ``fit_mask_planes``
(plane parameters for predicted masks, e.g. ``planeseg predict --depth``)."""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..errors import InputError
from .geometry import DepthNoise, estimate_depth_noise, fit_plane_irls, pixel_rays
from .ndt_ransac import NDTRansacParams, frame_rng, prepare_depth, segment_planes


def _intrinsics(intrinsics, shape):
    from ..data.rgbd import Intrinsics

    if intrinsics is None:
        raise InputError("intrinsics are missing: plane fitting needs fx, fy, cx, cy")
    k = Intrinsics.from_any(intrinsics)
    h, w = shape
    if k.width and k.height and (k.width, k.height) != (w, h):
        raise InputError(f"intrinsics are for {k.width}x{k.height} but the depth map is {w}x{h}")
    return k


def label_frame(rgb: Optional[np.ndarray], depth_m: np.ndarray, intrinsics, params: Optional[NDTRansacParams] = None,
                *, name: str = "", rng: Optional[np.random.Generator] = None):
    """Plane instances of one RGB-D frame by NDT-RANSAC.

    rgb: optional (H, W, 3) uint8 registered to the depth map (same size): its colour edges separate surfaces a few
    millimetres proud of a plane (skirting, pictures; ``colour_split``), depth does the rest;
    depth_m: (H, W) metres, 0 / NaN / inf = missing; intrinsics: Intrinsics, {"fx","fy","cx","cy"} or 3×3 K;
    params: NDTRansacParams (defaults if None); name: mixed into the RANSAC seed so that results do not depend
    on processing order (or pass ``rng``).
    Returns :class:`planesegnet.structures.Planes` with masks (N, H, W), boxes, scores = 1 and planes (N, 4)
    [nx, ny, nz, d] (n·X + d = 0, d ≥ 0, camera frame), largest first. No valid depth gives zero planes.
    """
    from ..structures import Planes

    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise InputError(f"depth must be (H, W) metres, got shape {depth.shape}")
    if rgb is not None:  # its shape is checked by segment_planes
        rgb = np.asarray(rgb)
        # floats in [0, 1] or [0, 255] and wider integers become 8 bits
        if rgb.dtype != np.uint8 and np.issubdtype(rgb.dtype, np.number):
            scale = 255.0 if np.issubdtype(rgb.dtype, np.floating) and np.nanmax(rgb, initial=0) <= 1.0 else 1.0
            rgb = np.clip(np.nan_to_num(rgb.astype(np.float64) * scale), 0, 255).astype(np.uint8)
    k = _intrinsics(intrinsics, depth.shape)
    params = params or NDTRansacParams()
    seg = segment_planes(depth, k, params, rng=rng if rng is not None else frame_rng(params.seed, name),
                         rgb=rgb)
    h, w = depth.shape
    if len(seg) == 0:
        return Planes.empty(h, w, with_planes=True)
    masks = seg.labels[None, :, :] == np.arange(1, len(seg) + 1)[:, None, None]
    return Planes.from_masks(masks, planes=seg.planes.astype(np.float32))


def fit_mask_planes(masks: np.ndarray, depth: np.ndarray, intrinsics, *, min_points: int = 30,
                    max_rms_sigma: Optional[float] = None, params: Optional[NDTRansacParams] = None,
                    **param_overrides) -> np.ndarray:
    """Plane parameters for given instance masks, with the labeller's robust (IRLS, Cauchy) fitter.

    masks (N, H, W) bool (e.g. predicted plane masks); depth (H, W) float32 metres (0/NaN/inf = missing);
    intrinsics as for label_frame. ``params`` / keyword overrides (any NDTRansacParams field, e.g.
    ``noise_quadratic_per_m=0.003``) set the noise model and iterations. A mask with fewer than ``min_points``
    valid depth pixels, or (if ``max_rms_sigma`` is given) a robust RMS residual above that many σ, gets a NaN row.
    Returns (N, 4) float32 [nx, ny, nz, d], n·X + d = 0, |n| = 1, d ≥ 0.
    """
    params = (params or NDTRansacParams()).replace(**param_overrides) if param_overrides else \
        (params or NDTRansacParams())
    masks = np.asarray(masks)
    if masks.ndim == 2:
        masks = masks[None]
    if masks.ndim != 3:
        raise InputError(f"masks must be (N, H, W), got shape {masks.shape}")
    d = prepare_depth(depth, params)
    if masks.shape[1:] != d.shape:
        raise InputError(f"masks are {masks.shape[2]}x{masks.shape[1]} but depth is {d.shape[1]}x{d.shape[0]}")
    k = _intrinsics(intrinsics, d.shape)
    out = np.full((len(masks), 4), np.nan, np.float32)
    if not len(masks):
        return out
    noise = params.noise
    if params.estimate_noise:
        b = estimate_depth_noise(d)
        if b is not None:
            lo, hi = params.noise_quadratic_range
            noise = DepthNoise(params.noise_floor_m, float(np.clip(b, lo, hi)))
    h, w = d.shape
    rx, ry = pixel_rays(h, w, k)
    valid = d > 0
    for i, m in enumerate(masks):
        sel = np.asarray(m, bool) & valid
        ys, xs = np.nonzero(sel)
        if len(ys) < max(3, min_points):
            continue
        step = max(1, len(ys) // params.max_fit_points)
        ys, xs = ys[::step], xs[::step]
        z = d[ys, xs].astype(np.float64)
        pts = np.stack([rx[ys, xs] * z, ry[ys, xs] * z, z], 1)
        sig = noise.sigma(z)
        plane, wts = fit_plane_irls(pts, sigma_m=sig, iterations=max(params.irls_iterations, 3) + 2)
        if max_rms_sigma is not None:
            r = (pts @ plane[:3] + plane[3]) / sig
            if np.sqrt(np.average(r * r, weights=wts)) > max_rms_sigma:
                continue
        out[i] = plane
    return out
