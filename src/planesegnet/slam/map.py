"""The map: global planes with their parameters, voxel-downsampled coloured inlier points and extent.

Points are kept per keyframe in the keyframe's camera frame, so the final map follows the optimised keyframe
poses (``rebuild``); ``points`` (world, as placed when observed) serve association during the run.

Two map planes of one tracking segment that turn out coplanar and adjacent (a wall first seen in two pieces, cut
by an armchair in front of it, whose gap later fills in) are merged (``coplanar_adjacent``, ``merge``): the older
id stays, the other's points and observations move to it, and ``merged`` maps the retired id to the kept one.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from scipy.spatial import cKDTree

import numpy as np

from .geometry import transform_points, voxel_downsample


@dataclass(eq=False)
class PlaneLandmark:
    """Map plane ``id`` (1, 2, ...): plane (4,) world [nx, ny, nz, d]; observations (frames it was seen in);
    points (P, 3) world and colours (P, 3) uint8, voxel-downsampled; chunks: keyframe -> (camera points, colours)."""

    id: int
    plane: np.ndarray
    observations: int = 0
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    colours: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    chunks: dict = field(default_factory=dict)
    segment: int = 0  # the tracking segment (between re-initialisations) that created it

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self.points) == 0:
            return np.full(3, np.inf), np.full(3, -np.inf)
        return self.points.min(0), self.points.max(0)

    def extent(self, voxel_m: float) -> dict:
        lo, hi = self.box
        finite = np.all(np.isfinite(lo))
        return {"min": [round(float(v), 4) for v in lo] if finite else None,
                "max": [round(float(v), 4) for v in hi] if finite else None,
                "area_m2": round(float(len(self.points) * voxel_m * voxel_m), 4)}


@dataclass
class MergeParams:
    max_angle_deg: float = 3.0     # normals (same orientation) at most this far apart
    max_offset_m: float = 0.01     # each plane's points: median distance from the other plane minus from its own
    contact_m: float = 0.045       # adjacent: points of the two within this distance (~2 voxels of 2 cm) ...
    min_contact: int = 10          # ... at least this many of the smaller plane's points
    candidate_offset_m: float = 0.1  # candidates for the test: plane offsets d at most this far apart


def coplanar_adjacent(a: PlaneLandmark, b: PlaneLandmark, params: MergeParams) -> bool:
    """Whether map planes a and b are one surface: normals within ``max_angle_deg`` (same orientation); each
    one's points no further (median) from the other plane than ``max_offset_m`` beyond their distance from their
    own (a far, noisy wall's points lie ~2 cm from their own plane on the synthetic sequence); and
    ``min_contact`` of the smaller one's points within ``contact_m`` of the other's points (coplanar but separate
    surfaces do not touch)."""
    if len(a.points) < params.min_contact or len(b.points) < params.min_contact:
        return False
    if a.plane[:3] @ b.plane[:3] < np.cos(np.deg2rad(params.max_angle_deg)):
        return False
    for p, q in ((a, b), (b, a)):
        own = np.median(np.abs(q.points @ q.plane[:3] + q.plane[3]))
        if np.median(np.abs(q.points @ p.plane[:3] + p.plane[3])) > own + params.max_offset_m:
            return False
    small, big = (a, b) if len(a.points) <= len(b.points) else (b, a)
    lo, hi = big.box
    near = np.all((small.points >= lo - params.contact_m) & (small.points <= hi + params.contact_m), 1)
    if near.sum() < params.min_contact:
        return False
    dist, _ = cKDTree(big.points).query(small.points[near], distance_upper_bound=params.contact_m)
    return int(np.isfinite(dist).sum()) >= params.min_contact


class PlaneMap:
    def __init__(self, voxel_m: float = 0.02):
        self.voxel_m = voxel_m
        self.planes: list[PlaneLandmark] = []
        self.other_chunks: dict = {}  # keyframe -> non-planar (camera points, colours), for the map picture
        self.by_id: dict[int, PlaneLandmark] = {}  # every plane ever made, merged ones too
        self.merged: dict[int, int] = {}  # retired map id -> the id it was merged into (final, chains resolved)

    def new_plane(self, plane_world: np.ndarray, segment: int = 0) -> PlaneLandmark:
        lm = PlaneLandmark(id=len(self.by_id) + 1, plane=np.asarray(plane_world, np.float64), segment=segment)
        self.planes.append(lm)
        self.by_id[lm.id] = lm
        return lm

    def resolve(self, lm: PlaneLandmark) -> PlaneLandmark:
        """The map plane ``lm`` is now part of (itself unless merged)."""
        return self.by_id[self.merged.get(lm.id, lm.id)]

    def add_points(self, lm: PlaneLandmark, keyframe: int, T_world_camera: np.ndarray, points_camera: np.ndarray,
                   colours: np.ndarray) -> None:
        lm.chunks[keyframe] = (points_camera, colours)
        pts = np.concatenate([lm.points, transform_points(T_world_camera, points_camera)])
        cols = np.concatenate([lm.colours, colours])
        lm.points, lm.colours = voxel_downsample(pts, cols, self.voxel_m)

    def merge(self, keep: PlaneLandmark, gone: PlaneLandmark) -> None:
        """Map plane ``gone`` becomes part of ``keep``: its points, per-keyframe chunks and observation count move
        over, it leaves ``planes``, and its id (and any id merged into it before) now names ``keep``."""
        for k, (p, c) in gone.chunks.items():
            if k in keep.chunks:
                p0, c0 = keep.chunks[k]
                p, c = np.concatenate([p0, p]), np.concatenate([c0, c])
            keep.chunks[k] = (p, c)
        keep.points, keep.colours = voxel_downsample(np.concatenate([keep.points, gone.points]),
                                                     np.concatenate([keep.colours, gone.colours]), self.voxel_m)
        keep.observations += gone.observations
        self.planes.remove(gone)
        for old, new in self.merged.items():
            if new == gone.id:
                self.merged[old] = keep.id
        self.merged[gone.id] = keep.id

    def rebuild(self, keyframe_poses: dict) -> None:
        """Recompute every plane's points from its chunks with the final keyframe poses."""
        for lm in self.planes:
            parts = [(transform_points(keyframe_poses[k], p), c) for k, (p, c) in lm.chunks.items()
                     if k in keyframe_poses]
            if parts:
                lm.points, lm.colours = voxel_downsample(np.concatenate([p for p, _ in parts]),
                                                         np.concatenate([c for _, c in parts]), self.voxel_m)

    def other_points(self, keyframe_poses: dict, voxel_m: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
        parts = [(transform_points(keyframe_poses[k], p), c) for k, (p, c) in self.other_chunks.items()
                 if k in keyframe_poses]
        if not parts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        return voxel_downsample(np.concatenate([p for p, _ in parts]), np.concatenate([c for _, c in parts]),
                                voxel_m)
