"""Planar RGB-D SLAM (``planeseg slam``): ORB + depth tracking refined by ICP, plane observations (network,
labeller or none), association with map planes, and a GTSAM iSAM2 back end with OrientedPlane3 landmarks.

    from planesegnet.slam import PlanarSLAM, plane_source
    slam = PlanarSLAM(plane_source("labeller"))
    for i, frame in enumerate(open_rgbd("seq/")):
        result = slam.register_frame(frame, i)     # FrameResult: status, pose (4x4 or None), labels (map ids)
    slam.trajectory()                              # [(frame index, final T_world_camera)]

Parts: tracking.py, refine.py (odometry), planes.py (observations), association.py, backend.py (GTSAM),
map.py, core.py (register_frame), pipeline.py (files, evaluation with evo), evaluation.py.
"""
from .core import FrameResult, PlanarSLAM, SlamParams
from .planes import plane_source

__all__ = ["PlanarSLAM", "SlamParams", "FrameResult", "plane_source"]
