"""`planeseg export` and `planeseg predict --runtime onnx` in subprocesses."""
import json
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from PIL import Image

from planesegnet import PlaneSegNet
from planesegnet.cli import main
from planesegnet.engine.export import read_onnx_metadata
from planesegnet.engine.onnx_runtime import OnnxPlaneSegNet
from conftest import save_tiny_model, planeseg
from plane_pairs import pair_planes

# numerically sensitive: torch vs onnxruntime through the commands; `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric

# rescore=none: the runtimes are compared on what the network computes; re-scoring re-ranks the planes after the
# 100-detection cap, so near the cap a plane can be kept by one run only (pair_planes models the cap by class
# score); re-scoring in both runtimes is tested in tests/model/test_maskiou.py
TINY = ["model.backbone.pretrained=null", "model.input.width=160", "model.input.height=120",
        "model.post.conf_threshold=0.0", "model.post.score_threshold=0.0", "model.post.rescore=none"]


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
    # near-tied scores may swap order and the 100-plane cap may keep a different last one (plane_pairs.py): pair
    # by box; 0.5 px and 1e-4 in score are ~100x the float32 differences of two runtimes
    pairs, missing_a, missing_b = pair_planes(a, b, threshold=0.0, cap=torch_model.cfg.post.max_detections,
                                              score_tol=1e-4, box_px=0.5)
    assert len(pairs) > 0 and not missing_a and not missing_b, (len(pairs), missing_a, missing_b)
    assert all(abs(float(a.scores[i]) - float(b.scores[j])) < 1e-4 for i, j, _ in pairs)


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
    torch_model = PlaneSegNet.from_pretrained(model_file)
    ref = torch_model.predict(rgb)  # the torch runtime, in this process
    assert (got["width"], got["height"]) == (130, 90)
    boxes = torch.tensor([p["bbox"] for p in got["planes"]]).reshape(-1, 4)
    boxes[:, 2:] += boxes[:, :2]  # COCO xywh -> xyxy
    onnx_planes = SimpleNamespace(boxes=boxes, scores=torch.tensor([p["score"] for p in got["planes"]]))
    # pair by box, allowing near-tied planes at the 100-plane cap to differ (plane_pairs.py); 0.5 px, 1e-4 in score
    # and 1 % of the area are far above two runtimes' float32 differences (~1e-6)
    pairs, missing_ref, missing_got = pair_planes(ref, onnx_planes, threshold=0.0,
                                                  cap=torch_model.cfg.post.max_detections, score_tol=1e-4,
                                                  box_px=0.5)
    assert len(pairs) > 0 and not missing_ref and not missing_got, (len(pairs), missing_ref, missing_got)
    for i, j, _ in pairs:
        p = got["planes"][j]
        assert abs(p["score"] - float(ref.scores[i])) < 1e-4
        assert abs(p["area"] - int(ref.masks[i].sum())) <= max(1, 0.01 * p["area"])
    for name in ("room_labels.png", "room_overlay.jpg", "results.json"):
        assert (tmp_path / "o" / name).is_file()
