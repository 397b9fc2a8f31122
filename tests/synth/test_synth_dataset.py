"""Dataset writer: generic RGB-D layout, COCO annotations, seeds, worker processes."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from pycocotools.coco import COCO

from planesegnet.synth import frame_seed, generate_dataset, render_scene
from planesegnet.utils import rle
from planesegnet.utils.io import read_depth_png, read_rgb


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    generate_dataset(out, count=3, seed=5, width=80, height=60, progress=False)
    return out


def test_layout_and_intrinsics(dataset):
    intr = json.loads((dataset / "intrinsics.json").read_text())
    assert intr == {"fx": 72.0, "fy": 72.0, "cx": 40.0, "cy": 30.0, "width": 80, "height": 60, "depth_scale": 1000.0}
    for folder in ("rgb", "depth", "depth_clean", "labels"):
        names = sorted(p.name for p in (dataset / folder).iterdir())
        assert names == ["000000.png", "000001.png", "000002.png"], folder
    assert read_rgb(dataset / "rgb" / "000001.png").shape == (60, 80, 3)
    for folder in ("depth", "depth_clean", "labels"):
        a = np.asarray(Image.open(dataset / folder / "000001.png"))
        assert a.dtype == np.uint16 and a.shape == (60, 80), folder
    assert not list(dataset.rglob("*.tmp*")), "no temporary files left behind"


def test_annotations_load_in_pycocotools_and_match_the_label_maps(dataset):
    coco = COCO(str(dataset / "annotations.json"))
    assert coco.loadCats(coco.getCatIds()) == [{"id": 1, "name": "plane", "supercategory": "plane"}]
    assert sorted(coco.getImgIds()) == [1, 2, 3]
    for image in coco.loadImgs(coco.getImgIds()):
        assert image["file_name"].startswith("rgb/") and (dataset / image["file_name"]).is_file()
        assert (image["width"], image["height"]) == (80, 60)
        labels = np.asarray(Image.open(dataset / image["label_file"]))
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[image["id"]]))
        assert len(anns) == labels.max() >= 1
        for k, ann in enumerate(anns, start=1):
            mask = rle.decode(ann["segmentation"])
            np.testing.assert_array_equal(mask, labels == k)
            np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), mask)
            ys, xs = np.nonzero(mask)
            assert ann["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
            assert ann["area"] == mask.sum() and ann["iscrowd"] == 0 and ann["category_id"] == 1
            n = np.asarray(ann["plane"][:3])
            assert abs(np.linalg.norm(n) - 1) < 1e-5 and ann["plane"][3] >= 0


def test_stored_seed_re_renders_the_frame_and_depth_is_in_millimetres(dataset):
    meta = json.loads((dataset / "annotations.json").read_text())
    image = meta["images"][2]
    assert image["seed"] == frame_seed(5, 2)
    frame = render_scene(image["seed"], 80, 60, focal_px=meta["info"]["focal_px"])
    np.testing.assert_array_equal(read_rgb(dataset / image["file_name"]), frame.rgb)
    depth = read_depth_png(dataset / image["depth_file"], 1000.0)
    np.testing.assert_allclose(depth, frame.depth, atol=0.0005 + 1e-6)
    assert ((depth == 0) == (frame.depth == 0)).all()
    clean = read_depth_png(dataset / image["depth_clean_file"], 1000.0)
    np.testing.assert_allclose(clean, frame.depth_clean, atol=0.0005 + 1e-6)
    # plane of annotation k agrees with the stored clean depth up to millimetre rounding
    labels = np.asarray(Image.open(dataset / image["label_file"]))
    ann = [a for a in meta["annotations"] if a["image_id"] == image["id"]][0]
    v, u = np.nonzero(labels == 1)
    z = clean[v, u]
    X = np.stack([(u - 40.0) / 72.0 * z, (v - 30.0) / 72.0 * z, z], 1)
    assert np.abs(X @ np.asarray(ann["plane"][:3]) + ann["plane"][3]).max() < 2e-3


def test_frame_seeds_are_deterministic_and_do_not_repeat_across_datasets():
    assert frame_seed(0, 1) == frame_seed(0, 1)
    seeds = {frame_seed(s, i) for s in range(5) for i in range(200)}
    assert len(seeds) == 1000
    assert all(0 <= s < 2 ** 53 for s in seeds)
    with pytest.raises(ValueError):
        frame_seed(-1, 0)


def test_worker_processes_write_the_same_dataset(tmp_path, dataset):
    out = generate_dataset(tmp_path / "par", count=3, seed=5, width=80, height=60, workers=2, progress=False)
    a = json.loads((dataset / "annotations.json").read_text())
    b = json.loads((out / "annotations.json").read_text())
    assert a == b
    for stem in ("000000", "000002"):
        np.testing.assert_array_equal(read_rgb(out / "rgb" / f"{stem}.png"), read_rgb(dataset / "rgb" / f"{stem}.png"))


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="count"):
        generate_dataset("unused", count=0, seed=0, width=64, height=48, progress=False)
    with pytest.raises(ValueError, match="size"):
        generate_dataset("unused", count=1, seed=0, width=4, height=48, progress=False)


def test_min_plane_area_drops_exactly_the_small_planes_of_the_same_frames(tmp_path, dataset):
    out = generate_dataset(tmp_path / "big", count=3, seed=5, width=80, height=60, progress=False,
                           min_plane_area=0.01)
    small = json.loads((dataset / "annotations.json").read_text())
    big = json.loads((out / "annotations.json").read_text())
    assert big["info"]["min_instance_pixels"] == 48  # ceil(0.01 * 80 * 60)
    key = lambda a: (a["image_id"], a["segmentation"]["counts"])  # noqa: E731
    expected = sorted(key(a) for a in small["annotations"] if a["area"] >= 48)
    assert sorted(key(a) for a in big["annotations"]) == expected
    assert len(expected) < len(small["annotations"]), "the test set must contain planes under 1 %"
    for name in ("rgb/000001.png", "depth/000001.png"):
        assert np.array_equal(np.asarray(Image.open(dataset / name)), np.asarray(Image.open(out / name)))
    with pytest.raises(ValueError, match="min_plane_area"):
        generate_dataset(tmp_path / "bad", count=1, seed=0, width=16, height=16, min_plane_area=1.5)


def test_handheld_camera_poses_are_recorded_and_re_render(tmp_path):
    out = generate_dataset(tmp_path / "hh", count=2, seed=3, width=48, height=36, progress=False,
                           camera_poses="handheld")
    coco = json.loads((out / "annotations.json").read_text())
    assert coco["info"]["camera_poses"] == "handheld"
    image = coco["images"][0]
    frame = render_scene(image["seed"], 48, 36, focal_px=coco["info"]["focal_px"], camera_poses="handheld")
    assert np.array_equal(read_rgb(out / image["file_name"]), frame.rgb)
    room = render_scene(image["seed"], 48, 36, focal_px=coco["info"]["focal_px"])
    assert not np.array_equal(room.rgb, frame.rgb)  # the same room, another view
    with pytest.raises(ValueError, match="camera_poses"):
        generate_dataset(tmp_path / "bad", count=1, seed=0, width=16, height=16, progress=False,
                         camera_poses="drone")
    assert not (tmp_path / "bad").exists()
