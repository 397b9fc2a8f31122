"""The SLAM core: ``PlanarSLAM.register_frame(frame)`` takes one RGB-D frame and returns its pose and its plane
labels with map-consistent ids. No file IO here (slam/pipeline.py does that).

Per frame: ``prepare`` (features, depth maps, plane observations: nothing of the map, so a pipeline may run it
ahead in another thread), then pose against the current keyframe (RANSAC PnP, then ICP refinement) ->
plane observations -> association with the map -> on a keyframe, new graph variables and factors and an iSAM2
update. A frame that cannot be tracked (no image, no depth, too few inliers) gets no pose; the tracker first
tries the recent keyframes (relocalisation), and after ``reinit_after_lost`` lost frames in a row it starts a new
keyframe at the last known pose, tied to the old graph only by a loose prior, and carries on with planes of its
own (the old map's planes are not matched across the gap).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np

from .association import AssociationParams, associate
from .backend import BackendParams, GraphBackend
from .geometry import inverse, plane_to_camera, plane_to_world, rotation_angle
from .map import MergeParams, PlaneMap, coplanar_adjacent
from .planes import NoPlanes, PlaneParams
from .refine import RefineParams, depth_maps, refine_pose
from .tracking import FeatureTracker, TrackingParams


@dataclass
class SlamParams:
    tracking: TrackingParams = field(default_factory=TrackingParams)
    refine: RefineParams = field(default_factory=RefineParams)
    planes: PlaneParams = field(default_factory=PlaneParams)
    association: AssociationParams = field(default_factory=AssociationParams)
    backend: BackendParams = field(default_factory=BackendParams)
    merge: Optional[MergeParams] = field(default_factory=MergeParams)  # None: map planes are never merged
    voxel_m: float = 0.02
    keyframe_translation_m: float = 0.10
    keyframe_rotation_deg: float = 15.0   # tum_fr1_rpy: 100 keyframes of 362 frames (10 deg: 119); BENCHMARKS
    keyframe_inlier_fraction: float = 0.5     # of the first frame's inliers against the keyframe
    keyframe_new_plane_fraction: float = 0.10  # an unmatched plane this big (of the image) makes a keyframe
    odometry_sigmas: tuple = (0.003, 0.003, 0.003, 0.006, 0.006, 0.006)  # PnP only: rad ×3, m ×3 at 100 inliers
    odometry_sigma_floor: tuple = (2e-4, 2e-4, 2e-4, 3e-4, 3e-4, 3e-4)  # added to the ICP covariance
    extra_links: int = 3                     # a new keyframe is also tracked against this many older ones
    relocalise_keyframes: int = 5
    reinit_after_lost: int = 2
    min_depth_fraction: float = 0.05
    min_image_std: float = 2.0


@dataclass
class FrameResult:
    """status: 'keyframe', 'tracked', 'initialised', 'relocalised', or (no pose) 'lost', 'no depth', 'no image'."""

    index: int
    status: str
    pose: Optional[np.ndarray] = None
    labels: Optional[np.ndarray] = None
    inliers: int = 0
    ids: tuple = ()  # the map ids in labels

    @property
    def has_pose(self) -> bool:
        return self.pose is not None


@dataclass
class PreparedFrame:
    """``PlanarSLAM.prepare``'s result: status None (usable) or 'no image' / 'no depth'; features, depth maps and
    plane observations; planes_s the seconds the plane source took."""

    frame: object
    status: Optional[str] = None
    features: object = None
    maps: object = None
    observations: list = field(default_factory=list)
    planes_s: float = 0.0


@dataclass(eq=False)
class Keyframe:
    id: int
    frame_index: int
    features: object
    maps: object
    pose: np.ndarray
    reference_inliers: int = 0  # inliers of the first frame tracked against it


class PlanarSLAM:
    def __init__(self, planes=None, params: SlamParams | None = None):
        self.params = params or SlamParams()
        self.planes = planes or NoPlanes()
        self.tracker = FeatureTracker(self.params.tracking)
        self.backend = GraphBackend(self.params.backend)
        self.map = PlaneMap(self.params.voxel_m)
        self.keyframes: list[Keyframe] = []
        self.current: Optional[Keyframe] = None
        self.last_pose = np.eye(4)
        self.lost_in_a_row = 0
        self.tracked: list[tuple[int, int, np.ndarray]] = []  # (frame index, keyframe id, T_keyframe_frame)
        self.rng = np.random.default_rng(0)
        self._last_inliers = 0
        self.segment = 0  # +1 at each re-initialisation after a tracking loss

    # ------------------------------------------------------------------ the core
    def prepare(self, frame, with_planes: bool = True) -> PreparedFrame:
        """The work on one frame that needs nothing of the map: image checks, ORB features, depth maps and (with
        ``with_planes``) plane observations. A pure function of the frame, so a pipeline can run it ahead in
        another thread (one call at a time: the feature detector is not shared between threads); without
        planes, ``observe`` gives them, e.g. in a thread of its own."""
        p = self.params
        status = self.unusable(frame)
        if status is not None:
            return PreparedFrame(frame, status)
        K = frame.intrinsics
        observations, planes_s = self.observe(frame) if with_planes else ([], 0.0)
        return PreparedFrame(frame, None, self.tracker.extract(frame.rgb, frame.depth, K),
                             depth_maps(frame.depth, K, p.refine), observations, planes_s)

    def observe(self, frame) -> tuple[list, float]:
        """The plane source's observations of a frame and the seconds it took (one call at a time); none for a
        frame that ``unusable`` rejects."""
        if self.unusable(frame) is not None:
            return [], 0.0
        t0 = time.perf_counter()
        return self.planes(frame), time.perf_counter() - t0

    def unusable(self, frame) -> str | None:
        """'no image' (missing or blank colour image), 'no depth' (too little valid depth), else None."""
        if frame.rgb is None or float(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY).std()) < self.params.min_image_std:
            return "no image"
        if (frame.depth > 0).mean() < self.params.min_depth_fraction:
            return "no depth"
        return None

    def register_frame(self, frame, index: int, prepared: PreparedFrame | None = None) -> FrameResult:
        """Pose and map-consistent plane labels of one frame; ``prepared`` = ``prepare(frame)`` if done already."""
        p = self.params
        prepared = prepared if prepared is not None else self.prepare(frame)
        if prepared.status is not None:
            return self._lost(index, prepared.status)
        h, w = frame.depth.shape
        K = frame.intrinsics
        features, maps, observations = prepared.features, prepared.maps, prepared.observations
        if self.current is None:
            return self._initialise(frame, index, features, maps, observations)
        status = "tracked"
        motion = self._track(self.current, features, maps, K, w)
        if motion is None:
            for kf in reversed(self.keyframes[-p.relocalise_keyframes - 1:-1]):
                motion = self._track(kf, features, maps, K, w)
                if motion is not None:
                    self.current, status = kf, "relocalised"
                    break
        if motion is None:
            result = self._lost(index, "lost")
            if self.lost_in_a_row >= p.reinit_after_lost:
                self.current = None
            return result
        T_kf_cur, odo_cov = motion
        inliers = self._last_inliers
        self.lost_in_a_row = 0
        kf = self.current
        pose = kf.pose @ T_kf_cur
        matches = associate(observations, self._segment_planes(), pose, frame.depth, K, p.association)
        if self._is_keyframe(T_kf_cur, inliers, kf, observations, matches, h * w):
            new = self._add_keyframe(index, features, maps, pose, [(kf, T_kf_cur, odo_cov)], K, w)
            matches = self._add_plane_factors(new, observations, matches)
            self._add_other_points(new, frame, observations)
            self.backend.update()
            self._refresh()
            matches = self._merge_planes(matches)
            pose, status = new.pose, "keyframe"
            self.tracked.append((index, new.id, np.eye(4)))
        else:
            self.tracked.append((index, kf.id, T_kf_cur))
        self.last_pose = pose
        labels, ids = self._labels(observations, matches, (h, w))
        return FrameResult(index, status, pose, labels, inliers, ids)

    # ------------------------------------------------------------------ steps
    def _track(self, kf: Keyframe, features, maps, K, width):
        motion = self.tracker.relative_pose(kf.features, features, K, width)
        if motion is None:
            return None
        self._last_inliers = motion.inliers
        pr = motion.pairs
        both = np.isfinite(features.points[pr[:, 1], 0])
        T, _, cov = refine_pose(motion.T_ref_cur, kf.maps, maps, kf.features.points[pr[both, 0]],
                                features.points[pr[both, 1]], self.params.refine)
        return T, self._odometry_covariance(cov, motion.inliers)

    def _lost(self, index: int, status: str) -> FrameResult:
        self.lost_in_a_row += 1
        return FrameResult(index, status)

    def _initialise(self, frame, index, features, maps, observations) -> FrameResult:
        first = not self.keyframes
        if not first:
            self.segment += 1
        kf = self._add_keyframe(index, features, maps, self.last_pose, [], frame.intrinsics, frame.depth.shape[1],
                                prior="fixed" if first else "loose")
        matches = [None] * len(observations)
        matches = self._add_plane_factors(kf, observations, matches)
        self._add_other_points(kf, frame, observations)
        self.backend.update()
        self._refresh()
        self.lost_in_a_row = 0
        self.tracked.append((index, kf.id, np.eye(4)))
        labels, ids = self._labels(observations, matches, frame.depth.shape)
        return FrameResult(index, "initialised", kf.pose, labels, len(features), ids)

    def _segment_planes(self) -> list:
        """The map planes of the current segment (since the last re-initialisation). The re-initialised keyframe
        sits at the last known pose, a guess: matching its planes to the older map from there let wrong matches
        move the whole new segment (tum_fr1_rpy with network planes: 58 cm, ATE 23 cm), so each segment maps its
        own planes and is tied to the older graph by the loose prior alone."""
        return [lm for lm in self.map.planes if lm.segment == self.segment]

    def _is_keyframe(self, T, inliers, kf, observations, matches, n_pixels) -> bool:
        p = self.params
        if np.linalg.norm(T[:3, 3]) > p.keyframe_translation_m:
            return True
        if np.rad2deg(rotation_angle(T[:3, :3])) > p.keyframe_rotation_deg:
            return True
        if not kf.reference_inliers:
            kf.reference_inliers = inliers
        if inliers < p.keyframe_inlier_fraction * kf.reference_inliers:
            return True
        return any(m is None and o.area_px > p.keyframe_new_plane_fraction * n_pixels
                   for o, m in zip(observations, matches))

    def _odometry_covariance(self, cov, inliers: int) -> np.ndarray:
        """The refinement's covariance, no smaller than the floor; PnP's (from the inlier count) without one."""
        floor = np.diag(np.square(self.params.odometry_sigma_floor))
        if cov is None or not np.all(np.isfinite(cov)):
            return np.diag(np.square(np.asarray(self.params.odometry_sigmas) * np.sqrt(100.0 / max(inliers, 25))))
        return cov + floor

    def _add_keyframe(self, index, features, maps, pose, links, K, width, prior=None) -> Keyframe:
        kf = Keyframe(len(self.keyframes), index, features, maps, pose.copy())
        self.backend.add_keyframe(kf.id, pose, prior=prior)
        for ref, T, cov in links:
            self.backend.add_odometry(ref.id, kf.id, T, cov)
        linked = {ref.id for ref, _, _ in links}
        if links:
            older = [k for k in self.keyframes[-self.params.extra_links - 1:] if k.id not in linked]
            for ref in older:
                motion = self._track(ref, features, maps, K, width)
                if motion is not None:
                    self.backend.add_odometry(ref.id, kf.id, motion[0], motion[1])
        self.keyframes.append(kf)
        self.current = kf
        return kf

    def _add_plane_factors(self, kf: Keyframe, observations, matches) -> list:
        out = []
        for obs, lm in zip(observations, matches):
            if lm is None:
                lm = self.map.new_plane(plane_to_world(kf.pose, obs.plane), self.segment)
                self.backend.add_plane(lm.id, lm.plane)
            measured = obs.plane
            if plane_to_camera(kf.pose, lm.plane)[:3] @ measured[:3] < 0:
                measured = -measured  # the landmark's orientation (seen from its other side)
            self.backend.add_plane_observation(kf.id, lm.id, measured, obs.sigmas)
            self.map.add_points(lm, kf.id, kf.pose, obs.points, obs.colours)
            out.append(lm)
        return out

    def _add_other_points(self, kf: Keyframe, frame, observations, n: int = 3000) -> None:
        """A sample of the keyframe's non-planar depth points, for the map picture."""
        free = frame.depth > 0
        for obs in observations:
            free &= ~obs.mask
        ys, xs = np.nonzero(free)
        if len(ys) > n:
            pick = self.rng.choice(len(ys), n, replace=False)
            ys, xs = ys[pick], xs[pick]
        K = frame.intrinsics
        z = frame.depth[ys, xs].astype(np.float64)
        pts = np.stack([(xs - K.cx) / K.fx * z, (ys - K.cy) / K.fy * z, z], 1)
        self.map.other_chunks[kf.id] = (pts, frame.rgb[ys, xs])

    def _merge_planes(self, touched: list) -> list:
        """Merge each map plane observed on this keyframe with any plane of its segment it is now coplanar with
        and touches (slam/map.py); the graph gets a plane-equality factor per merge. Returns ``touched`` with
        merged planes replaced by the plane they became part of. Planes of other segments are never merged (the
        re-initialised segment's pose is a guess: its planes are kept apart, see ``_segment_planes``)."""
        p = self.params.merge
        if p is None:
            return touched
        merged = False
        for lm in {id(m): m for m in touched if m is not None}.values():
            lm = self.map.resolve(lm)
            others = [o for o in self._segment_planes() if o is not lm]
            if not others:
                continue
            planes = np.array([o.plane for o in others])
            close = (planes[:, :3] @ lm.plane[:3] >= np.cos(np.deg2rad(p.max_angle_deg))) & \
                (np.abs(planes[:, 3] - lm.plane[3]) <= p.candidate_offset_m)
            for other in (others[i] for i in np.flatnonzero(close)):
                if other in self.map.planes and coplanar_adjacent(lm, other, p):
                    keep, gone = (lm, other) if lm.id < other.id else (other, lm)
                    self.map.merge(keep, gone)
                    self.backend.add_plane_equality(keep.id, gone.id)
                    lm, merged = keep, True
        if merged:
            self.backend.update()
            self._refresh()
        return [None if m is None else self.map.resolve(m) for m in touched]

    def _refresh(self) -> None:
        for kf in self.keyframes:
            kf.pose = self.backend.pose(kf.id)
        for lm in self.map.planes:
            lm.plane = self.backend.plane(lm.id)

    def _labels(self, observations, matches, shape) -> tuple[np.ndarray, tuple]:
        """The frame's label image (map ids, 0 = none) and the ids in it."""
        labels = np.zeros(shape, np.uint16)
        ids = set()
        for obs, lm in reversed(list(zip(observations, matches))):  # the first (best) observation wins overlaps
            if lm is not None:
                labels[obs.mask] = lm.id
                lm.observations += 1
                ids.add(lm.id)
        return labels, tuple(sorted(ids))

    # ------------------------------------------------------------------ results
    def trajectory(self) -> list[tuple[int, np.ndarray]]:
        """(frame index, 4×4 T_world_camera) of every tracked frame, with the final keyframe poses."""
        poses = {kf.id: self.backend.pose(kf.id) for kf in self.keyframes}
        return [(i, poses[k] @ T) for i, k, T in self.tracked]

    def keyframe_poses(self) -> dict:
        return {kf.id: self.backend.pose(kf.id) for kf in self.keyframes}
