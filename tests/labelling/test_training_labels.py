"""Training labels from labeller output: minimum plane area, fragments / no-depth / outline bands as iscrowd
ignore regions, hole filling, the time hold-out split, and the `planeseg label --training-labels` files."""
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planesegnet.cli import main
from planesegnet.errors import InputError
from planesegnet.labelling.training_labels import TrainingLabelRules, frame_training_labels, holdout_split
from planesegnet.utils.rle import decode


def _frame():
    """100 x 100 label map: plane 1 (a 40 x 40 square with two holes), fragment 2 (5 x 5), plane 3 on the left
    image edge; no depth in the right 5 columns and in the first hole."""
    labels = np.zeros((100, 100), np.uint16)
    labels[20:60, 30:70] = 1
    labels[30:34, 40:44] = 0   # hole A: 16 px, no depth -> filled
    labels[45:51, 50:56] = 0   # hole B: 36 px with depth (an object on the plane) -> stays a hole
    labels[80:85, 80:85] = 2   # fragment: 25 px < 1 % of 10,000
    labels[0:30, 0:10] = 3     # plane on the image edge: 300 px
    depth = np.ones((100, 100), bool)
    depth[:, 95:] = False
    depth[30:34, 40:44] = False
    return labels, depth


def test_planes_fragments_no_depth_and_holes():
    labels, depth = _frame()
    out = frame_training_labels(labels, depth, TrainingLabelRules(border_px=0))
    assert [k for k, _ in out.planes] == [0, 2]  # annotation indices of labels 1 and 3
    square = out.planes[0][1]
    assert square[30:34, 40:44].all()             # the depth-less hole is filled
    assert not square[45:51, 50:56].any()         # the hole with depth is not
    assert square.sum() == 1600 - 36
    assert set(out.ignore) == {"fragments", "no_depth"}
    assert out.ignore["fragments"].sum() == 25 and out.ignore["fragments"][80:85, 80:85].all()
    assert out.ignore["no_depth"].sum() == 5 * 100 and out.ignore["no_depth"][:, 95:].all()
    # nothing a plane covers is ignored here (no bands)
    for _, m in out.planes:
        assert not (m & (out.ignore["fragments"] | out.ignore["no_depth"])).any()
    dropped = frame_training_labels(labels, depth, TrainingLabelRules(border_px=0, fragments="drop",
                                                                      no_depth="background"))
    assert dropped.ignore == {} and len(dropped.planes) == 2
    # a lower minimum area keeps the fragment as a plane
    assert len(frame_training_labels(labels, depth, TrainingLabelRules(min_area=0.002)).planes) == 3


def test_outline_bands():
    labels, depth = _frame()
    out = frame_training_labels(labels, depth, TrainingLabelRules(border_px=2, fill_holes=False))
    band = out.ignore["border"]
    # two pixels on each side of the square's outside edge: rows 18..21 at column 50
    assert band[18:22, 50].all() and not band[17, 50] and not band[22, 50]
    # the plane on the image edge gets no band along the edge (column 0), but one along its inside edge
    assert not band[10, 0] and band[10, 8:12].all()
    # the band covers the hole outlines too (hole B's 6 x 6 is within 2 px of its edge everywhere but the centre)
    assert band[45:51, 50:56].sum() == 36 - 2 * 2
    # the masks keep their band pixels: boxes do not shrink
    assert out.planes[0][1][20, 30] and out.planes[0][1][59, 69]


def test_no_planes_and_rules_are_validated():
    empty = frame_training_labels(np.zeros((10, 10), np.uint16), None, TrainingLabelRules())
    assert empty.planes == [] and empty.ignore == {}
    with pytest.raises(InputError, match="--fragments"):
        TrainingLabelRules(fragments="keep").validate()
    with pytest.raises(InputError, match="--min-area"):
        TrainingLabelRules(min_area=1.5).validate()


def test_holdout_split_by_time():
    times = [float(t) for t in range(10)][::-1]  # any order: the split is by time
    train, hold = holdout_split(times, 0.2, 1.0)
    assert sorted(times[i] for i in hold) == [8.0, 9.0]
    assert sorted(times[i] for i in train) == [float(t) for t in range(8)]  # 7 is exactly 1 s before 8
    train, _ = holdout_split(times, 0.2, 1.5)
    assert max(times[i] for i in train) == 6.0
    with pytest.raises(InputError, match="no training frame"):
        holdout_split([0.0, 0.1], 0.5, 1.0)


def _tum_like(root: Path, n=6, grey=False):
    """A TUM-layout folder (fr1 camera by name): a wall at 2 m, a floor below, a 12 x 12 px box on the wall;
    colour noise, or with ``grey`` one flat grey."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    h, w = 120, 160
    rgb_lines, depth_lines = [], []
    for k in range(n):
        t = 100.0 + 0.5 * k
        v, u = np.mgrid[:h, :w]
        depth = np.full((h, w), 2.0)
        floor = v > 93
        depth[floor] = 0.5 * 130 / (v[floor] - 59.5)  # a floor 0.5 m below the camera, in front of the wall
        depth[40:52, 60:72] = 1.9                     # a small box front
        depth[:, -6:] = 0                              # the sensor's blind strip
        rng = np.random.default_rng(k)
        depth = depth + rng.normal(0, 0.002, depth.shape) * (depth > 0)
        Image.fromarray(np.round(depth * 5000).astype(np.uint16)).save(root / "depth" / f"{t:.6f}.png")
        rgb = np.full((h, w, 3), 128, np.uint8) if grey else rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        Image.fromarray(rgb).save(root / "rgb" / f"{t:.6f}.png")
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png\n")
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png\n")
    (root / "rgb.txt").write_text("".join(rgb_lines))
    (root / "depth.txt").write_text("".join(depth_lines))
    (root / "intrinsics.json").write_text(json.dumps({"fx": 130.0, "fy": 130.0, "cx": 79.5, "cy": 59.5,
                                                      "width": w, "height": h}))
    return root


def test_label_command_writes_training_label_files(tmp_path, capsys):
    data = _tum_like(tmp_path / "rec")
    out = tmp_path / "out"
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--format", "tum", "--quiet"]) == 0
    raw = json.loads((out / "annotations.json").read_text())
    # then only the training labels, from the finished labels (--resume skips every frame)
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--format", "tum", "--quiet", "--resume",
                 "--training-labels", "--min-area", "0.05", "--holdout", "0.33", "--holdout-gap", "0.5"]) == 0
    printed = capsys.readouterr().out
    assert "skipped 6 already done" in printed and "training_labels_train.json" in printed
    train = json.loads((out / "training_labels_train.json").read_text())
    hold = json.loads((out / "training_labels_holdout.json").read_text())
    hold_all = json.loads((out / "annotations_holdout.json").read_text())
    # 6 frames 0.5 s apart: the last ceil(0.33 * 6) = 2 held out; frames up to 0.5 s before the first of them train
    assert [im["timestamp"] for im in hold["images"]] == [102.0, 102.5]
    assert [im["timestamp"] for im in train["images"]] == [100.0, 100.5, 101.0, 101.5]
    assert hold_all["images"] == hold["images"]
    h, w = 120, 160
    for coco in (train, hold):
        planes = [a for a in coco["annotations"] if not a["iscrowd"]]
        crowds = [a for a in coco["annotations"] if a["iscrowd"]]
        assert planes and all(a["area"] >= 0.05 * h * w for a in planes)
        assert {a["ignore"] for a in crowds} <= {"fragments", "no_depth", "border"}
        assert "no_depth" in {a["ignore"] for a in crowds}  # the blind strip
        for a in coco["annotations"]:
            m = decode(a["segmentation"])
            assert m.sum() == a["area"] and m.shape == (h, w)
        assert len({a["id"] for a in coco["annotations"]}) == len(coco["annotations"])
    # the hold-out "all planes" file is the labeller's output for those frames, unfiltered
    ids = {im["id"] for im in hold["images"]}
    assert len(hold_all["annotations"]) == sum(a["image_id"] in ids for a in raw["annotations"])
    assert all(not a["iscrowd"] for a in hold_all["annotations"])
    # training and stats read the file: crowd regions are skipped by both
    from planesegnet.evaluation.statistics import load_statistics

    stats = load_statistics(out / "training_labels_train.json")
    assert stats.instances == sum(1 for a in train["annotations"] if not a["iscrowd"])


def test_label_command_grows_planes_into_the_blind_strip(tmp_path, capsys):
    data = _tum_like(tmp_path / "rec", n=2, grey=True)
    out = tmp_path / "out"
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--format", "tum", "--quiet"]) == 0

    def labels(*extra):
        assert main(["label", "--rgbd", str(data), "--out", str(out), "--format", "tum", "--quiet", "--resume",
                     "--training-labels", "--border-ignore", "0", *extra]) == 0
        coco = json.loads((out / "training_labels.json").read_text())
        planes = sum(a["area"] for a in coco["annotations"] if not a["iscrowd"])
        no_depth = sum(a["area"] for a in coco["annotations"] if a.get("ignore") == "no_depth")
        return coco["info"]["rules"], planes, no_depth

    rules_off, planes_off, no_depth_off = labels()
    rules_on, planes_on, no_depth_on = labels("--grow-no-depth", "10")
    assert rules_off["grow_no_depth"] == 0 and rules_on["grow_no_depth"] == 10
    # the 6-column blind strip beside the grey wall (and floor) is theirs now, and no longer ignored
    assert no_depth_off >= 2 * 6 * 100 and no_depth_on < no_depth_off / 4
    assert planes_on - planes_off == no_depth_off - no_depth_on
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--format", "tum", "--quiet", "--resume",
                 "--training-labels", "--grow-no-depth", "-2"]) != 0
    assert "--grow-no-depth must be a colour distance" in capsys.readouterr().err


def test_training_labels_need_labelled_frames(tmp_path):
    data = _tum_like(tmp_path / "rec", n=2)
    from planesegnet.data.rgbd import open_rgbd
    from planesegnet.labelling.training_labels import write_training_labels

    with pytest.raises(InputError, match="no labelled frame"):
        write_training_labels(tmp_path / "nothing", open_rgbd(data, "tum"), TrainingLabelRules(), progress=False)
