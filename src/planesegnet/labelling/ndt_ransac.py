"""NDT-RANSAC plane instance segmentation of a depth map, with an optional colour stage for RGB-D (after Li et al.,
Remote Sensing 2017, "An Improved RANSAC for 3D Point Cloud Plane Segmentation Based on Normal Distribution
Transformation Cells").

Pipeline (vectorised numpy; one synthetic 640×480 frame in about 70–100 ms on one core, docs/BENCHMARKS.md). This
module runs the stages in order (``segment_planes``); stages 1–2 live in labelling/cells.py, 3–5 in
labelling/ransac.py, 6 in labelling/fine.py, 7–9 in labelling/pixels.py, 10 in labelling/colour.py, 11 in
labelling/seams.py, and every threshold in labelling/params.py:

0. The depth noise model σ(z) = a + b·z² (metres) takes b from the frame itself (second differences of depth,
   see geometry.estimate_depth_noise), so one set of thresholds, all in units of σ, fits different sensors.
1. Back-project the depth map; split the image into square NDT cells of ``cell_size_px`` pixels and compute
   each cell's point count, mean and 3×3 covariance (block reshapes, no per-pixel loops). 2×2 groups of cells
   are pooled exactly into a quadtree of ``cell_levels`` levels (8, 16, 32, 64 px).
2. Planarity from the covariance eigenvalues λ0 ≤ λ1 ≤ λ2: a cell is planar if √λ0 (its thickness) is within
   ``cell_thickness_sigma``·σ(z̄), it is not seen edge-on, and (for a parent) its children are planar with
   centroids on its plane. The coarsest planar cell of each branch is a RANSAC unit: far, noisy surfaces get
   large units with usable normals, boundaries small ones. A unit's normal uncertainty is predicted from the
   noise and its footprint; units with uninformative normals join planes by distance only and never seed.
3. RANSAC over units: the minimal sample is ONE planar cell (centroid + normal). A hypothesis' inliers are the
   units whose centroid is within ``cell_distance_sigma``·σ(z) of it and whose normal is within
   ``inlier_angle_deg`` (widened by the unit's own normal uncertainty). Scores are point counts; many
   hypotheses are scored at once as matrix products. The best one is locally optimised: robust refit from the
   pooled moments of its inlier units (Cauchy IRLS weights), re-scoring, repeated.
4. Curved surfaces are rejected: a quadratic fitted to the inlier units' centroids (later to the pixels of
   each patch and instance) must not show a principal curvature above ``max_curvature_per_m`` that is
   significant at ``curvature_significance`` standard errors. Spheres and cylinders fail; their cells never
   seed again.
5. Coplanar planes found in separate rounds are merged (a joint fit must keep the unit centroids on it).
6. Pixel stage (labelling/fine.py): smooth surface patches between creases and depth steps, each fitted by
   IRLS, either belong to a RANSAC plane or become planes of their own (planes smaller than any cell).
7. Assignment of the remaining points: every pixel without a plane goes to the plane present in its 3×3 cell
   neighbourhood that is closest to the pixel's local mean depth (a (2·``fill_smooth_px``+1)² window: where two
   planes lie within the noise of each other, the raw depth would scatter the pixels between them like salt and
   pepper), if the pixel itself is within ``pixel_distance_sigma``·σ(z). Planes found twice are merged again.
8. Each plane's pixels are split into connected components: coplanar but separate surfaces (two desks at one
   height) become separate instances. Components connect through pixels that occlude the plane (a chair in
   front of a wall) and through narrow depth gaps, not through pixels behind the plane.
9. Clean-up: components below the minimum area are dropped; each instance is refitted by IRLS on its own
   pixels, checked once more for curvature, and unassigned pixels are offered to the refitted planes.
10. With RGB (labelling/colour.py): colour regions inside an instance that stand a few millimetres off its
   plane (skirting, pictures, trims) become instances of their own; colour never splits a plane alone.
11. Seams (labelling/seams.py): an instance is cut along straight grooves, lines of pixels a few millimetres
   behind its plane (the gap between two cabinet doors or drawers, a worktop against a wall unit), found by a
   Hough transform and confirmed against the pixels on both sides.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import InputError
from .cells import compute_cells
from .geometry import estimate_depth_noise
from .params import NDTRansacParams
from .pixels import fill_pixels, merge_labelled_planes, refit_instance, split_instances
from .ransac import merge_coplanar, ransac_cells


@dataclass
class Segmentation:
    """Result of :func:`segment_planes`.

    labels: (H, W) int32, 0 = no plane, k = instance k (1-based), instances sorted by area, largest first
    planes: (N, 4) float64 [nx, ny, nz, d], n·X + d = 0, d ≥ 0
    rms_m:  (N,) float64 robust RMS point-to-plane residual of each instance, metres
    """

    labels: np.ndarray
    planes: np.ndarray
    rms_m: np.ndarray

    def __len__(self) -> int:
        return len(self.planes)


def frame_rng(seed: int, name: str = "") -> np.random.Generator:
    """A generator that depends only on (seed, frame name): results do not depend on processing order."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())])


def prepare_depth(depth, params: NDTRansacParams) -> np.ndarray:
    """Validate and clean a depth map: (H, W) float metres -> float32 with NaN/inf/out-of-range set to 0."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InputError(f"depth must be a (H, W) array in metres, got shape {d.shape}")
    if d.shape[0] < 2 or d.shape[1] < 2:
        raise InputError(f"depth map too small: {d.shape[1]}x{d.shape[0]}")
    if not np.issubdtype(d.dtype, np.number):
        raise InputError(f"depth must be numeric, got dtype {d.dtype}")
    d = d.astype(np.float32, copy=True)
    bad = ~np.isfinite(d) | (d < params.min_depth_m) | (d > params.max_depth_m)
    d[bad] = 0.0
    return d


def segment_planes(depth, intrinsics, params: Optional[NDTRansacParams] = None, *,
                   rng: Optional[np.random.Generator] = None, rgb: Optional[np.ndarray] = None) -> Segmentation:
    """Plane instances of one depth map.

    depth (H, W) float metres (0, NaN, inf = missing); intrinsics: Intrinsics / dict / 3×3 K;
    rng: RANSAC generator (default: seeded by params.seed); rgb: optional (H, W, 3) uint8 image registered to
    the depth map, for the colour stage (``colour_split``). Returns a :class:`Segmentation`.
    A depth map without valid pixels gives zero planes.
    """
    from ..data.rgbd import Intrinsics

    params = (params or NDTRansacParams()).validate()
    k = Intrinsics.from_any(intrinsics)
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
        if rgb.shape[:2] != np.shape(depth):
            dh, dw = np.shape(depth)[:2]
            raise InputError(f"RGB is {rgb.shape[1]}x{rgb.shape[0]} but depth is {dw}x{dh} (RGB must be at the depth "
                             "map's size); register and resize them to one size first")
        if rgb.dtype != np.uint8:
            raise InputError(f"rgb must be uint8, got {rgb.dtype}")
    d = prepare_depth(depth, params)
    edges = None  # colour edges, for the colour stage
    if rgb is not None and params.colour_split:
        from .colour import colour_edges

        edges = colour_edges(rgb, params.colour_edge_low, params.colour_edge_high, params.colour_blur_px)
        if edges.mean() > params.colour_max_edge_fraction:  # an image of noise (or not of this scene): unused
            edges = None
    if params.estimate_noise:
        b = estimate_depth_noise(d)
        if b is not None:
            lo, hi = params.noise_quadratic_range
            params = params.replace(noise_quadratic_per_m=float(np.clip(b, lo, hi)))
    h, w = d.shape
    rng = rng if rng is not None else frame_rng(params.seed)
    empty = Segmentation(np.zeros((h, w), np.int32), np.zeros((0, 4)), np.zeros(0))
    if not (d > 0).any():
        return empty
    cells = compute_cells(d, k, params)
    cell_plane, planes = ransac_cells(cells, params, rng)
    if not planes and not params.fine_stage:
        return empty
    cell_plane, planes = merge_coplanar(cells, cell_plane, planes, params)
    label_img = np.full((h, w), -1, np.int32)
    if params.fine_stage:
        from .fine import paint_patches, smooth_patches

        comp, ncomp = smooth_patches(d, k, params, params.noise)
        planes, _ = paint_patches(d, k, comp, ncomp, label_img, planes, params)
    label_img = fill_pixels(cells, label_img, cell_plane, planes, params)
    if params.fine_stage:
        # second round on what is left: a smooth patch that leaked across a weak boundary into a larger plane
        # fails its planarity test, but once that plane has taken its pixels, the rest is a clean patch
        import cv2

        left = ((comp > 0) & (label_img == -1)).astype(np.uint8)
        ncomp2, comp2 = cv2.connectedComponents(left, connectivity=4, ltype=cv2.CV_32S)
        planes, painted = paint_patches(d, k, comp2, ncomp2, label_img, planes, params)
        if painted:
            label_img = fill_pixels(cells, label_img, cell_plane, planes, params, only=painted)
    curved = label_img < -1
    label_img[curved] = -1
    if params.fine_stage:
        label_img, planes = merge_labelled_planes(label_img, d, k, planes, params)
    instances = split_instances(label_img, d, k, planes, params)
    labels = np.zeros((h, w), np.int32)
    out_planes, out_rms, out_area = [], [], []
    for ys, xs in instances:
        plane0 = planes[int(label_img[ys[0], xs[0]])]
        plane, rms, bent = refit_instance(ys, xs, d, k, plane0, params)
        if bent:
            continue
        out_planes.append(plane)
        out_rms.append(rms)
        out_area.append(len(ys))
        labels[ys, xs] = len(out_planes)
    if not out_planes:
        return empty
    # second fill with the refitted instance planes: pixels a coarse plane missed by a few mm of tilt
    pending = labels - 1
    pending[curved & (pending < 0)] = -2  # curved surfaces stay out of every plane
    labels = np.maximum(fill_pixels(cells, pending, np.full(len(cells.count), -1), out_planes, params), -1) + 1

    def refit(ys, xs, plane0):  # for the stages that cut instances into new ones
        return refit_instance(ys, xs, d, k, plane0, params)

    if edges is not None:  # colour_split and a usable RGB image
        from .colour import split_by_colour

        labels, out_planes, out_rms = split_by_colour(labels, out_planes, out_rms, d, k, edges, params, refit)
    if params.seam_split:
        from .seams import split_at_grooves

        labels, out_planes, out_rms = split_at_grooves(labels, out_planes, out_rms, d, k, params, refit)
    out_area = np.bincount(labels.reshape(-1), minlength=len(out_planes) + 1)[1:]
    order = np.argsort(-np.asarray(out_area), kind="stable")
    remap = np.zeros(len(order) + 1, np.int32)
    remap[order + 1] = np.arange(1, len(order) + 1)
    return Segmentation(remap[labels], np.stack(out_planes)[order], np.asarray(out_rms)[order])


__all__ = ["NDTRansacParams", "Segmentation", "segment_planes", "compute_cells", "frame_rng", "prepare_depth"]
