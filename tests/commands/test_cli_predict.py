"""`planeseg predict` in a subprocess: every output file checked against DESIGN.md; bad input handled."""
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import REAL_DATA, save_tiny_model, planeseg
from planesegnet.utils import rle

TINY = ["model.backbone.pretrained=null", "model.input.width=160", "model.input.height=120",
        "model.post.conf_threshold=0.0", "model.post.score_threshold=0.0"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return save_tiny_model(tmp_path_factory, TINY)


def check_outputs(out: Path, stem: str, width: int, height: int):
    record = json.loads((out / f"{stem}.json").read_text())
    assert set(record) >= {"image", "width", "height", "planes"}
    assert (record["width"], record["height"]) == (width, height)
    scores = [p["score"] for p in record["planes"]]
    assert scores == sorted(scores, reverse=True)
    labels = np.asarray(Image.open(out / f"{stem}_labels.png"))
    assert labels.shape == (height, width) and labels.dtype == np.uint16
    assert labels.max() <= len(record["planes"])
    painted = np.zeros((height, width), bool)
    for p in record["planes"]:
        assert set(p) >= {"id", "score", "bbox", "area", "segmentation"}
        m = rle.decode(p["segmentation"])
        assert m.shape == (height, width) and m.sum() == p["area"]
        x, y, w, h = p["bbox"]
        if m.any():
            ys, xs = np.nonzero(m)
            assert xs.min() >= np.floor(x) and xs.max() < np.ceil(x + w) + 1
            assert ys.min() >= np.floor(y) and ys.max() < np.ceil(y + h) + 1
        # each pixel shows the highest-scoring mask covering it: ids are in score order
        assert np.all(labels[m & ~painted] == p["id"])
        painted |= m
    assert np.all(labels[~painted] == 0)
    overlay = Image.open(out / f"{stem}_overlay.jpg")
    assert overlay.size == (width, height) and overlay.format == "JPEG"
    return record


def test_predict_generated_image_and_formats(tmp_path, model_file):
    img = tmp_path / "scene.png"
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 255, (90, 130, 3), dtype=np.uint8)).save(img)
    out = tmp_path / "out"
    proc = planeseg("predict", img, "--out", out, "--model", model_file)
    assert "1 images" in proc.stdout
    record = check_outputs(out, "scene", 130, 90)
    assert len(record["planes"]) > 0
    results = json.loads((out / "results.json").read_text())
    assert len(results) == len(record["planes"])
    assert all(r["category_id"] == 1 and len(r["bbox"]) == 4 and "segmentation" in r for r in results)
    # pycocotools reads the results file as is
    from pycocotools import mask as mask_utils
    mask_utils.decode({"size": results[0]["segmentation"]["size"],
                       "counts": results[0]["segmentation"]["counts"].encode()})
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_predict_real_frames(tmp_path, model_file):
    frames = [REAL_DATA / "tum_rgbd_open3d" / "TUM_color.png", REAL_DATA / "nyu_depth_v2_open3d" / "NYU_color.ppm",
              REAL_DATA / "stanford2d3ds_office5_sam3d" /
              "camera_5c2959c3089c4ac5a7c5c913cc0df78d_office_5_frame_41_domain_rgb.png",
              REAL_DATA / "redwood_livingroom1_open3d" / "color" / "00000.jpg"]
    frames = [f for f in frames if f.is_file()]
    if not frames:
        pytest.skip("../shared/data/real is absent")
    src = tmp_path / "frames"
    src.mkdir()
    for f in frames:
        (src / f.name).symlink_to(f)
    out = tmp_path / "out"
    planeseg("predict", src, "--out", out, "--model", model_file, "--no-progress")
    for f in frames:
        w, h = Image.open(f).size
        check_outputs(out, f.stem, w, h)


def test_predict_glob_grayscale_rgba_16bit(tmp_path, model_file):
    rng = np.random.default_rng(1)
    Image.fromarray(rng.integers(0, 255, (50, 70), dtype=np.uint8)).save(tmp_path / "g.png")
    Image.fromarray(rng.integers(0, 255, (50, 70, 4), dtype=np.uint8)).save(tmp_path / "rgba.png")
    Image.fromarray(rng.integers(0, 65535, (50, 70), dtype=np.uint16)).save(tmp_path / "deep.png")
    out = tmp_path / "out"
    planeseg("predict", str(tmp_path / "*.png"), "--out", out, "--model", model_file)
    for stem in ("g", "rgba", "deep"):
        check_outputs(out, stem, 70, 50)


def test_bad_inputs_one_line_errors(tmp_path, model_file):
    out = tmp_path / "out"
    cases = {}
    cases["missing"] = tmp_path / "nope.png"
    (tmp_path / "empty.png").write_bytes(b"")
    cases["empty"] = tmp_path / "empty.png"
    good = np.random.default_rng(2).integers(0, 255, (40, 60, 3), dtype=np.uint8)
    Image.fromarray(good).save(tmp_path / "whole.png")
    data = (tmp_path / "whole.png").read_bytes()
    (tmp_path / "truncated.png").write_bytes(data[: len(data) // 2])
    cases["truncated"] = tmp_path / "truncated.png"
    (tmp_path / "text.jpg").write_text("this is not a JPEG")
    cases["unreadable"] = tmp_path / "text.jpg"
    for name, path in cases.items():
        proc = planeseg("predict", path, "--out", out, "--model", model_file, check=False)
        assert proc.returncode != 0, name
        err = proc.stderr.strip().splitlines()
        assert len(err) == 1 and path.name in err[0] and "Traceback" not in proc.stderr, (name, proc.stderr)
        assert not (out / f"{path.stem}.json").exists()
    empty_dir = tmp_path / "nothing"
    empty_dir.mkdir()
    (empty_dir / "readme.txt").write_text("no images here")
    proc = planeseg("predict", empty_dir, "--out", out, "--model", model_file, check=False)
    assert proc.returncode != 0 and "nothing" in proc.stderr and "no images" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    for bad_model in (tmp_path / "text.jpg", tmp_path / "missing.safetensors"):
        proc = planeseg("predict", tmp_path / "whole.png", "--out", out, "--model", bad_model, check=False)
        assert proc.returncode != 0 and bad_model.name in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_folder_mode_skips_bad_images_and_reports(tmp_path, model_file):
    src = tmp_path / "mixed"
    src.mkdir()
    rng = np.random.default_rng(3)
    for i in range(2):
        Image.fromarray(rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)).save(src / f"ok{i}.png")
    (src / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (src / "zero.jpg").write_bytes(b"")
    (src / "notes.txt").write_text("not an image, ignored")
    out = tmp_path / "out"
    proc = planeseg("predict", src, "--out", out, "--model", model_file, "--no-progress", check=False)
    assert proc.returncode == 1
    assert "broken.png" in proc.stderr and "zero.jpg" in proc.stderr and "Traceback" not in proc.stderr
    for i in range(2):
        check_outputs(out, f"ok{i}", 60, 40)
    assert not (out / "broken.json").exists() and not (out / "zero.json").exists()
    assert "2 images" in proc.stdout and "2 failed" in proc.stdout


def test_predict_with_depth_fits_planes(tmp_path, model_file):
    from planesegnet.synth import generate_dataset

    data = generate_dataset(tmp_path / "rgbd", count=1, seed=5, width=160, height=120, progress=False)
    out = tmp_path / "out"
    planeseg("predict", data / "rgb", "--out", out, "--model", model_file, "--depth", data / "depth",
             "--intrinsics", data / "intrinsics.json", "--no-progress")
    record = json.loads((out / "000000.json").read_text())
    assert record["planes"]
    fitted = [p["plane"] for p in record["planes"] if p.get("plane") is not None]
    assert fitted, "no plane could be fitted at all"
    for n in fitted:
        assert abs(np.linalg.norm(n[:3]) - 1) < 1e-4 and n[3] >= 0
    # --depth without intrinsics next to it and without --intrinsics is a clear error
    bare = tmp_path / "bare"
    bare.mkdir()
    proc = planeseg("predict", data / "rgb", "--out", out, "--model", model_file, "--depth", bare, check=False)
    assert proc.returncode != 0 and "--intrinsics" in proc.stderr
