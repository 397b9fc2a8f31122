"""Plane observations of one frame: masks, camera-frame planes and an uncertainty from each plane's inliers.

Three sources behind one call, ``source(frame) -> list[PlaneObservation]``:
``none`` (points-only SLAM), ``labeller`` (NDT-RANSAC on the depth, ``planesegnet.labelling.label_frame``) and
``network`` (PlaneSegNet masks, planes fitted to the depth inside each mask with ``fit_mask_planes``, as
``planeseg predict --depth`` does).

Uncertainty: with the robust RMS residual σ_r of a plane's inliers (n of them) and their in-plane spread s (RMS
distance from the centroid c), the normal is known to about σ_n = σ_r / (s·√n) and the offset d, which is the
plane's distance at the camera centre, to σ_d = √(σ_r²/n + (|c|·σ_n)²). Depth noise is correlated between
neighbouring pixels and real depth has a smooth bias, so n counts at most ``max_independent`` pixels and both
sigmas have floors.

Quality gate: a plane is used only if at least ``min_inlier_fraction`` of its mask's depth pixels lie within 3 σ_s
of it, σ_s(z) = 1 mm + 1.5 mm/m²·z² the sensor's depth noise. The bundled network's masks on tum_fr1_rpy have a
median fraction of 0.65 (the labeller's 0.90): many bleed over edges onto other surfaces, and their planes, though
fitted robustly, were observations with the floors' confidence. Without the gate they cost 31 % of ATE there.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from .geometry import backproject_pixels


@dataclass
class PlaneParams:
    min_area_fraction: float = 0.01       # smaller masks are not used
    max_independent: int = 400            # effective number of independent depth samples per plane
    normal_sigma_floor_rad: float = 0.01
    offset_sigma_floor_m: float = 0.005
    offset_sigma_per_m: float = 0.005     # floor grows with distance (depth bias grows with range)
    sample_points: int = 3000             # depth pixels per plane used for the fit statistics and the map
    labeller_width: int = 320             # the labeller runs on depth subsampled to at most this width
    fit_width: int = 320                  # network masks: planes fitted on masks and depth at most this wide
    sensor_floor_m: float = 0.001         # depth noise of the sensor: σ_s(z) = floor + quadratic · z²
    sensor_quadratic_per_m: float = 0.0015  # (the labeller's DepthNoise; Kinect-type sensors)
    # a mask whose depth is mostly not on its plane (a network mask bleeding over an edge, a non-planar blob) is
    # no observation: at least this fraction of its depth pixels must lie within 3 σ_s of the plane
    min_inlier_fraction: float = 0.5


def min_plane_px(params: PlaneParams, h: int, w: int) -> float:
    """The fewest pixels (of the mask, and of its valid depth) a plane observation needs in an h×w frame."""
    return max(params.min_area_fraction * h * w, 30)


@dataclass
class PlaneObservation:
    """plane (4,) [nx, ny, nz, d] camera frame, d ≥ 0; sigmas (3,) (σ_n, σ_n, σ_d); mask (H, W) bool;
    points (M, 3) camera-frame inlier samples, colours (M, 3) uint8; area_px."""

    plane: np.ndarray
    sigmas: np.ndarray
    mask: np.ndarray
    points: np.ndarray
    colours: np.ndarray
    area_px: int


def observations_from_masks(masks: np.ndarray, planes: np.ndarray, depth: np.ndarray, K, rgb: Optional[np.ndarray],
                            params: PlaneParams, rng: np.random.Generator) -> list[PlaneObservation]:
    """Masks (N, H, W) bool with planes (N, 4) (NaN rows skipped) -> observations with their uncertainty."""
    h, w = depth.shape
    out = []
    min_px = min_plane_px(params, h, w)
    valid = depth > 0
    for mask, plane in zip(masks, planes):
        if not np.all(np.isfinite(plane)):
            continue
        area = int(np.count_nonzero(mask))
        if area < min_px:  # the pixels with depth are fewer still
            continue
        rows = np.flatnonzero(mask.any(1))
        cols = np.flatnonzero(mask.any(0))
        r0, c0 = rows[0], cols[0]
        sel = mask[r0:rows[-1] + 1, c0:cols[-1] + 1] & valid[r0:rows[-1] + 1, c0:cols[-1] + 1]
        ys, xs = np.nonzero(sel)     # inside the mask's box: the same pixels in the same order, fewer to scan
        if len(ys) < min_px:
            continue
        ys, xs = ys + r0, xs + c0
        if len(ys) > params.sample_points:
            pick = rng.choice(len(ys), params.sample_points, replace=False)
            ys, xs = ys[pick], xs[pick]
        pts = backproject_pixels(xs.astype(np.float64), ys.astype(np.float64), depth[ys, xs].astype(np.float64), K)
        abs_r = np.abs(pts @ plane[:3] + plane[3])  # distances of the mask's depth points from its plane
        sigma_r = 1.4826 * float(np.median(abs_r)) + 1e-4
        sensor = params.sensor_floor_m + params.sensor_quadratic_per_m * np.square(pts[:, 2])
        inl = abs_r < 3 * sigma_r
        if inl.sum() < 30 or np.mean(abs_r < 3 * sensor) < params.min_inlier_fraction:
            continue
        pts_in = pts[inl]
        c = pts_in.mean(0)
        spread = float(np.sqrt(np.mean(np.sum((pts_in - c) ** 2, 1)))) + 1e-3
        n_eff = min(int(inl.sum() * area / max(len(ys), 1)), params.max_independent)
        sigma_n = max(sigma_r / (spread * np.sqrt(n_eff)), params.normal_sigma_floor_rad)
        dist = float(np.linalg.norm(c))
        sigma_d = max(np.sqrt(sigma_r ** 2 / n_eff + (dist * sigma_n) ** 2),
                      params.offset_sigma_floor_m + params.offset_sigma_per_m * dist)
        colours = rgb[ys[inl], xs[inl]] if rgb is not None else np.full((len(pts_in), 3), 128, np.uint8)
        out.append(PlaneObservation(np.asarray(plane, np.float64), np.array([sigma_n, sigma_n, sigma_d]), mask,
                                    pts_in, colours, area))
    return out


class NoPlanes:
    name = "none"

    def __call__(self, frame) -> list[PlaneObservation]:
        return []


class LabellerPlanes:
    """NDT-RANSAC planes of the depth (subsampled to ``labeller_width``), masks brought back to full size."""

    name = "labeller"

    def __init__(self, params: PlaneParams | None = None):
        self.params = params or PlaneParams()
        self.rng = np.random.default_rng(0)

    def __call__(self, frame) -> list[PlaneObservation]:
        from ..labelling import label_frame

        depth, K = frame.depth, frame.intrinsics
        h, w = depth.shape
        s = max(1, int(np.ceil(w / self.params.labeller_width)))
        small_depth = depth[::s, ::s]
        small_rgb = frame.rgb[::s, ::s] if frame.rgb is not None else None
        hs, ws = small_depth.shape
        small_K = type(K)(K.fx / s, K.fy / s, K.cx / s, K.cy / s, ws, hs)
        found = label_frame(small_rgb, np.ascontiguousarray(small_depth), small_K, name=frame.name,
                            rng=self.rng)
        if len(found) == 0:
            return []
        masks = found.masks.numpy()
        planes = found.planes.numpy().astype(np.float64)
        # masks that cannot reach the minimum area at full size (each small pixel becomes at most (s+1)² pixels)
        # are left out before the upsampling; observations_from_masks would drop them anyway
        big = masks.reshape(len(masks), -1).sum(1) * (s + 1) ** 2 >= min_plane_px(self.params, h, w)
        masks, planes = masks[big], planes[big]
        if s > 1 and len(masks):
            masks = np.stack([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
                              for m in masks])
        return observations_from_masks(masks, planes, depth, K, frame.rgb, self.params, self.rng)


class NetworkPlanes:
    """PlaneSegNet masks (the bundled model or ``model``) with planes fitted to the depth inside each mask."""

    name = "network"

    def __init__(self, model=None, params: PlaneParams | None = None):
        from ..api import PlaneSegNet

        self.model = model if isinstance(model, PlaneSegNet) else PlaneSegNet.from_pretrained(model)
        self.params = params or PlaneParams()
        self.rng = np.random.default_rng(0)

    def __call__(self, frame) -> list[PlaneObservation]:
        from ..labelling import fit_mask_planes

        if frame.rgb is None:
            return []
        pred = self.model.predict(frame.rgb)
        if len(pred) == 0:
            return []
        masks = pred.masks.numpy().astype(bool)
        # the robust fit on masks and depth subsampled to fit_width: a plane's parameters do not depend on the
        # pixel grid, and a quarter of the pixels still leaves thousands per plane (the fit caps them anyway)
        K, (h, w) = frame.intrinsics, frame.depth.shape
        s = max(1, int(np.ceil(w / self.params.fit_width)))
        small_K = type(K)(K.fx / s, K.fy / s, K.cx / s, K.cy / s, len(range(0, w, s)), len(range(0, h, s)))
        planes = fit_mask_planes(masks[:, ::s, ::s], np.ascontiguousarray(frame.depth[::s, ::s]),
                                 small_K).astype(np.float64)
        return observations_from_masks(masks, planes, frame.depth, frame.intrinsics, frame.rgb, self.params,
                                       self.rng)


def plane_source(kind: str, model=None, params: PlaneParams | None = None):
    """'none' | 'labeller' | 'network' -> a callable frame -> list[PlaneObservation]."""
    from ..errors import InputError

    if kind == "none":
        return NoPlanes()
    if kind == "labeller":
        return LabellerPlanes(params)
    if kind == "network":
        return NetworkPlanes(model, params)
    raise InputError(f"--planes must be network, labeller or none, got {kind!r}")
