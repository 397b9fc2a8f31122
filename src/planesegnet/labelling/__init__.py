"""RGB-D plane labelling with NDT-RANSAC (``planeseg label``), and plane fitting for predicted masks.

    from planesegnet.labelling import label_frame, fit_mask_planes, NDTRansacParams
    planes = label_frame(rgb, depth_m, {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5})
    planes.masks, planes.planes            # (N, H, W) bool, (N, 4) [nx, ny, nz, d]
    params = fit_mask_planes(pred.masks.numpy(), depth_m, intrinsics)   # (N, 4), NaN rows where unfit
"""
from .api import fit_mask_planes, label_frame
from .geometry import DepthNoise, estimate_depth_noise, fit_plane_irls
from .ndt_ransac import NDTRansacParams, Segmentation, segment_planes

__all__ = ["label_frame", "fit_mask_planes", "NDTRansacParams", "segment_planes", "Segmentation", "DepthNoise",
           "fit_plane_irls", "estimate_depth_noise"]
