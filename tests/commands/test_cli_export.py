"""`planeseg export` and `planeseg predict --runtime onnx` in subprocesses."""
import json
import sys

import numpy as np
import pytest
import torch
from PIL import Image

from planesegnet import PlaneSegNet
from planesegnet.cli import main
from planesegnet.engine.export import read_onnx_metadata
from planesegnet.engine.onnx_runtime import OnnxPlaneSegNet
from conftest import save_tiny_model, planeseg

TINY = ["model.backbone.pretrained=null", "model.input.width=160", "model.input.height=120",
        "model.post.conf_threshold=0.0", "model.post.score_threshold=0.0"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return save_tiny_model(tmp_path_factory, TINY)


def test_export_at_a_size_and_load_the_file(tmp_path, model_file, capsys):
    out = tmp_path / "m.onnx"
    # in-process through the console entry point (the subprocess route is tested with predict below)
    assert main(["export", "--model", str(model_file), "--out", str(out), "--size", "128x96"]) == 0
    stdout = capsys.readouterr().out
    assert out.is_file() and not (tmp_path / "m.onnx.data").exists()
    assert "128x96" in stdout and "onnxruntime vs torch" in stdout
    worst = float(stdout.rsplit("worst relative ", 1)[1].split(")")[0])
    assert worst < 1e-4
    cfg, gflop, meta = read_onnx_metadata(out)
    assert (cfg.input.width, cfg.input.height) == (128, 96) and gflop > 0
    assert meta["source"] == str(model_file)
    # the file alone is a model, and it predicts what the torch model at that size predicts
    onnx_model = OnnxPlaneSegNet.from_file(out)
    torch_model = PlaneSegNet.from_pretrained(model_file, overrides=["model.input.width=128",
                                                                     "model.input.height=96"])
    rgb = np.random.default_rng(5).integers(0, 255, (90, 140, 3), dtype=np.uint8)
    a, b = torch_model.predict(rgb), onnx_model.predict(rgb)
    assert len(a) == len(b) > 0
    assert torch.allclose(a.boxes, b.boxes, atol=0.5)


def test_export_argument_errors_are_one_line(tmp_path, model_file, capsys):
    cases = [
        (["--out", tmp_path / "m.txt"], "m.txt"),
        (["--out", tmp_path / "m.onnx", "--int8"], "--calibration"),
        (["--out", tmp_path / "m.onnx", "--int8", "--calibration", tmp_path / "nothing"], "nothing"),
        (["--out", tmp_path / "m.onnx", "--size", "10x10"], "10x10"),
        (["--out", tmp_path / "m.onnx", "--opset", "13"], "opset"),
    ]
    for args, needle in cases:
        # in-process: the same entry point as the console command, without an interpreter start per case
        status = main(["export", "--model", str(model_file), *map(str, args)])
        err = capsys.readouterr().err.strip().splitlines()
        assert status != 0 and len(err) == 1 and needle in err[0], (args, err)
    assert not (tmp_path / "m.onnx").exists()


def test_predict_runtime_onnx_matches_torch(tmp_path, model_file):
    img = tmp_path / "room.png"
    rgb = np.random.default_rng(0).integers(0, 255, (90, 130, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(img)
    proc = planeseg("predict", img, "--out", tmp_path / "o", "--model", model_file, "--runtime", "onnx",
                    "--no-progress")
    assert "1 images" in proc.stdout
    got = json.loads((tmp_path / "o" / "room.json").read_text())
    ref = PlaneSegNet.from_pretrained(model_file).predict(rgb)  # the torch runtime, in this process
    assert (got["width"], got["height"]) == (130, 90)
    assert len(got["planes"]) == len(ref) > 0
    ref_boxes = ref.boxes.clone()
    ref_boxes[:, 2:] -= ref_boxes[:, :2]  # xyxy -> COCO xywh
    for p in got["planes"]:
        nearest = int((ref_boxes - torch.tensor(p["bbox"])).abs().max(dim=1).values.argmin())
        assert np.allclose(p["bbox"], ref_boxes[nearest].tolist(), atol=0.5)
        assert abs(p["score"] - float(ref.scores[nearest])) < 1e-4
        assert abs(p["area"] - int(ref.masks[nearest].sum())) <= max(1, 0.01 * p["area"])
    for name in ("room_labels.png", "room_overlay.jpg", "results.json"):
        assert (tmp_path / "o" / name).is_file()
