"""Real-photo textures in the synthetic generator (planesegnet.synth.photo, `planeseg synth --photo-textures`)."""
from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from planesegnet.errors import InputError
from planesegnet.synth import generate_dataset
from planesegnet.synth.layout import build_scene
from planesegnet.synth.photo import PhotoBank, PhotoTexture, apply_photo_textures, eligible, photo_rng
from planesegnet.synth.render import render_scene
from planesegnet.synth.textures import NoiseBank

W, H = 96, 72
# saturated photos with a texture: the dominant channel survives the colour jitter (saturation >= 0.5, hue
# +-25 degrees, gains +-15 %), so a texture's colour says which photo it came from
DOMINANT = {"red.png": 0, "green.jpg": 1}


@pytest.fixture
def photos(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name, channel in DOMINANT.items():
        img = np.full((60, 80, 3), 25, np.uint8)
        img[..., channel] = 150 + rng.integers(0, 100, (60, 80))  # texture within the dominant channel
        cv2.imwrite(str(folder / name), img[:, :, ::-1])
    (folder / "notes.txt").write_text("not a photo")
    return folder


def test_bank_lists_the_photos_and_rejects_missing_or_empty_folders(tmp_path, photos):
    assert [p.name for p in PhotoBank(photos).files] == ["green.jpg", "red.png"]
    with pytest.raises(InputError, match="nothere: photo texture folder does not exist"):
        PhotoBank(tmp_path / "nothere")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.md").write_text("no photos")
    with pytest.raises(InputError, match="empty: no photos"):
        PhotoBank(tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "broken.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(InputError, match="broken.jpg: cannot read"):
        PhotoBank(tmp_path / "bad").image(0)


def test_texture_is_attached_to_the_surface_frame():
    """Texel (row j, column i) sits at u = i m, v = -j m (v up, rows down); mirrored tiling repeats every 2(n-1)."""
    image = np.random.default_rng(1).random((6, 9, 3)).astype(np.float32)
    m = 0.01
    tex = PhotoTexture(image=image, metres_per_px=m)
    jj, ii = np.mgrid[0:6, 0:9]
    u, v = ii.ravel() * m, -jj.ravel() * m
    bank = NoiseBank(np.random.default_rng(0), size=16)
    np.testing.assert_allclose(tex.albedo(u, v, bank), image.reshape(-1, 3), atol=1e-5)
    period_u, period_v = 2 * (9 - 1) * m, 2 * (6 - 1) * m
    np.testing.assert_allclose(tex.albedo(u + 3 * period_u, v - 2 * period_v, bank), image.reshape(-1, 3), atol=1e-4)
    # mirrored: one texel past the right edge is the texel left of it
    np.testing.assert_allclose(tex.albedo(np.array([9 * m]), np.array([0.0]), bank), image[0, 7][None], atol=1e-5)
    # a rotation by 90 degrees maps texel (0, i) to (u, v) = (0, i m)
    rot = PhotoTexture(image=image, metres_per_px=m, angle=np.pi / 2)
    np.testing.assert_allclose(rot.albedo(np.zeros(9), np.arange(9) * m, bank), image[0], atol=1e-5)


def test_textures_come_from_the_given_photos(photos):
    bank = PhotoBank(photos)
    noise = NoiseBank(np.random.default_rng(0), size=16)
    seen = set()
    for seed in range(6):
        scene, _, _ = build_scene(np.random.default_rng(seed))
        before = {id(s): s.material for s in scene.surfaces}
        made = apply_photo_textures(scene, bank, photo_rng(seed), 1.0)
        assert made
        for s in scene.surfaces:
            if not eligible(s.name):
                assert s.material is before[id(s)]  # only walls, floors, fronts and tops change
                continue
            tex = s.material
            assert isinstance(tex, PhotoTexture) and any(tex is t for t in made)
            assert tex.ir_dropout == before[id(s)].ir_dropout and tex.specular == before[id(s)].specular
            name = tex.source.rsplit("/", 1)[-1]
            seen.add(name)
            u0, v0, u1, v1 = s.uv_extent()
            rng = np.random.default_rng(seed)
            alb = tex.albedo(rng.uniform(u0, u1, 200), rng.uniform(v0, v1, 200), noise)
            assert (alb.argmax(1) == DOMINANT[name]).all(), name
    assert seen == set(DOMINANT)


def test_ground_truth_and_depth_unchanged_and_frames_deterministic(photos):
    for seed in (3, 11):
        plain = render_scene(seed, W, H)
        a = render_scene(seed, W, H, photo_textures=photos, photo_fraction=1.0)
        b = render_scene(seed, W, H, photo_textures=PhotoBank(photos), photo_fraction=1.0)
        for key in ("labels", "depth", "depth_clean", "planes", "normals", "camera_pose"):
            np.testing.assert_array_equal(getattr(a, key), getattr(plain, key), err_msg=key)
        assert a.part_names == plain.part_names and a.intrinsics == plain.intrinsics
        assert not np.array_equal(a.rgb, plain.rgb)
        np.testing.assert_array_equal(a.rgb, b.rgb)
        assert a.photos == b.photos and a.photos
        none = render_scene(seed, W, H, photo_textures=photos, photo_fraction=0.0)
        np.testing.assert_array_equal(none.rgb, plain.rgb)  # the photo stream leaves the frame's own draws alone
        assert none.photos == []


def test_dataset_lists_photos_and_keeps_annotations(tmp_path, photos):
    plain = json.loads((generate_dataset(tmp_path / "plain", count=3, seed=4, width=W, height=H, progress=False)
                        / "annotations.json").read_text())
    out = generate_dataset(tmp_path / "photo", count=3, seed=4, width=W, height=H, progress=False,
                           photo_textures=photos, photo_fraction=1.0)
    coco = json.loads((out / "annotations.json").read_text())
    assert coco["annotations"] == plain["annotations"]
    assert coco["info"]["photo_textures"]["photos"] == 2 and coco["info"]["photo_textures"]["fraction"] == 1.0
    assert all(im["photos"] and set(im["photos"]) <= set(DOMINANT) for im in coco["images"])
    for im in plain["images"]:
        a = cv2.imread(str(tmp_path / "plain" / im["depth_file"]), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(out / im["depth_file"]), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("folder, message", [("missing", "photo texture folder does not exist"),
                                             ("empty", "no photos")])
def test_cli_names_a_missing_or_empty_folder(tmp_path, folder, message):
    (tmp_path / "empty").mkdir()
    r = subprocess.run([sys.executable, "-m", "planesegnet", "synth", "out", "--count", "1", "--size", "64x48",
                        "--photo-textures", folder, "--quiet"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0 and len(lines) == 1 and folder in lines[0] and message in lines[0], r.stderr
    assert not (tmp_path / "out").exists()
