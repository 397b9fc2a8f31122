"""Tracking: ORB features with depth, and the relative pose of a frame against a keyframe.

``extract_features`` finds ORB keypoints and back-projects the ones with a reliable depth; ``relative_pose``
matches a keyframe's descriptors to a frame's (Hamming distance, Lowe's ratio test), solves RANSAC PnP with the
keyframe's 3-D points and the frame's pixels (``cv2.solvePnPRansac``), and refines the inlier set with
Levenberg-Marquardt (``cv2.solvePnPRefineLM``). No pose (``None``) when too few inliers survive: that is a
tracking loss, which the core (slam/core.py) handles.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import backproject_pixels, inverse, pose_from_rvec


@dataclass
class TrackingParams:
    features_per_megapixel: int = 3300     # ~1000 ORB keypoints on 640×480
    min_features: int = 400
    fast_threshold: int = 12
    ratio: float = 0.8                     # Lowe's ratio test on Hamming distances
    reprojection_px: float = 2.5           # RANSAC inlier threshold at 640 px width (scaled with the width)
    ransac_iterations: int = 200
    min_inliers: int = 25                  # fewer: tracking lost
    min_inlier_ratio: float = 0.15         # of the matches
    depth_range_m: tuple = (0.2, 8.0)
    max_depth_step: float = 0.04           # relative depth spread in a 3×3 window above which a keypoint is dropped


@dataclass
class Features:
    """Keypoints of one frame: uv (N, 2) float32 pixels, descriptors (N, 32) uint8, points (N, 3) float64 camera
    frame (NaN rows where the depth is missing or unreliable)."""

    uv: np.ndarray
    descriptors: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)

    @property
    def n_with_depth(self) -> int:
        return int(np.isfinite(self.points[:, 0]).sum())


@dataclass
class Motion:
    """Result of relative_pose: T_ref_cur (4, 4), inlier count, match count, inlier pairs (n, 2) (ref, cur)."""

    T_ref_cur: np.ndarray
    inliers: int
    matches: int
    pairs: np.ndarray


class FeatureTracker:
    def __init__(self, params: TrackingParams | None = None):
        self.params = params or TrackingParams()
        self._orb = {}
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def _detector(self, h: int, w: int):
        key = (h, w)
        if key not in self._orb:
            p = self.params
            n = max(p.min_features, int(p.features_per_megapixel * h * w / 1e6))
            self._orb[key] = cv2.ORB_create(nfeatures=n, fastThreshold=p.fast_threshold,
                                            edgeThreshold=max(8, min(31, w // 20)), patchSize=max(8, min(31, w // 20)))
        return self._orb[key]

    def extract(self, rgb: np.ndarray, depth: np.ndarray, K) -> Features:
        """ORB keypoints of an (H, W, 3) uint8 image with depth (H, W) metres (0 = missing)."""
        h, w = depth.shape
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        kps, desc = self._detector(h, w).detectAndCompute(grey, None)
        if desc is None or not kps:
            return Features(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8), np.zeros((0, 3)))
        uv = np.array([k.pt for k in kps], np.float32)
        p = self.params
        # depth at the keypoint: the 3×3 window's median, dropped where the window straddles a depth edge
        d = depth.astype(np.float32)
        lo = cv2.erode(np.where(d > 0, d, 1e9).astype(np.float32), np.ones((3, 3), np.uint8))
        hi = cv2.dilate(d, np.ones((3, 3), np.uint8))
        ui = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
        vi = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
        z = d[vi, ui].astype(np.float64)
        ok = (z > p.depth_range_m[0]) & (z < p.depth_range_m[1]) & (hi[vi, ui] - lo[vi, ui] < p.max_depth_step * z)
        pts = backproject_pixels(uv[:, 0].astype(np.float64), uv[:, 1].astype(np.float64), z, K)
        pts[~ok] = np.nan
        return Features(uv, desc, pts)

    def match(self, ref: Features, cur: Features) -> np.ndarray:
        """(M, 2) index pairs (ref, cur) passing the ratio test, ref keypoints with depth only."""
        has_depth = np.flatnonzero(np.isfinite(ref.points[:, 0]))
        if len(has_depth) < 4 or len(cur) < 4:
            return np.zeros((0, 2), int)
        knn = self._matcher.knnMatch(ref.descriptors[has_depth], cur.descriptors, k=2)
        pairs = [(has_depth[m[0].queryIdx], m[0].trainIdx) for m in knn
                 if len(m) == 2 and m[0].distance < self.params.ratio * m[1].distance]
        return np.array(pairs, int).reshape(-1, 2)

    def relative_pose(self, ref: Features, cur: Features, K, width: int) -> Motion | None:
        """Pose of the current frame in the reference (key)frame, or None when tracking fails."""
        p = self.params
        pairs = self.match(ref, cur)
        if len(pairs) < p.min_inliers:
            return None
        obj = ref.points[pairs[:, 0]]
        img = cur.uv[pairs[:, 1]].astype(np.float64)
        Km = K.matrix
        threshold = p.reprojection_px * width / 640.0
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, Km, None, iterationsCount=p.ransac_iterations,
                                                 reprojectionError=threshold, confidence=0.999,
                                                 flags=cv2.SOLVEPNP_EPNP)
        if not ok or inl is None or len(inl) < p.min_inliers or len(inl) < p.min_inlier_ratio * len(pairs):
            return None
        inl = inl.reshape(-1)
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], Km, None, rvec, tvec)
        # a second pass: inliers of the refined pose, refined again (RANSAC's minimal-set pose is the rough one)
        proj, _ = cv2.projectPoints(obj, rvec, tvec, Km, None)
        err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
        inl2 = np.flatnonzero(err < threshold)
        if len(inl2) >= p.min_inliers:
            rvec, tvec = cv2.solvePnPRefineLM(obj[inl2], img[inl2], Km, None, rvec, tvec)
            inl = inl2
        T_cur_ref = pose_from_rvec(rvec, tvec)
        return Motion(inverse(T_cur_ref), int(len(inl)), int(len(pairs)), pairs[inl])
