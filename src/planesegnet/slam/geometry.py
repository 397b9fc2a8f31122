"""Rigid transforms and planes for the SLAM package.

Poses are (4, 4) float64 T_a_b (maps coordinates in frame b to frame a); a camera pose is T_world_camera.
Planes are [nx, ny, nz, d] with n·X + d = 0 (|n| = 1), the labeller's and GTSAM's convention.
"""
from __future__ import annotations

import numpy as np


def inverse(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points in frame b -> frame a, for T = T_a_b."""
    return points @ T[:3, :3].T + T[:3, 3]


def plane_to_world(T_world_camera: np.ndarray, plane_camera: np.ndarray) -> np.ndarray:
    """A camera-frame plane in the world: n_w = R n_c, d_w = d_c - n_w·t."""
    n = T_world_camera[:3, :3] @ plane_camera[:3]
    return np.r_[n, plane_camera[3] - n @ T_world_camera[:3, 3]]


def plane_to_camera(T_world_camera: np.ndarray, plane_world: np.ndarray) -> np.ndarray:
    """A world plane in the camera frame: n_c = Rᵀ n_w, d_c = d_w + n_w·t."""
    n = T_world_camera[:3, :3].T @ plane_world[:3]
    return np.r_[n, plane_world[3] + plane_world[:3] @ T_world_camera[:3, 3]]


def rotation_angle(R: np.ndarray) -> float:
    """Angle in radians of a rotation matrix."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def pose_from_rvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """OpenCV (rvec, tvec) -> (4, 4) transform."""
    import cv2

    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return T


def backproject_pixels(u: np.ndarray, v: np.ndarray, z: np.ndarray, K) -> np.ndarray:
    """Pixel coordinates (N,) and depths (N,) metres -> (N, 3) camera points; K an Intrinsics."""
    return np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], 1)


def project(points: np.ndarray, K) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera points -> pixel coordinates u (N,), v (N,) (NaN behind the camera)."""
    z = np.where(points[:, 2] > 1e-6, points[:, 2], np.nan)
    return points[:, 0] / z * K.fx + K.cx, points[:, 1] / z * K.fy + K.cy


def voxel_downsample(points: np.ndarray, colours: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean point and colour per occupied voxel: (N, 3), (N, 3) uint8 -> (M, 3), (M, 3) uint8."""
    if len(points) == 0:
        return points.reshape(0, 3), colours.reshape(0, 3)
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(0)
    span = keys.max(0) + 1
    # one int64 per voxel, ordered like the (x, y, z) rows (np.unique(axis=0) on rows is ~10x slower)
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse_idx, counts = np.unique(flat, return_inverse=True, return_counts=True)
    m = len(counts)
    out_p = np.stack([np.bincount(inverse_idx, points[:, k], m) for k in range(3)], 1)
    out_c = np.stack([np.bincount(inverse_idx, colours[:, k].astype(np.float64), m) for k in range(3)], 1)
    return out_p / counts[:, None], np.clip(out_c / counts[:, None] + 0.5, 0, 255).astype(np.uint8)
