"""The map: global planes with their parameters, voxel-downsampled coloured inlier points and extent.

Points are kept per keyframe in the keyframe's camera frame, so the final map follows the optimised keyframe
poses (``rebuild``); ``points`` (world, as placed when observed) serve association during the run.
"""
from __future__ import annotations

from dataclasses import dataclass, field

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


class PlaneMap:
    def __init__(self, voxel_m: float = 0.02):
        self.voxel_m = voxel_m
        self.planes: list[PlaneLandmark] = []
        self.other_chunks: dict = {}  # keyframe -> non-planar (camera points, colours), for the map picture

    def new_plane(self, plane_world: np.ndarray, segment: int = 0) -> PlaneLandmark:
        lm = PlaneLandmark(id=len(self.planes) + 1, plane=np.asarray(plane_world, np.float64), segment=segment)
        self.planes.append(lm)
        return lm

    def add_points(self, lm: PlaneLandmark, keyframe: int, T_world_camera: np.ndarray, points_camera: np.ndarray,
                   colours: np.ndarray) -> None:
        lm.chunks[keyframe] = (points_camera, colours)
        pts = np.concatenate([lm.points, transform_points(T_world_camera, points_camera)])
        cols = np.concatenate([lm.colours, colours])
        lm.points, lm.colours = voxel_downsample(pts, cols, self.voxel_m)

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
