"""The labeller's seam stage (labelling/seams.py): coplanar surfaces that a narrow gap separates."""
import numpy as np
import pytest

from planesegnet.data.rgbd import Intrinsics
from planesegnet.labelling import NDTRansacParams, segment_planes
from planesegnet.labelling.seams import split_at_grooves

# numerically sensitive: the labeller's fits and thresholds (numpy/OpenCV SIMD paths); `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def _doors(scene, gap_m=0.008, recess_m=0.02):
    """Two cabinet doors side by side on one plane 1.5 m away, ``gap_m`` apart, in front of a carcass
    ``recess_m`` behind them (what the gap shows), in front of a wall."""
    s = scene(320, 240, 460.0)
    n = np.array([0.12, 0.05, -1.0])
    n /= np.linalg.norm(n)
    right = np.cross(n, [0, 1.0, 0])
    right /= np.linalg.norm(right)
    up = np.cross(right, n)
    mid = 1.5 * -n  # on the doors' plane n·X + 1.5 = 0
    half_w, half_h = 0.2, 0.32
    for side in (-1, 1):
        centre = mid + side * (half_w + gap_m / 2) * right
        s.plane(n, 1.5, center=centre, half_extents=(half_w, half_h), axes=(right, up))
    s.plane(n, 1.5 + recess_m, center=mid - recess_m * n, half_extents=(2 * half_w + 0.02, half_h + 0.01),
            axes=(right, up))
    s.plane([0.0, 0.0, -1.0], 2.6)
    return s


def test_two_doors_behind_one_gap_are_separated(scene, iou_of):
    s = _doors(scene)
    depth, labels, planes = s.render(noise_per_m=0.004, seed=2)  # σ ≈ 1 cm at 1.5 m: the 2 cm recess is in it
    valid = depth > 0
    left, right = labels == 1, labels == 2
    assert left.sum() > 10000 and right.sum() > 10000

    # without the seam stage the doors are one instance: the gap pixels fall within the noise of their plane
    off = segment_planes(depth, s.K, NDTRansacParams(seam_split=False))
    iou_l, id_l = iou_of(left, off.labels, valid)
    iou_r, id_r = iou_of(right, off.labels, valid)
    assert id_l == id_r and iou_l < 0.6

    seg = segment_planes(depth, s.K)
    iou_l, id_l = iou_of(left, seg.labels, valid)
    iou_r, id_r = iou_of(right, seg.labels, valid)
    assert id_l != id_r and iou_l > 0.9 and iou_r > 0.9
    for k, gt in ((id_l, planes[0]), (id_r, planes[1])):  # each piece is refitted on its own pixels
        n = seg.planes[k - 1][:3]
        assert np.degrees(np.arccos(min(1.0, abs(n @ gt[:3])))) < 2.0
        assert abs(seg.planes[k - 1][3] - gt[3]) < 0.01


def test_flush_doors_without_a_gap_stay_one_plane(scene):
    s = _doors(scene, gap_m=0.0)
    depth, _, _ = s.render(noise_per_m=0.004, seed=2)
    on = segment_planes(depth, s.K)
    assert np.array_equal(on.labels, segment_planes(depth, s.K, NDTRansacParams(seam_split=False)).labels)


def test_quantised_depth_on_a_floor_is_not_cut_into_steps(scene, pitch):
    """A structured-light sensor rounds disparity to 1/8 px: on a floor seen at a slant, depth comes in straight
    steps (3–5 cm at 3–4 m) along lines of equal depth; a step is not a groove."""
    s = scene(320, 240, 290.0)
    n, d, _ = pitch([0.0, -1.0, 0.0], 1.3, 25.0)  # a floor 1.3 m below a camera pitched down by 25°
    s.plane(n, d)
    depth, labels, _ = s.render(noise_per_m=0.0015, seed=5)
    fb = 290.0 * 0.075  # focal × baseline, px·m
    disparity = np.round(fb / np.where(depth > 0, depth, 1.0) * 8.0) / 8.0
    depth = np.where((depth > 0) & (depth < 6.0), fb / disparity, 0.0).astype(np.float32)
    seg = segment_planes(depth, s.K)
    off = segment_planes(depth, s.K, NDTRansacParams(seam_split=False))
    assert len(seg) == len(off) and np.array_equal(seg.labels > 0, off.labels > 0)


def test_stage_handles_empty_tiny_and_border_instances(scene):
    s = _doors(scene)
    depth, _, _ = s.render(noise_per_m=0.004, seed=2)
    params = NDTRansacParams().validate()
    k = Intrinsics.from_any(s.K)
    calls = []

    def refit(ys, xs, plane0):
        calls.append(len(ys))
        return np.asarray(plane0, float), 0.001, False

    # no instances
    labels = np.zeros(depth.shape, np.int32)
    out = split_at_grooves(labels, [], [], depth, k, params, refit)
    assert out[0] is labels and out[1] == [] and not calls
    # a tiny instance, one in a 3-pixel strip at the border, one without depth: left alone
    labels[:2, :3] = 1
    labels[:, -3:] = 2
    labels[100:140, 100:140] = 3
    plane = [0.0, 0.0, -1.0, 1.5]
    no_depth = depth.copy()
    no_depth[100:140, 100:140] = 0
    new, planes, rms = split_at_grooves(labels, [plane] * 3, [0.0] * 3, no_depth, k, params, refit)
    assert np.array_equal(new, labels) and len(planes) == 3 and not calls


def test_a_line_of_outliers_is_not_a_groove(scene):
    """Real depth maps have flying pixels far behind a surface, often in lines along the edge of a hole. A
    sparse line of them raises the Hough votes and the mean depth along the line like a gap does, but a gap
    makes the whole line deep: the share test tells them apart."""
    s = _doors(scene, gap_m=0.0)  # one flat surface
    depth, _, _ = s.render(noise_per_m=0.004, seed=2)
    rng = np.random.default_rng(4)
    ys = np.arange(40, 200)
    ys = ys[rng.random(len(ys)) < 0.15]  # 15 % of a 160-pixel line, 2 px wide, 20 cm behind the surface
    depth[ys, 160:162] += 0.2
    without = segment_planes(depth, s.K, NDTRansacParams(seam_share_sigma=0.0))
    plain = segment_planes(depth, s.K, NDTRansacParams(seam_split=False))
    assert len(without) > len(plain)  # the mean test alone takes the line for a groove and cuts the surface
    on = segment_planes(depth, s.K)
    assert np.array_equal(on.labels, plain.labels)
