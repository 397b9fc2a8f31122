"""``planeseg eval`` end to end: results files, a model (test double and, once it exists, the real one), outputs,
and bad input that must end in one clear line instead of a traceback."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planesegnet.cli import main
from planesegnet.structures import Planes
from planesegnet.utils import rle

H, W = 40, 60


def _rect(y0, y1, x0, x1, h=H, w=W):
    m = np.zeros((h, w), dtype=bool)
    m[y0:y1, x0:x1] = True
    return m


def _bbox(m):
    ys, xs = np.nonzero(m)
    return [float(xs.min()), float(ys.min()), float(xs.max() + 1 - xs.min()), float(ys.max() + 1 - ys.min())]


def _result(image_id, m, score):
    return {"image_id": image_id, "category_id": 1, "segmentation": rle.encode(m), "bbox": _bbox(m), "score": score}


GT_MASKS = {1: [_rect(0, 20, 0, 30), _rect(0, 20, 30, 60), _rect(25, 40, 10, 50)],
            2: [_rect(0, 40, 0, 20), _rect(10, 30, 25, 55)]}


@pytest.fixture
def data(tmp_path):
    """annotations.json + rgb/NNN.png + depth/NNN.png (uint16, all valid) + intrinsics.json in tmp_path."""
    anns = []
    for image_id, masks in GT_MASKS.items():
        for m in masks:
            anns.append({"id": len(anns) + 1, "image_id": image_id, "category_id": 1,
                         "segmentation": rle.encode(m), "bbox": _bbox(m), "area": int(m.sum()), "iscrowd": 0})
    ann = {"images": [{"id": i, "file_name": f"rgb/{i:03d}.png", "width": W, "height": H} for i in GT_MASKS],
           "categories": [{"id": 1, "name": "plane"}], "annotations": anns}
    (tmp_path / "annotations.json").write_text(json.dumps(ann))
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    for i in GT_MASKS:
        Image.fromarray(np.full((H, W, 3), i, np.uint8)).save(tmp_path / "rgb" / f"{i:03d}.png")
        Image.fromarray(np.full((H, W), 2000, np.uint16)).save(tmp_path / "depth" / f"{i:03d}.png")
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 30, "cy": 20, "width": W,
                                                          "height": H, "depth_scale": 5000}))
    return tmp_path


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


def _eval(argv, capsys):
    code = main(["eval", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_results_file_mixed_case_json_and_outputs(data, capsys):
    # image 1: A twice (.9, .8: the second is a duplicate), B (.7), a miss (.6); image 2: nothing.
    # 5 GT; detections TP, FP, TP, FP: precision/recall (1, 1/5) (1/2, 1/5) (2/3, 2/5) (1/2, 2/5)
    # 101-point AP = (21·1 + 20·2/3) / 101 = (21 + 40/3) / 101 (recall points 0..0.20 at 1, 0.21..0.40 at 2/3)
    a, b, _ = GT_MASKS[1]
    results = _write(data / "results.json", [_result(1, a, 0.9), _result(1, a, 0.8), _result(1, b, 0.7),
                                             _result(1, _rect(20, 25, 0, 60), 0.6)])
    code, out, err = _eval(["--annotations", data / "annotations.json", "--results", results,
                            "--depth", data / "depth", "--out", data / "eval", "--json"], capsys)
    assert code == 0, err
    report = json.loads(out)
    expected = 100 * (21 + 40 / 3) / 101
    assert report["mask_AP50"] == pytest.approx(expected) and report["box_AP50"] == pytest.approx(expected)
    assert report["box_AP"] == pytest.approx(expected) and report["mask_AP"] == pytest.approx(expected)
    assert set(report["VOI"]) == {"valid_depth", "gt_planar"} == set(report["RI"]) == set(report["SC"])
    assert report["images"] == 2 and report["fps"] is None and report["depth_scale"] == 5000.0
    assert report["ap_units"] == "percent"
    assert json.loads((data / "eval" / "report.json").read_text())["mask_AP50"] == pytest.approx(expected)
    rows = (data / "eval" / "per_image.csv").read_text().splitlines()
    assert len(rows) == 3 and "VOI_valid_depth" in rows[0] and "mask_matched50" in rows[0]
    with Image.open(data / "eval" / "pr_curve.png") as im:
        assert im.format == "PNG"
    assert not (data / "eval" / "results.json").exists()  # only written for a model run
    assert "wrote" in err and "pycocotools" not in out and "Accumulating" not in out


def test_console_table_names_the_conventions(data, capsys):
    results = _write(data / "results.json", [_result(i, m, 0.9) for i in GT_MASKS for m in GT_MASKS[i]])
    code, out, _ = _eval(["--annotations", data / "annotations.json", "--results", results], capsys)
    assert code == 0
    assert "all_pixels" in out and "gt_planar" in out and "PlaneRCNN" in out and "PlaneTR" in out
    assert "100.00" in out and "n/a (scored from a results file)" in out


def test_empty_results_list_scores_zero_with_a_warning(data, capsys):
    results = _write(data / "results.json", [])
    code, out, err = _eval(["--annotations", data / "annotations.json", "--results", results, "--json"], capsys)
    assert code == 0
    report = json.loads(out)
    assert report["box_AP50"] == 0.0 and report["mask_AP"] == 0.0
    assert "warning: there are no predictions at all" in err


@pytest.mark.parametrize("case, message", [
    ("unknown_ids", "2 results refer to image ids that are not in"),
    ("wrong_size", "mask is 120x80 (WxH) but the image is 60x40"),
    ("nan_score", "score is nan (not a finite number)"),
    ("zero_bytes", "not valid JSON"),
    ("not_a_list", "a COCO results file is a JSON list"),
])
def test_bad_results_files_end_in_one_clear_line(data, capsys, case, message):
    path = data / "results.json"
    good = _result(1, GT_MASKS[1][0], 0.9)
    if case == "unknown_ids":
        _write(path, [good, dict(good, image_id=41), dict(good, image_id=42)])
    elif case == "wrong_size":
        _write(path, [_result(1, _rect(0, 5, 0, 5, h=2 * H, w=2 * W), 0.9)])
    elif case == "nan_score":
        _write(path, [good, dict(good, score=float("nan"))])
    elif case == "zero_bytes":
        path.write_bytes(b"")
    else:
        _write(path, {"annotations": []})
    code, out, err = _eval(["--annotations", data / "annotations.json", "--results", path], capsys)
    assert code == 1 and out == ""
    assert err.startswith("planeseg eval: error: ") and message in err and len(err.strip().splitlines()) == 1


def test_mismatched_files_and_missing_inputs_are_clear_errors(data, capsys):
    results = _write(data / "results.json", [])
    (data / "empty").mkdir()
    elsewhere = data / "empty" / "copy.json"
    elsewhere.write_bytes((data / "annotations.json").read_bytes())
    cases = [
        (["--annotations", data / "nope.json", "--results", results], "nope.json: no such file"),
        (["--annotations", data / "annotations.json", "--results", results, "--depth", data / "empty"],
         "2 depth file(s) are missing"),
        (["--annotations", data / "annotations.json", "--results", results, "--depth", data / "rgb"],
         "depth must be a single-channel 16-bit image"),
        # the default image root is the annotation file's folder; a copy elsewhere does not find the images
        (["--annotations", elsewhere], "relative to the folder of"),
        (["--annotations", data / "annotations.json", "--images", data / "missing"], "not a folder"),
        (["--annotations", data / "annotations.json", "--results", results, "--limit", "0"], "--limit must be"),
        (["--annotations", data / "annotations.json", "--results", results, "--seg-score-threshold", "nan"],
         "must be in [0, 1]"),
        (["--annotations", data / "annotations.json", "--results", results, "--nms", "fast"], "--nms and --rescore apply"),
    ]
    for argv, message in cases:
        code, _, err = _eval(argv, capsys)
        assert code == 1 and message in err, (argv, err)


def test_subprocess_prints_no_traceback(data):
    path = _write(data / "results.json", [dict(_result(1, GT_MASKS[1][0], 0.9), image_id=99)])
    proc = subprocess.run([sys.executable, "-m", "planesegnet", "eval", "--annotations",
                           str(data / "annotations.json"), "--results", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "image ids that are not in" in proc.stderr


class _OracleModel:
    """Test double with PlaneSegNet's predict signature: returns the ground truth plus a low-score blob."""

    score_threshold = 0.3

    def __init__(self):
        self.calls = []

    def predict(self, rgb, *, score_threshold=None):
        self.calls.append(score_threshold)
        masks = GT_MASKS[int(rgb[0, 0, 0])] + [_rect(20, 25, 0, 60)]
        return Planes.from_masks(np.stack(masks), scores=np.r_[[0.9] * (len(masks) - 1), 0.1])


def test_model_path_with_a_test_double(data, capsys, monkeypatch):
    import planesegnet.commands.eval as eval_command

    model = _OracleModel()
    monkeypatch.setattr(eval_command, "_load_model", lambda path, device, runtime: model)
    # no --images: file_name entries are relative to the annotation file's folder by default
    code, out, err = _eval(["--annotations", data / "annotations.json", "--out", data / "m", "--json"], capsys)
    assert code == 0, err
    report = json.loads(out)
    assert model.calls == [0.0, 0.0]
    assert report["mask_AP50"] == pytest.approx(100.0) and report["fps"] > 0
    assert report["seg_score_threshold"] == 0.3 and report["SC"]["all_pixels"] == pytest.approx(1.0)
    assert report["model"] == "bundled"
    saved = json.loads((data / "m" / "results.json").read_text())
    assert len(saved) == 7 and isinstance(saved[0]["segmentation"]["counts"], str)
    # the saved candidates score the same through the results path
    code, out, _ = _eval(["--annotations", data / "annotations.json", "--results", data / "m" / "results.json",
                          "--seg-score-threshold", "0.3", "--json"], capsys)
    again = json.loads(out)
    assert again["mask_AP"] == pytest.approx(report["mask_AP"]) and again["SC"] == report["SC"]


def test_model_path_skips_unreadable_images_and_exits_1(data, capsys, monkeypatch):
    import planesegnet.commands.eval as eval_command

    monkeypatch.setattr(eval_command, "_load_model", lambda path, device, runtime: _OracleModel())
    (data / "rgb" / "002.png").write_bytes(b"garbage")
    code, out, err = _eval(["--annotations", data / "annotations.json", "--images", data, "--json"], capsys)
    assert code == 1
    report = json.loads(out)
    assert report["images"] == 1 and report["failed_images"][0]["image_id"] == 2
    assert "skipped image 2" in err


def test_real_model_end_to_end(data, capsys):
    planesegnet = pytest.importorskip("planesegnet")
    if not hasattr(planesegnet, "PlaneSegNet"):
        pytest.skip("planesegnet.PlaneSegNet is not importable yet")
    code, out, err = _eval(["--annotations", data / "annotations.json", "--images", data, "--depth",
                            data / "depth", "--json"], capsys)
    assert code == 0, err
    report = json.loads(out)
    assert report["images"] == 2 and report["fps"] > 0
    for key in ("box_AP50", "mask_AP50", "box_AP", "mask_AP"):
        assert report[key] is not None and 0.0 <= report[key] <= 100.0
    assert set(report["VOI"]) == {"valid_depth", "gt_planar"}
