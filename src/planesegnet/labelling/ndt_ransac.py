"""NDT-RANSAC plane instance segmentation of a depth map, with an optional colour stage for RGB-D (after Li et al.,
Remote Sensing 2017, "An Improved RANSAC for 3D Point Cloud Plane Segmentation Based on Normal Distribution
Transformation Cells").

Pipeline (vectorised numpy; one synthetic 640×480 frame in about 70–100 ms on one core, docs/BENCHMARKS.md):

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

import math
import zlib
from dataclasses import asdict, dataclass, fields
from typing import Optional

import numpy as np

from ..errors import InputError
from .geometry import (DepthNoise, eigen_batch, estimate_depth_noise, group_by_label, pixel_rays,
                       plane_from_moments, quadratic_curvature)

_CONNECTIVITY = 8
_BRIDGE_KERNEL = np.ones((7, 7), np.uint8)  # missing depth within 3 px of an occluder counts as occluder
_GAP_KERNEL = np.ones((5, 5), np.uint8)     # missing-depth gaps up to ~4 px wide inside a plane are bridged


@dataclass(frozen=True)
class NDTRansacParams:
    """Every threshold of the labeller, with its unit. Distances are in multiples of the depth-dependent sensor
    noise σ(z) = ``noise_floor_m`` + ``noise_quadratic_per_m``·z² (metres, z in metres)."""

    # --- input
    min_depth_m: float = 0.1             # depth below this (metres) counts as missing
    max_depth_m: float = 10.0            # depth above this (metres) counts as missing
    # --- sensor noise model σ(z) = a + b·z²
    noise_floor_m: float = 0.001         # a, metres
    noise_quadratic_per_m: float = 0.002  # b, 1/metre (σ in metres for z in metres); Kinect v1 ≈ 0.0015–0.004
    estimate_noise: bool = True          # estimate b from the frame itself (second differences of depth) ...
    noise_quadratic_range: tuple = (0.0008, 0.02)  # ... clipped to this range (1/metre)
    noise_corr_px: float = 9.0           # pixels per independent noise sample (the noise is correlated over a few
                                         # pixels): standard errors of means over regions and lines use n / this
    # --- NDT cells
    cell_size_px: int = 8                # side of the finest square NDT cell, pixels
    cell_levels: int = 4                 # quadtree levels: cells of 8, 16, 32, 64 px (coarsest planar is used)
    min_cell_valid_fraction: float = 0.3  # a cell needs this fraction of its pixels with depth
    cell_thickness_sigma: float = 2.0    # planar cell: √λ0 ≤ this · σ(z̄)
    child_centroid_sigma: float = 4.0    # a parent cell is planar only if each child centroid is within
    child_centroid_slack: float = 0.3    # this · σ · √(1/n_child + slack²) of the parent plane
    seed_max_normal_error_deg: float = 12.0  # cells with a noisier normal (degrees) can join but not seed
    max_normal_rho: float = 0.5          # noise / footprint above which a cell's normal is uninformative
    # --- RANSAC over cells
    hypotheses_per_round: int = 48       # seed cells scored per round
    cell_distance_sigma: float = 2.0     # cell inlier: |n·centroid + d| ≤ this · σ(z̄)
    inlier_angle_deg: float = 10.0       # cell inlier: normal angle ≤ this + 2 · its normal uncertainty...
    max_inlier_angle_deg: float = 25.0   # ... capped here (degrees)
    uninformative_normal_deg: float = 15.0  # units with a normal noisier than this join by distance alone
    min_view_cosine: float = 0.1         # |cos| between normal and viewing ray below this (grazing, or a cell
                                         # straddling a depth edge) disqualifies a cell or a plane
    local_optimisation_steps: int = 3    # refit + re-score iterations of the best hypothesis
    min_plane_cells: int = 3             # a plane needs this many inlier cells
    max_planes: int = 40                 # at most this many RANSAC planes per frame
    max_failed_rounds: int = 6           # stop after this many rejected hypotheses in a row
    # --- curved-surface rejection
    max_curvature_per_m: float = 1.0     # reject if the principal curvature exceeds this (1/m; radius 1 m) ...
    curvature_significance: float = 6.0  # ... by this many standard errors ...
    curvature_sag_sigma: float = 2.0     # ... and bends away from the plane by this · σ over the patch
    curved_max_plane_share: float = 0.3  # a curved patch of which no plane holds this share of its points
                                         # within 1 σ is a curved surface (not two joined planes): its pixels
                                         # are kept out of every plane
    # --- merging coplanar planes
    merge_angle_deg: float = 15.0        # candidates: normals within this angle (degrees) ...
    merge_distance_sigma: float = 2.0    # ... and each centroid within this · σ(z) of the other plane;
    merge_centroid_rms_sigma: float = 0.5  # merged if a joint fit leaves unit centroids within this · σ RMS
    # --- per-pixel assignment
    pixel_distance_sigma: float = 3.0    # pixel joins a plane if |n·X + d| ≤ this · σ(z)
    fill_smooth_px: int = 1              # a pixel goes to the plane closest to its local mean depth ((2·this+1)² px)
    # --- pixel-level refinement for planes smaller than the cells (see labelling/fine.py)
    fine_stage: bool = True              # run it
    fine_window_px: int = 5              # box window for local centroids / normals, pixels
    fine_window_large_px: int = 11       # second, larger window; a boundary must show at both scales
    fine_crease_deg: float = 30.0        # normals across a pixel differing more than this make a crease
    fine_min_view_cosine: float = 0.15   # a window seen more edge-on than this (|cos| to the ray) is a boundary
    fine_max_rms_sigma: float = 1.5      # a patch is planar if its robust RMS residual is within this · σ
    fine_same_plane_sigma: float = 0.35  # a patch within this · σ of a plane ...
    fine_same_angle_deg: float = 10.0    # ... and this parallel (degrees), or explaining its pixels, owns it
    fine_min_patch_px: int = 30          # smaller smooth patches are left to the per-pixel fill
    # --- colour stage, only when RGB is given (see labelling/colour.py)
    colour_split: bool = True            # peel colour regions standing off their plane (skirting, pictures, trims)
    colour_edge_low: float = 20.0        # Canny thresholds on 8-bit CIELAB channels (low ...
    colour_edge_high: float = 50.0       # ... and high)
    colour_blur_px: float = 1.0          # Gaussian blur σ before edge detection, pixels
    colour_max_edge_fraction: float = 0.3  # colour edges on more of the image than this are noise: not used
    colour_min_region_px: int = 30       # colour regions with fewer valid pixels are not judged
    colour_offset_min_m: float = 0.004   # a region stands off its plane by at least this (metres) ...
    colour_offset_sigma: float = 4.0     # ... and this many standard errors of its mean offset
    colour_close_px: int = 2             # regions on one side join across edge gaps up to 2·this+1 px
    colour_ring_px: int = 6              # a group must also stand off the plane pixels this close around it
    # --- seam stage: coplanar surfaces a narrow gap separates (see labelling/seams.py)
    seam_split: bool = True              # cut instances along straight grooves (doors, drawers, a worktop's edge)
    seam_deep_sigma: float = 2.0         # Hough votes: pixels this many robust deviations behind the plane
    seam_hough_z: float = 8.0            # a candidate line's votes above those of the lines beside it, in σ
    seam_min_length_px: int = 25         # shortest groove (pixels along it)
    seam_min_depth_m: float = 0.004      # a groove lies this far (metres) behind the pixels beside it ...
    seam_sigma: float = 5.0              # ... and this many standard errors
    seam_share_sigma: float = 3.0        # ... and more of its pixels are deep than beside it, by this many σ
    seam_min_thickness_px: int = 15      # a piece must be this thick across the cut (pixels)
    seam_max_lines: int = 8              # grooves per instance, at most
    # --- instances and clean-up
    min_plane_area_fraction: float = 0.0008  # instances smaller than this fraction of the image are dropped
    min_plane_area_px: int = 40          # ... and never smaller than this many pixels
    bridge_occlusions: bool = True       # connect a plane's parts through occluding / depth-less pixels
    irls_iterations: int = 3             # robust refit iterations per instance
    max_fit_points: int = 2000           # points (evenly subsampled) used for a robust refit
    seed: int = 0                        # RANSAC seed, mixed with the frame name for reproducibility

    @property
    def noise(self) -> DepthNoise:
        return DepthNoise(self.noise_floor_m, self.noise_quadratic_per_m)

    def replace(self, **changes) -> "NDTRansacParams":
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise InputError(f"unknown labeller parameter(s): {', '.join(sorted(unknown))}")
        d = asdict(self)
        d.update(changes)
        return NDTRansacParams(**d)

    def validate(self) -> "NDTRansacParams":
        if self.cell_size_px < 3:
            raise InputError(f"cell_size_px must be ≥ 3, got {self.cell_size_px}")
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise InputError("need 0 ≤ min_depth_m < max_depth_m")
        if self.noise_floor_m <= 0 and self.noise_quadratic_per_m <= 0:
            raise InputError("the noise model needs noise_floor_m > 0 or noise_quadratic_per_m > 0")
        return self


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


# ---------------------------------------------------------------------------------------------- helpers
def _blocks(a: np.ndarray, c: int, gh: int, gw: int) -> np.ndarray:
    """(gh·c, gw·c) -> (gh·gw, c·c): one row per cell, cells in row-major grid order."""
    return a.reshape(gh, c, gw, c).swapaxes(1, 2).reshape(gh * gw, c * c)


def _unblocks(b: np.ndarray, c: int, gh: int, gw: int) -> np.ndarray:
    """(gh·gw, c·c) -> (gh·c, gw·c), the inverse of _blocks."""
    return b.reshape(gh, gw, c, c).swapaxes(1, 2).reshape(gh * c, gw * c)


def _dilate_grid(mask: np.ndarray) -> np.ndarray:
    """(..., gh, gw) bool -> 3×3 (8-neighbour) dilation of each (gh, gw) grid."""
    *lead, gh, gw = mask.shape
    p = np.zeros((*lead, gh + 2, gw + 2), bool)
    p[..., 1:-1, 1:-1] = mask
    out = np.zeros(mask.shape, bool)
    for dy in range(3):
        for dx in range(3):
            out |= p[..., dy:dy + gh, dx:dx + gw]
    return out


class _DisjointSets:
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


# ---------------------------------------------------------------------------------------------- NDT cells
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
    z = _blocks(depth, c, gh, gw)
    rx = _blocks(rx_img, c, gh, gw)
    ry = _blocks(ry_img, c, gh, gw)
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
        z_smooth = _blocks(zs.astype(np.float32), c, gh, gw)
    return Cells(c, gh, gw, z, rx, ry, unit_of_base.reshape(-1), count, mean, cov, normal, offset, nerr, sigma,
                 unit_level, z_smooth)


# ---------------------------------------------------------------------------------------------- RANSAC
def _cauchy(r: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.square(r / scale))


def _curvature(points: np.ndarray, plane: np.ndarray, weights: np.ndarray, params: NDTRansacParams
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


def _is_curved(points: np.ndarray, plane: np.ndarray, weights: np.ndarray, params: NDTRansacParams) -> bool:
    return _curvature(points, plane, weights, params)[0]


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
        if _is_curved(cells.mean[sel], plane, wts, params):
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
    find = (sets := _DisjointSets(k)).find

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


# ---------------------------------------------------------------------------------------------- pixels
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
    lab_b = _blocks(lab, c, gh, gw)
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
    reach = _dilate_grid(cand.reshape(-1, gh, gw)).reshape(len(ks), m) & todo_cells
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
    return _unblocks(out, c, gh, gw)[:h, :w]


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
    find = (sets := _DisjointSets(k)).find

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


def _min_area(h: int, w: int, params: NDTRansacParams) -> int:
    return max(params.min_plane_area_px, int(round(params.min_plane_area_fraction * h * w)))


def split_instances(label_img: np.ndarray, depth: np.ndarray, intrinsics, planes: list[np.ndarray],
                    params: NDTRansacParams) -> list[np.ndarray]:
    """Per plane, connected components of its pixels (bridged through occluders / missing depth) ->
    list of (ys, xs) index arrays, one per instance of at least the minimum area."""
    import cv2

    h, w = label_img.shape
    min_area = _min_area(h, w, params)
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


def _refit_instance(ys, xs, depth, intrinsics, plane0, params) -> tuple[np.ndarray, float, bool]:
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
    curved = _is_curved(pts[::sub], plane, wts[::sub] / np.square(sig[::sub]), params)
    return plane, rms, curved


# ---------------------------------------------------------------------------------------------- main entry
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
        plane, rms, bent = _refit_instance(ys, xs, d, k, plane0, params)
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
        return _refit_instance(ys, xs, d, k, plane0, params)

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
