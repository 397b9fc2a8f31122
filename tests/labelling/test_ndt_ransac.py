"""NDT-RANSAC labeller on analytic scenes: accuracy, separation, curved-surface rejection, bad inputs."""
import numpy as np
import pytest

from planesegnet.errors import InputError
from planesegnet.labelling import NDTRansacParams, fit_mask_planes, label_frame, segment_planes

# numerically sensitive: the labeller's fits and thresholds (numpy/OpenCV SIMD paths); `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a[:3], b[:3])) / np.linalg.norm(a[:3]) /
                                              np.linalg.norm(b[:3]), -1, 1))))


def test_noisy_plane_recovered_within_1deg_1cm(scene, pitch):
    n, d, _ = pitch([0.25, -0.15, -1.0], 2.2, 10)
    s = scene().plane(n, d)
    depth, labels, planes = s.render(noise_per_m=0.003, seed=1)
    assert depth[depth > 0].std() > 0  # the noise is really there
    out = label_frame(None, depth, s.K)
    assert len(out) == 1
    got = out.planes[0].numpy()
    assert angle_deg(got, planes[0]) < 1.0
    assert abs(got[3] - planes[0][3]) < 0.01
    assert np.linalg.norm(got[:3]) == pytest.approx(1.0, abs=1e-5) and got[3] >= 0
    assert out.masks[0].numpy()[depth > 0].mean() > 0.97


def test_two_perpendicular_planes_separated(scene, pitch, iou_of):
    floor_n, floor_d, R = pitch([0, -1, 0], 1.3, 25)   # floor 1.3 m below a camera pitched 25° down
    wall_n = R @ np.array([0, 0, -1.0])                  # wall 3.2 m ahead (horizontally)
    s = scene().plane(floor_n, floor_d).plane(wall_n, 3.2)
    depth, labels, planes = s.render(noise_per_m=0.002, seed=2)
    seg = segment_planes(depth, s.K)
    valid = depth > 0
    ids = []
    for k in (1, 2):
        iou, pid = iou_of(labels == k, seg.labels, valid)
        assert iou > 0.9, f"plane {k}: IoU {iou:.2f}"
        assert angle_deg(seg.planes[pid - 1], planes[k - 1]) < 2.0
        ids.append(pid)
    assert ids[0] != ids[1]


def test_step_of_5cm_separated(scene, pitch, iou_of):
    floor_n, floor_d, R = pitch([0, -1, 0], 1.2, 35)
    up, right, ahead = floor_n, R @ np.array([1.0, 0, 0]), R @ np.array([0, 0, 1.0])  # camera coordinates
    foot = -floor_d * floor_n                             # the floor point below the camera
    # a 5 cm platform: the plane 5 cm above the floor, limited to a rectangle 1.6 m ahead
    top_center = foot + 1.6 * ahead + 0.05 * up
    s = scene().plane(floor_n, floor_d - 0.05, center=top_center, half_extents=(0.45, 0.3), axes=(right, ahead))
    s.plane(floor_n, floor_d)
    depth, labels, planes = s.render(noise_per_m=0.0015, seed=3)
    assert np.allclose(planes[0][:3], planes[1][:3]) and abs(planes[1][3] - planes[0][3] - 0.05) < 1e-6
    seg = segment_planes(depth, s.K)
    valid = depth > 0
    iou_top, id_top = iou_of(labels == 1, seg.labels, valid)
    iou_floor, id_floor = iou_of(labels == 2, seg.labels, valid)
    assert iou_top > 0.8 and iou_floor > 0.8 and id_top != id_floor
    assert abs(seg.planes[id_floor - 1][3] - seg.planes[id_top - 1][3] - 0.05) < 0.015


@pytest.mark.parametrize("shape", ["sphere", "cylinder"])
@pytest.mark.parametrize("seed", [1, 4, 5])
def test_curved_surfaces_are_not_planes(scene, iou_of, shape, seed):
    s = scene()
    if shape == "sphere":
        s.sphere((0.0, 0.0, 1.6), 0.45)
    else:
        s.cylinder((0.05, 0.0, 1.7), 0.35, axis=(0, 1, 0), half_length=2.0)
    s.plane([0, 0, -1.0], 2.6)                            # wall behind
    depth, labels, planes = s.render(noise_per_m=0.0015, seed=seed)
    curved = (labels == 0) & (depth > 0)
    assert curved.mean() > 0.2
    seg = segment_planes(depth, s.K)
    assert (seg.labels[curved] > 0).mean() < 0.08, "curved surface labelled as a plane"
    iou, _ = iou_of(labels == 1, seg.labels, depth > 0)
    assert iou > 0.85  # the wall is still found


def test_coplanar_separate_surfaces_are_separate_instances(scene, pitch, iou_of):
    floor_n, floor_d, R = pitch([0, -1, 0], 1.4, 40)
    up, right, ahead = floor_n, R @ np.array([1.0, 0, 0]), R @ np.array([0, 0, 1.0])
    foot = -floor_d * floor_n
    s = scene()
    for side in (-1, 1):  # two 0.5 m table tops at one height, 0.5 m apart: the floor shows between them
        s.plane(floor_n, floor_d - 0.7, center=foot + 1.7 * ahead + 0.7 * up + side * 0.5 * right,
                half_extents=(0.25, 0.35), axes=(right, ahead))
    s.plane(floor_n, floor_d)
    depth, labels, planes = s.render(noise_per_m=0.0015, seed=5)
    seg = segment_planes(depth, s.K)
    valid = depth > 0
    (iou_a, id_a), (iou_b, id_b) = iou_of(labels == 1, seg.labels, valid), iou_of(labels == 2, seg.labels, valid)
    assert iou_a > 0.8 and iou_b > 0.8
    assert id_a != id_b
    assert angle_deg(seg.planes[id_a - 1], seg.planes[id_b - 1]) < 3


def test_all_missing_depth_gives_zero_planes():
    out = label_frame(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32),
                      {"fx": 50, "fy": 50, "cx": 32, "cy": 24})
    assert len(out) == 0 and out.masks.shape == (0, 48, 64) and out.planes.shape == (0, 4)


def test_nan_and_inf_depth_are_missing(scene, pitch):
    n, d, _ = pitch([0.1, -0.2, -1.0], 1.8, 5)
    s = scene().plane(n, d)
    depth, _, planes = s.render(noise_per_m=0.002, seed=6)
    depth[::7, :] = np.nan
    depth[:, ::9] = np.inf
    depth[5:20, 5:30] = -1.0
    out = label_frame(None, depth, s.K)
    assert len(out) == 1 and angle_deg(out.planes[0].numpy(), planes[0]) < 1.5
    assert not out.masks[0].numpy()[~np.isfinite(depth)].any()


def test_clear_errors_for_bad_inputs():
    depth = np.ones((40, 50), np.float32)
    k = {"fx": 40, "fy": 40, "cx": 25, "cy": 20}
    with pytest.raises(InputError, match="RGB is 60x40 but depth is 50x40"):
        label_frame(np.zeros((40, 60, 3), np.uint8), depth, k)
    with pytest.raises(InputError, match="intrinsics are missing"):
        label_frame(None, depth, None)
    with pytest.raises(InputError, match="missing cx"):
        label_frame(None, depth, {"fx": 1, "fy": 1, "cy": 2})
    with pytest.raises(InputError, match=r"\(H, W\)"):
        label_frame(None, np.ones((4, 5, 3)), k)
    with pytest.raises(InputError, match="intrinsics are for 640x480"):
        label_frame(None, depth, {**k, "width": 640, "height": 480})
    with pytest.raises(InputError, match="unknown labeller parameter"):
        NDTRansacParams().replace(not_a_param=1)


def test_same_name_same_result_and_tiny_images(scene, pitch):
    n, d, R = pitch([0, -1, 0], 1.2, 30)
    s = scene(96, 72, 90.0).plane(n, d).plane(R @ np.array([0, 0, -1.0]), 2.5)
    depth, _, _ = s.render(noise_per_m=0.002, seed=7)
    a = label_frame(None, depth, s.K, name="frame_7")
    b = label_frame(None, depth, s.K, name="frame_7")
    assert len(a) == len(b) >= 1 and (a.masks == b.masks).all()
    for hw in ((2, 2), (3, 17), (9, 5)):
        out = label_frame(None, np.full(hw, 2.0, np.float32), {"fx": 10, "fy": 10, "cx": 1, "cy": 1})
        assert out.masks.shape[1:] == hw


def test_fit_mask_planes(scene, pitch):
    n1, d1, R = pitch([0, -1, 0], 1.3, 25)
    s = scene().plane(n1, d1).plane(R @ np.array([0, 0, -1.0]), 3.2)
    depth, labels, planes = s.render(noise_per_m=0.002, seed=8)
    masks = np.stack([labels == 1, labels == 2, np.zeros_like(labels, bool)])
    masks[0, :3, :3] = True  # a few stray pixels do not move a robust fit
    fitted = fit_mask_planes(masks, depth, s.K)
    assert fitted.shape == (3, 4) and fitted.dtype == np.float32
    for i in range(2):
        assert angle_deg(fitted[i], planes[i]) < 1.0 and abs(fitted[i, 3] - planes[i, 3]) < 0.02
    assert np.isnan(fitted[2]).all()
    with pytest.raises(InputError, match="masks are"):
        fit_mask_planes(masks[:, :10], depth, s.K)
    assert fit_mask_planes(np.zeros((0,) + depth.shape, bool), depth, s.K).shape == (0, 4)


def test_thin_plane_smaller_than_the_cells_is_found(scene, iou_of):
    # a shelf board's front: a 10 cm tall strip (about 15 px) standing 8 cm proud of a wall 1.6 m away
    s = scene(240, 180, 230.0)
    s.plane([0, 0, -1.0], 1.52, center=(0.0, 0.05, 1.52), half_extents=(0.4, 0.05),
            axes=((1.0, 0, 0), (0, 1.0, 0)))
    s.plane([0.1, 0, -1.0], 1.6)
    depth, labels, planes = s.render(noise_per_m=0.0015, seed=9)
    strip = labels == 1
    assert 1000 < strip.sum() < 3500
    seg = segment_planes(depth, s.K)
    iou, pid = iou_of(strip, seg.labels, depth > 0)
    assert iou > 0.7
    assert angle_deg(seg.planes[pid - 1], planes[0]) < 5 and abs(seg.planes[pid - 1][3] - 1.52) < 0.02
    wall_iou, wall_id = iou_of(labels == 2, seg.labels, depth > 0)
    assert wall_iou > 0.9 and wall_id != pid
