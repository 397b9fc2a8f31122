"""Camera poses in a room: hand-held or robot height, in free space, looking at furniture or a wall.

Two distributions (``poses``):
- ``"room"`` (default): a mostly level camera, pitch -34°..+17°, roll within a few degrees (15 %: up to ±26°).
- ``"handheld"``: the views of a hand-held RGB-D recording (TUM fr1, 7-Scenes): a third of the views look down
  at a table top or the floor (pitch -26°..-57°), the pitch reaches -57°, and half of the views are rolled
  (σ 20°, up to ±57°), as a camera waved by hand is.
"""
from __future__ import annotations

import numpy as np

from ..scene import look_rotation
from .room import Room, one_of


#: the pose distributions of ``sample_camera_pose``
CAMERA_POSES = ("room", "handheld")


def check_camera_poses(poses: str, name: str = "camera poses") -> str:
    """``poses`` if it is one of CAMERA_POSES, else ValueError naming ``name`` and the choices."""
    if poses not in CAMERA_POSES:
        raise ValueError(f"{name} must be one of {', '.join(CAMERA_POSES)}, got {poses!r}")
    return poses


def sample_camera_pose(rng: np.random.Generator, room: Room, targets: list, poses: str = "room"
                       ) -> tuple[np.ndarray, np.ndarray]:
    """A hand-held (1.1–1.8 m) or robot (0.5–1.1 m) camera standing in free space, looking at furniture or a
    wall; pitch and roll from the distribution ``poses`` (module docstring).
    Returns (position (3,), world-from-camera rotation (3, 3))."""
    check_camera_poses(poses)
    free = room.occupancy.free_points(0.35)
    if len(free) == 0:
        free = room.occupancy.free_points(0.1)
    if len(free) == 0:
        free = room.outline.mean(0, keepdims=True)
    xy = one_of(rng, free) + rng.uniform(-0.02, 0.02, 2)
    height = rng.uniform(1.1, 1.8) if rng.random() < 0.6 else rng.uniform(0.5, 1.1)
    height = min(height, room.ceiling_at(*xy) - 0.25)
    pos = np.array([xy[0], xy[1], height])
    target = None
    for _ in range(6):
        if targets and rng.random() < 0.7:
            cand = np.asarray(one_of(rng, targets), np.float64)
        else:
            wall = one_of(rng, room.walls)
            cand = wall.point(rng.uniform(0, wall.length), rng.uniform(0.2, min(2.0, wall.height)))
        if np.linalg.norm(cand[:2] - pos[:2]) > 0.8:
            target = cand
            break
    if target is None:
        ang = rng.uniform(-np.pi, np.pi)
        target = pos + np.array([np.cos(ang), np.sin(ang), -0.3])
    delta = target - pos
    yaw = np.arctan2(delta[1], delta[0]) + rng.normal(0.0, 0.15)
    pitch = np.arctan2(delta[2], np.linalg.norm(delta[:2])) + rng.normal(0.0, 0.08)
    if poses == "room":
        pitch = float(np.clip(pitch, -0.6, 0.3))
        roll = rng.normal(0.0, 0.05) if rng.random() < 0.85 else rng.uniform(-0.45, 0.45)
    else:
        if rng.random() < 1 / 3:  # looking down at a table top or the floor
            pitch = rng.uniform(-1.0, -0.45)
        pitch = float(np.clip(pitch, -1.0, 0.3))
        roll = rng.normal(0.0, 0.05) if rng.random() < 0.5 else float(np.clip(rng.normal(0.0, 0.35), -1.0, 1.0))
    forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    return pos, look_rotation(forward, roll)
