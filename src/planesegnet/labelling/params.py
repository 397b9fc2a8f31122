"""The labeller's thresholds (``NDTRansacParams``), shared by every stage of ``labelling.ndt_ransac``."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from ..errors import InputError
from .geometry import DepthNoise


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
