"""``planeseg stats``: Table I of a hand-made file through the CLI, its outputs, and bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from planesegnet.cli import main
from planesegnet.utils import rle

S = 50  # 50 x 50 frames: "large" means > 250 px


def _ann(image_id, x, y, w, h, **extra):
    m = np.zeros((S, S), dtype=bool)
    m[y:y + h, x:x + w] = True
    return {"image_id": image_id, "category_id": 1, "segmentation": rle.encode(m), "bbox": [x, y, w, h],
            "area": w * h, "iscrowd": 0, **extra}


@pytest.fixture
def annotations(tmp_path):
    # image 1: [0,0,20,20] (400 px, large) and [10,0,20,20] (large): IoU 200/600 = 1/3 -> 25-50 bin
    # image 2: [0,0,10,10] and [0,0,10,8] (80 px): IoU 0.8 -> >= 50 bin; [30,30,5,5] apart
    # image 3: one plane [0,0,5,5]; image 4: none
    anns = [_ann(1, 0, 0, 20, 20), _ann(1, 10, 0, 20, 20), _ann(2, 0, 0, 10, 10), _ann(2, 0, 0, 10, 8),
            _ann(2, 30, 30, 5, 5), _ann(3, 0, 0, 5, 5)]
    data = {"images": [{"id": i, "file_name": f"{i}.png", "width": S, "height": S} for i in range(1, 5)],
            "categories": [{"id": 1, "name": "plane"}],
            "annotations": [dict(a, id=k + 1) for k, a in enumerate(anns)]}
    path = tmp_path / "annotations.json"
    path.write_text(json.dumps(data))
    return path


def test_stats_json_on_a_hand_made_file(annotations, capsys, tmp_path):
    code = main(["stats", str(annotations), "--json", "--out", str(tmp_path / "st")])
    out, err = capsys.readouterr()
    assert code == 0, err
    stats = json.loads(out)
    assert stats["overlap_frames_pct"] == pytest.approx(50.0)  # frames 1 and 2 of 4
    assert stats["iou_25_50_pct"] == pytest.approx(50.0)  # 1 of 2 overlapping pairs
    assert stats["iou_ge_50_pct"] == pytest.approx(50.0)
    assert stats["large_pct"] == pytest.approx(100 * 2 / 6)
    assert stats["planes_per_image"] == pytest.approx(1.5)
    assert json.loads((tmp_path / "st" / "stats.json").read_text())["large_pct"] == stats["large_pct"]
    for name in ("instance_sizes.png", "pair_iou.png"):
        with Image.open(tmp_path / "st" / name) as im:
            assert im.format == "PNG" and im.size[0] > 300
    assert "wrote" in err


def test_stats_table_on_the_console(annotations, capsys):
    assert main(["stats", str(annotations)]) == 0
    out = capsys.readouterr().out
    assert "Overlap (%)" in out and "50.00" in out and "2 / 4 frames" in out and "IoU > 0" in out


def test_stats_sample(annotations, capsys):
    assert main(["stats", str(annotations), "--json", "--sample", "2", "--seed", "3"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["images"] == 2 and stats["sample"] == 2 and stats["seed"] == 3


@pytest.mark.parametrize("content, message", [
    ("", "not valid JSON"),
    ("[]", "not a COCO annotation file"),
    ('{"images": [{"id": 1, "width": 5, "height": 5}], "annotations": [{"image_id": 2, "bbox": [0,0,1,1]}]}',
     "image_id 2 is not in"),
])
def test_stats_bad_input_is_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    assert main(["stats", str(path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("planeseg stats: error: ") and message in err and len(err.strip().splitlines()) == 1


def test_stats_rejects_bad_options(annotations, capsys):
    assert main(["stats", str(annotations), "--large-fraction", "1.5"]) == 1
    assert "--large-fraction" in capsys.readouterr().err
