"""Procedural indoor layouts: rooms (rectangular, L-shaped, attic, with alcoves, doors and windows),
furniture made of planar faces, curved objects, a lamp, and hand-held / robot camera poses.

All sampling draws from one ``rng`` so a scene is a pure function of its seed. The stages, in the order
``build_scene`` runs them: ``room`` (floor plan, walls, occupancy grid), ``shell`` (walls around openings, floor,
ceiling), ``furniture``, ``objects`` (small objects, wall decor), ``build`` (the whole scene and its light);
``camera`` samples a pose in the finished room.
"""
from .build import build_scene
from .camera import sample_camera_pose
from .room import Occupancy, Room, Wall

__all__ = ["build_scene", "sample_camera_pose", "Occupancy", "Room", "Wall"]
