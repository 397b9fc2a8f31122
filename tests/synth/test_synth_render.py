"""Renderer: exact geometry, plane ground truth, determinism, sensor effects."""
from __future__ import annotations

import numpy as np
import pytest

from planesegnet.synth import SynthFrame, default_min_instance_pixels, render_scene
from planesegnet.synth.render import _solve_quadric, rasterize, shadow_factor
from planesegnet.synth.scene import Camera, Light, Quadric, Scene, SceneBuilder, look_rotation
from planesegnet.synth.textures import Material, NoiseBank


def _back_project(frame: SynthFrame) -> np.ndarray:
    """(H, W, 3) camera-frame points of the clean depth."""
    h, w = frame.labels.shape
    k = frame.intrinsics
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = frame.depth_clean.astype(np.float64)
    return np.stack([(u - k["cx"]) / k["fx"] * z, (v - k["cy"]) / k["fy"] * z, z], axis=-1)


@pytest.fixture(scope="module")
def frames() -> list[SynthFrame]:
    return [render_scene(seed, 128, 96) for seed in range(8)]


def test_frame_fields_have_documented_shapes_and_types(frames):
    f = frames[0]
    assert f.rgb.shape == (96, 128, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (96, 128) and f.depth.dtype == np.float32
    assert f.depth_clean.shape == (96, 128) and f.depth_clean.dtype == np.float32
    assert f.labels.shape == (96, 128) and f.labels.dtype == np.uint16
    assert f.planes.dtype == np.float32 and f.planes.shape == (int(f.labels.max()), 4)
    assert set(f.intrinsics) == {"fx", "fy", "cx", "cy"}
    assert f.intrinsics["cx"] == 64.0 and f.intrinsics["cy"] == 48.0
    assert len(f.part_names) == len(f.planes)
    assert f.normals.shape == (96, 128, 3)


def test_same_seed_renders_the_same_frame_and_other_seeds_differ():
    a = render_scene(11, 96, 72)
    b = render_scene(11, 96, 72)
    c = render_scene(12, 96, 72)
    for name in ("rgb", "depth", "depth_clean", "labels", "planes"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.rgb, c.rgb)


def test_planes_are_exact_for_the_clean_depth_of_their_pixels(frames):
    for f in frames:
        X = _back_project(f)
        k = len(f.planes)
        assert k >= 3, "every frame should show a few planes"
        ids = np.unique(f.labels)
        assert set(ids.tolist()) - {0} == set(range(1, k + 1)), "labels must be 1..K without gaps"
        for i in range(1, k + 1):
            n, d = f.planes[i - 1, :3].astype(np.float64), float(f.planes[i - 1, 3])
            assert abs(np.linalg.norm(n) - 1.0) < 1e-5
            assert d >= 0.0
            residual = np.abs(X[f.labels == i] @ n + d)
            assert residual.max() < 1e-4, (f.seed, i, f.part_names[i - 1], residual.max())


def test_instances_respect_the_minimum_size_and_can_be_tiny(frames):
    smallest = []
    for f in frames:
        areas = np.bincount(f.labels.ravel())[1:]
        assert areas.min() >= default_min_instance_pixels(128, 96)
        smallest.append(areas.min())
    assert min(smallest) < 0.01 * 128 * 96, "small planes (< 1 % of the image) should occur"
    f = render_scene(3, 128, 96, min_instance_pixels=400)
    assert np.bincount(f.labels.ravel())[1:].min() >= 400


def test_curved_objects_are_labelled_non_planar(frames):
    # label 0 on pixels that do have a surface: spheres, cylinders, cones (or planes below the size limit)
    nonplanar = [float(((f.labels == 0) & (f.depth_clean > 0)).mean()) for f in frames]
    assert max(nonplanar) > 0.01
    # a label-0 region of a curved object does not fit one plane: check the largest such region
    f = frames[int(np.argmax(nonplanar))]
    X = _back_project(f)[(f.labels == 0) & (f.depth_clean > 0)]
    centred = X - X.mean(0)
    smallest_sv = np.linalg.svd(centred, full_matrices=False)[1][-1] / np.sqrt(len(X))
    assert smallest_sv > 1e-3


def test_sensor_depth_is_noisy_with_holes_and_close_to_the_clean_depth(frames):
    holes, errors = [], []
    for f in frames:
        assert np.all(f.depth_clean > 0), "rooms are closed: every ray hits something"
        valid = f.depth > 0
        holes.append(1 - valid.mean())
        rel = np.abs(f.depth[valid] - f.depth_clean[valid]) / f.depth_clean[valid]
        errors.append(np.median(rel))
        assert np.percentile(rel, 99) < 0.08
        assert f.depth[valid].max() <= 8.5 and f.depth[valid].min() >= 0.35
    assert max(holes) > 0.005 and np.mean(holes) < 0.3
    assert min(errors) > 0, "depth must not equal the clean depth"


def test_large_frames_render():
    f = render_scene(2, 640, 480)
    assert f.rgb.shape == (480, 640, 3) and len(f.planes) >= 3
    assert f.intrinsics["cx"] == 320.0


def test_focal_length_is_used_as_given():
    f = render_scene(4, 96, 72, focal_px=70.0)
    assert f.intrinsics["fx"] == f.intrinsics["fy"] == 70.0


def test_too_small_images_are_refused():
    with pytest.raises(ValueError, match="too small"):
        render_scene(0, 4, 4)


# ------------------------------------------------------------------------------------------- geometry units
def test_quadric_roots_match_hand_computed_values():
    sphere = Quadric("ellipsoid", np.zeros(3), np.eye(3), Material(), radii=np.array([1.0, 1.0, 1.0]))
    # ray from (0, 0, -5) along +z hits the unit sphere at z = -1: t = 4
    t = _solve_quadric(sphere, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -5.0]), t_min=0.0, t_max=np.inf)
    assert float(t) == pytest.approx(4.0)
    cyl = Quadric("cylinder", np.zeros(3), np.eye(3), Material(), radius=0.5, half_length=1.0)
    # from (-3, 0, 0.2) along +x: side at x = -0.5 -> t = 2.5; above the top (z = 1.5): missed
    assert float(_solve_quadric(cyl, np.array([1.0, 0, 0]), np.array([-3.0, 0, 0.2]), t_min=0, t_max=np.inf)) \
        == pytest.approx(2.5)
    assert np.isinf(_solve_quadric(cyl, np.array([1.0, 0, 0]), np.array([-3.0, 0, 1.5]), t_min=0, t_max=np.inf))
    cone = Quadric("cone", np.zeros(3), np.eye(3), Material(), r0=1.0, r1=0.0, length=2.0)
    # radius at height 1 is 0.5: from (-3, 0, 1) along +x -> t = 2.5
    assert float(_solve_quadric(cone, np.array([1.0, 0, 0]), np.array([-3.0, 0, 1.0]), t_min=0, t_max=np.inf)) \
        == pytest.approx(2.5)


def _frontal_camera(width=64, height=48, f=50.0) -> Camera:
    # world z up; camera at the origin looking along +x
    return Camera(width, height, f, f, width / 2, height / 2, look_rotation([1.0, 0, 0]), np.zeros(3))


def test_polygons_cover_exactly_their_projection_and_share_edges_without_gaps():
    b = SceneBuilder()
    mat = Material()
    # two squares in the plane x = 2 sharing the edge y = 0 (world), facing the camera (-x)
    left = np.array([[2, 0.5, -0.5], [2, 0.5, 0.5], [2, 0.0, 0.5], [2, 0.0, -0.5]], float)
    right = np.array([[2, 0.0, -0.5], [2, 0.0, 0.5], [2, -0.5, 0.5], [2, -0.5, -0.5]], float)
    b.polygon(left, mat, outward=[-1, 0, 0])
    b.polygon(right, mat, outward=[-1, 0, 0])
    cam = _frontal_camera()
    scene = Scene(surfaces=b.surfaces, quadrics=[], light=Light(position=np.zeros(3), color=np.ones(3)),
                  bank=NoiseBank(np.random.default_rng(0)))
    r = rasterize(scene, cam)
    covered = r.element >= 0
    # the union spans camera x in [-0.5, 0.5] m at z = 2: pixel columns |c - 32| <= 12.5, rows likewise
    v, u = np.mgrid[0:48, 0:64]
    expected = (np.abs(u - 32) <= 12.5) & (np.abs(v - 24) <= 12.5)
    np.testing.assert_array_equal(covered, expected)
    np.testing.assert_allclose(1.0 / r.inv_depth[covered], 2.0, rtol=1e-6)
    # world +y is camera -x: the "left" square (y > 0) is on the image's left
    assert set(np.unique(r.element[:, :32][covered[:, :32]])) == {0}
    # one-sided surfaces seen from behind are culled
    scene.surfaces[0].normal = -scene.surfaces[0].normal
    scene.surfaces[0].offset = -scene.surfaces[0].offset
    culled = rasterize(scene, cam)
    assert 0 not in culled.element_surface.tolist()
    assert not (culled.element >= 0)[:, :32].any()


def test_shadow_rays_find_the_occluder_between_point_and_light():
    b = SceneBuilder()
    b.new_group()
    b.box([2.0, 0.0, 1.0], (0.5, 0.5, 0.5), None, Material())
    b.end_group()
    light = Light(position=np.array([2.0, 0.0, 2.5]), color=np.ones(3), radius_m=0.0)
    scene = Scene(surfaces=b.surfaces, quadrics=[], light=light, bank=NoiseBank(np.random.default_rng(0)),
                  n_shadow_groups=b.n_groups)
    cam = Camera(64, 48, 50.0, 50.0, 32, 24, look_rotation([1.0, 0, -0.5]), np.array([0.0, 0.0, 1.5]))
    floor_pts = np.array([[2.0, 0.0, 0.0], [2.1, 0.1, 0.0], [4.0, 2.0, 0.0], [0.5, -1.5, 0.0]])
    X = cam.to_camera(floor_pts).astype(np.float32)
    up = cam.direction_to_camera(np.array([0, 0, 1.0])).astype(np.float32)
    normals = np.repeat(up[None], len(X), 0)
    L = cam.to_camera(light.position[None])[0].astype(np.float32)
    ldir = (L - X) / np.linalg.norm(L - X, axis=1, keepdims=True)
    ndl = np.sum(normals * ldir, axis=1)
    lit = shadow_factor(scene, cam, X, normals, ndl, L, up, np.ones(len(X), bool), np.random.default_rng(0))
    np.testing.assert_array_equal(lit, [0.0, 0.0, 1.0, 1.0])
