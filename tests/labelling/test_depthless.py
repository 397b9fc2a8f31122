"""The training-label rule that gives depth-less pixels to the plane they continue (labelling/depthless.py):
colour edges stop it, the nearest surface seen in depth owns a hole, the ray must meet the plane in front, a
plane at most doubles; and through frame_training_labels, the no_depth ignore region gives up what is grown."""
import numpy as np
import pytest

from planesegnet.data.rgbd import Intrinsics
from planesegnet.errors import InputError
from planesegnet.labelling.depthless import GrowParams, grow_into_no_depth, plane_depth
from planesegnet.labelling.geometry import pixel_rays
from planesegnet.labelling.training_labels import TrainingLabelRules, frame_training_labels

H, W = 60, 80
K = Intrinsics(fx=60.0, fy=60.0, cx=39.5, cy=29.5)
WALL = np.array([0.0, 0.0, -1.0, 2.0])   # z = 2 m, facing the camera (n·X + d = 0, d >= 0)
FLOOR = np.array([0.0, -1.0, 0.0, 1.0])  # y = 1 m: 1 m below the camera (OpenCV axes, y down)


def _grey():
    return np.full((H, W, 3), 128, np.uint8)


def _grow(mask, plane, no_depth, free=None, rgb=None, **params):
    free = ~mask if free is None else free
    return grow_into_no_depth([mask], [plane], no_depth, free, _grey() if rgb is None else rgb, K,
                              GrowParams(**params))[0]


def test_plane_depth_is_where_the_ray_meets_the_plane():
    rays = pixel_rays(H, W, K)
    assert np.allclose(plane_depth(WALL, rays), 2.0)
    z = plane_depth(FLOOR, rays)
    v = np.arange(H)[:, None]
    below = (v - K.cy) > 0
    assert np.allclose(z[below[:, 0]], (K.fy / (v - K.cy))[below[:, 0]].repeat(W, 1))
    assert (z[~below[:, 0]] < 0).all()  # above the horizon: behind the camera


def test_grows_over_the_same_colour_and_stops_at_a_colour_edge():
    wall = np.zeros((H, W), bool)
    wall[:, :50] = True
    no_depth = ~wall
    rgb = _grey()
    rgb[:, 65:] = (200, 30, 30)   # a red object in the depth-less part
    grown = _grow(wall, WALL, no_depth, rgb=rgb)
    assert grown[:, :62].all()            # the grey continues the wall
    assert not grown[:, 66:].any()        # the red does not, behind its edge
    # the same with grey everywhere: all of it (30 columns: within the plane's own area)
    assert _grow(wall, WALL, no_depth).all()
    # the input mask is not changed
    assert wall[:, 50:].sum() == 0


def test_the_nearest_surface_seen_in_depth_owns_a_hole():
    wall = np.zeros((H, W), bool)
    wall[:, :30] = True
    no_depth = np.zeros((H, W), bool)
    no_depth[:, 30:50] = True             # columns 50.. have depth but are no plane (clutter)
    grown = _grow(wall, WALL, no_depth)
    assert grown[:, 30:38].all()          # nearer the wall
    assert not grown[:, 42:].any()        # nearer the clutter: stays out


def test_the_ray_must_meet_the_plane_in_front_and_close():
    floor = np.zeros((H, W), bool)
    floor[45:] = True
    grown = _grow(floor, FLOOR, ~floor, max_depth_m=10.0)
    # z = 60 / (v - 29.5) < 10 m from row 36 on; above the horizon the ray never meets the floor
    assert grown[36:].all() and not grown[:36].any()


def test_a_plane_at_most_doubles_and_small_parts_stay_ignore():
    wall = np.zeros((H, W), bool)
    wall[:, :10] = True                   # 600 px; 4,200 depth-less px beside it
    assert not (_grow(wall, WALL, ~wall) & ~wall).any()
    assert _grow(wall, WALL, ~wall, max_ratio=10.0).all()
    hole = np.zeros((H, W), bool)
    hole[0:3, 40:43] = True               # 9 px at the image edge, under min_px
    wall = ~hole
    assert not (_grow(wall, WALL, hole) & hole).any()
    assert _grow(wall, WALL, hole, min_px=5)[hole].all()


def test_training_labels_rule_moves_pixels_from_no_depth_ignore_to_the_plane():
    labels = np.zeros((H, W), np.uint16)
    labels[:, :50] = 1
    depth_valid = labels > 0
    off = frame_training_labels(labels, depth_valid, TrainingLabelRules(border_px=0))
    assert off.ignore["no_depth"].sum() == 30 * H
    rules = TrainingLabelRules(border_px=0, grow_no_depth=10.0)
    on = frame_training_labels(labels, depth_valid, rules, rgb=_grey(), equations=[WALL], intrinsics=K)
    plane = on.planes[0][1]
    assert plane.all() and "no_depth" not in on.ignore
    with pytest.raises(InputError, match="grow-no-depth needs"):
        frame_training_labels(labels, depth_valid, rules)
    with pytest.raises(InputError, match="--grow-no-depth"):
        TrainingLabelRules(grow_no_depth=-1.0).validate()
