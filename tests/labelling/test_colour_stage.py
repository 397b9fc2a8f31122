"""The labeller's colour stage (labelling/colour.py): surfaces a few mm proud of a plane, told apart by RGB."""
import numpy as np
import pytest

from planesegnet.errors import InputError
from planesegnet.labelling import NDTRansacParams, label_frame, segment_planes

# numerically sensitive: the labeller's fits and thresholds (numpy/OpenCV SIMD paths); `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def _wall_with_picture(scene, proud_m):
    """A wall 2.6 m away, slightly turned, with a 90 x 60 cm rectangle ``proud_m`` in front of it."""
    s = scene(240, 180, 230.0)
    n = np.array([0.15, 0.05, -1.0])
    n /= np.linalg.norm(n)
    d_wall = 2.6
    centre = -(d_wall - proud_m) * n + np.array([0.15, 0.1, 0.0])  # a point on the picture's plane
    centre -= (n @ centre + (d_wall - proud_m)) * n
    right = np.cross(n, [0, 1.0, 0])
    right /= np.linalg.norm(right)
    up = np.cross(right, n)
    s.plane(n, d_wall - proud_m, center=centre, half_extents=(0.45, 0.3), axes=(right, up))
    s.plane(n, d_wall)
    return s


def _rgb(labels, colours, seed=0):
    rng = np.random.default_rng(seed)
    img = np.asarray(colours, float)[labels] + rng.normal(0, 3.0, labels.shape + (3,))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_picture_12mm_proud_of_a_wall_is_separated_by_colour(scene, iou_of):
    s = _wall_with_picture(scene, 0.012)
    depth, labels, planes = s.render(noise_per_m=0.002, seed=4)  # σ ≈ 1.45 cm at 2.6 m: more than the 12 mm
    rgb = _rgb(labels, [(0, 0, 0), (60, 80, 140), (200, 190, 170)])
    valid = depth > 0
    picture, wall = labels == 1, labels == 2
    assert 3000 < picture.sum() < 12000

    # depth alone cannot see it (this is what the colour stage is for)
    alone = segment_planes(depth, s.K)
    assert iou_of(picture, alone.labels, valid)[0] < 0.5

    seg = segment_planes(depth, s.K, rgb=rgb)
    iou_p, id_p = iou_of(picture, seg.labels, valid)
    iou_w, id_w = iou_of(wall, seg.labels, valid)
    assert iou_p > 0.8 and iou_w > 0.9 and id_p != id_w
    assert abs(seg.planes[id_p - 1][3] - planes[0][3]) < 0.006  # its own plane, within 6 mm
    # the stage can be switched off
    off = segment_planes(depth, s.K, NDTRansacParams(colour_split=False), rgb=rgb)
    assert np.array_equal(off.labels, alone.labels)


def test_rgb_of_pure_noise_is_ignored(scene):
    s = _wall_with_picture(scene, 0.012)
    depth, _, _ = s.render(noise_per_m=0.002, seed=4)
    noise = np.random.default_rng(3).integers(0, 255, depth.shape + (3,), dtype=np.uint8)
    assert np.array_equal(segment_planes(depth, s.K, rgb=noise).labels, segment_planes(depth, s.K).labels)


def test_coplanar_texture_is_never_split(scene):
    # a tiled wall: strong colour edges every 12 px, no depth offset anywhere
    s = scene(240, 180, 230.0)
    s.plane([0.1, -0.05, -1.0], 2.4)
    depth, labels, _ = s.render(noise_per_m=0.002, seed=5)
    yy, xx = np.mgrid[:180, :240]
    tiles = ((yy // 12 + xx // 12) % 2).astype(int)
    rgb = _rgb(tiles, [(40, 40, 45), (220, 220, 210)], seed=1)
    seg = segment_planes(depth, s.K, rgb=rgb)
    assert len(seg) == 1 and (seg.labels[depth > 0] == 1).mean() > 0.95


def test_rgb_must_match_the_depth_map(scene):
    s = scene()
    s.plane([0, 0, -1.0], 2.0)
    depth, _, _ = s.render(seed=6)
    with pytest.raises(InputError, match="depth map's size"):
        segment_planes(depth, s.K, rgb=np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InputError, match="uint8"):
        segment_planes(depth, s.K, rgb=np.zeros(depth.shape + (3,), np.float32))
    with pytest.raises(InputError, match="register and resize"):
        label_frame(np.zeros((10, 10, 3), np.uint8), depth, s.K)
    # label_frame takes float images in [0, 1] and converts them
    out = label_frame(np.full(depth.shape + (3,), 0.5, np.float32), depth, s.K)
    assert len(out) == 1


@pytest.mark.parametrize("size", [(8, 8), (2, 40)])
def test_tiny_and_blank_images_with_rgb(scene, size):
    s = scene(size[1], size[0], 20.0)
    s.plane([0, 0, -1.0], 2.0)
    depth, _, _ = s.render(seed=7)
    for rgb in (np.zeros(depth.shape + (3,), np.uint8), np.random.default_rng(0).integers(0, 255, depth.shape + (3,),
                                                                                          dtype=np.uint8)):
        seg = segment_planes(depth, s.K, rgb=rgb)
        assert seg.labels.shape == depth.shape and len(seg.planes) == len(seg)


def test_compacted_region_ids_give_the_same_result(scene, monkeypatch):
    # region ids are component x instance codes; past a size they are compacted (np.unique): same answer
    from planesegnet.labelling import colour

    s = _wall_with_picture(scene, 0.012)
    depth, labels, _ = s.render(noise_per_m=0.002, seed=4)
    rgb = _rgb(labels, [(0, 0, 0), (60, 80, 140), (200, 190, 170)])
    dense = segment_planes(depth, s.K, rgb=rgb)
    monkeypatch.setattr(colour, "_DENSE_MAX_REGIONS", 0)
    compact = segment_planes(depth, s.K, rgb=rgb)
    assert len(dense) >= 2 and np.array_equal(dense.labels, compact.labels)
    assert np.allclose(dense.planes, compact.planes)
