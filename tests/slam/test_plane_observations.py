"""Plane observations' quality gate: a mask whose depth is mostly not on its plane is not an observation."""
import numpy as np

from planesegnet.data.rgbd import Intrinsics
from planesegnet.slam.planes import PlaneParams, observations_from_masks

H, W = 120, 160
K = Intrinsics(150.0, 150.0, 80.0, 60.0, W, H)
WALL = np.array([0.0, 0.0, -1.0, 2.0])  # z = 2 m, facing the camera


def _scene():
    """A wall at 2 m with a box 30 cm in front of it on the right half, sensor noise 1 mm + 1.5 mm/m² z²."""
    rng = np.random.default_rng(0)
    depth = np.full((H, W), 2.0)
    depth[:, W // 2:] = 1.7
    depth += rng.normal(0, 0.001 + 0.0015 * depth ** 2)
    return depth.astype(np.float32)


def test_a_mask_mostly_off_its_plane_is_dropped():
    depth = _scene()
    clean = np.zeros((H, W), bool)
    clean[10:110, 5:75] = True                  # on the wall only
    bleeding = np.zeros((H, W), bool)
    bleeding[10:110, 40:140] = True             # 40 % wall, 60 % box: the wall plane fits 40 % of it
    masks = np.stack([clean, bleeding])
    planes = np.stack([WALL, WALL])
    rng = np.random.default_rng(0)
    default = PlaneParams()
    kept = observations_from_masks(masks, planes, depth, K, None, default, rng)
    assert default.min_inlier_fraction > 0.4
    assert len(kept) == 1 and np.array_equal(kept[0].mask, clean)
    # without the gate the bleeding mask is an observation like the clean one
    ungated = PlaneParams(min_inlier_fraction=0.0)
    assert len(observations_from_masks(masks, planes, depth, K, None, ungated, rng)) == 2
