"""``planeseg label``: COCO output, label maps, shards, workers, bad frames, and --resume after a kill."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from planesegnet.cli import main
from planesegnet.utils.rle import decode

REPO = Path(__file__).resolve().parents[2]


def _make_dataset(root: Path, scene, pitch, count: int, size=(160, 120)):
    """A generic-layout RGB-D folder of analytic rooms (floor, wall, a box top) with mm depth."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    w, h = size
    for i in range(count):
        rng = np.random.default_rng(i)
        floor_n, floor_d, R = pitch([0, -1, 0], rng.uniform(1.1, 1.5), rng.uniform(20, 35))
        up, right, ahead = floor_n, R @ np.array([1.0, 0, 0]), R @ np.array([0, 0, 1.0])
        s = scene(w, h, 0.94 * w)
        s.plane(floor_n, floor_d - 0.4, center=-floor_d * floor_n + 1.8 * ahead + 0.4 * up,
                half_extents=(0.3, 0.25), axes=(right, ahead))
        s.plane(floor_n, floor_d).plane(R @ np.array([0, 0, -1.0]), rng.uniform(3.0, 3.6))
        depth, _, _ = s.render(noise_per_m=0.002, seed=i)
        Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(root / "depth" / f"f{i:03d}.png")
        Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8)).save(root / "rgb" / f"f{i:03d}.png")
    (root / "intrinsics.json").write_text(json.dumps({"fx": 0.94 * w, "fy": 0.94 * w, "cx": (w - 1) / 2,
                                                      "cy": (h - 1) / 2, "width": w, "height": h,
                                                      "depth_scale": 1000}))
    return root


def _done(frames: Path) -> list:
    """Finished frame records (a write in flight is a hidden temporary file, not counted)."""
    return sorted(f for f in frames.glob("*.json") if not f.name.startswith(".")) if frames.is_dir() else []


def _load(path):
    return json.loads(Path(path).read_text())


def test_label_writes_coco_and_label_maps(tmp_path, scene, pitch, capsys):
    data = _make_dataset(tmp_path / "data", scene, pitch, 3)
    out = tmp_path / "out"
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--quiet"]) == 0
    assert "annotations:" in capsys.readouterr().out
    coco = _load(out / "annotations.json")
    assert coco["categories"] == [{"id": 1, "name": "plane", "supercategory": "plane"}]
    assert [im["file_name"] for im in coco["images"]] == [f"../data/rgb/f{i:03d}.png" for i in range(3)]
    from pycocotools.coco import COCO

    api = COCO(str(out / "annotations.json"))
    for image in coco["images"]:
        labels = np.asarray(Image.open(out / "labels" / f"{image['frame']}.png"))
        assert labels.dtype == np.uint16
        anns = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
        assert len(anns) >= 3  # floor, wall and the box top
        for k, a in enumerate(anns, 1):  # label k is the k-th annotation of the image
            mask = decode(a["segmentation"])
            assert np.array_equal(mask, labels == k) and a["area"] == mask.sum()
            assert np.array_equal(api.annToMask(api.anns[a["id"]]).astype(bool), mask)
            n = np.array(a["plane"][:3])
            assert abs(np.linalg.norm(n) - 1) < 1e-4 and a["plane"][3] >= 0 and a["iscrowd"] == 0


def test_shards_assemble_to_the_same_annotations(tmp_path, scene, pitch, capsys):
    data = _make_dataset(tmp_path / "data", scene, pitch, 5)
    full, sharded = tmp_path / "full", tmp_path / "sharded"
    assert main(["label", "--rgbd", str(data), "--out", str(full), "--quiet"]) == 0
    assert main(["label", "--rgbd", str(data), "--out", str(sharded), "--shard", "1/2", "--quiet"]) == 0
    assert not (sharded / "annotations.json").exists()  # shard 0 is not done yet
    assert "not written yet" in capsys.readouterr().out
    assert main(["label", "--rgbd", str(data), "--out", str(sharded), "--shard", "0/2", "--quiet",
                 "--workers", "2"]) == 0
    shard1 = _load(sharded / "annotations.shard-1-of-2.json")
    assert [im["id"] for im in shard1["images"]] == [2, 4]
    # the last shard to finish writes the full file; it equals an unsharded run
    assert _load(sharded / "annotations.json") == _load(full / "annotations.json")
    # resume with other parameters is refused
    rc = main(["label", "--rgbd", str(data), "--out", str(full), "--resume", "--quiet",
               "--param", "pixel_distance_sigma=3.5"])
    assert rc == 1 and "other parameters" in capsys.readouterr().err


def test_bad_frame_is_reported_and_skipped(tmp_path, scene, pitch, capsys):
    data = _make_dataset(tmp_path / "data", scene, pitch, 3)
    (data / "depth" / "f001.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "f001" in err and "not a readable image" in err
    assert [im["frame"] for im in _load(out / "annotations.json")["images"]] == ["f000", "f002"]
    assert main(["label", "--rgbd", str(tmp_path / "missing"), "--out", str(out)]) == 1
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--shard", "2/2"]) == 1
    assert "need 0 <= i < n" in capsys.readouterr().err
    # never overwrite annotations it did not write (e.g. the ground truth of a planeseg synth folder)
    (data / "annotations.json").write_text("{}")
    assert main(["label", "--rgbd", str(data), "--out", str(data), "--quiet"]) == 1
    assert "not written by planeseg label" in capsys.readouterr().err
    assert (data / "annotations.json").read_text() == "{}"


def test_resume_after_kill_gives_the_same_annotations(tmp_path, scene, pitch):
    data = _make_dataset(tmp_path / "data", scene, pitch, 48)
    ref, out = tmp_path / "ref", tmp_path / "out"
    assert main(["label", "--rgbd", str(data), "--out", str(ref), "--quiet"]) == 0
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "planesegnet", "label", "--rgbd", str(data), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    frames = out / "frames"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if frames.is_dir() and len(_done(frames)) >= 3:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.005)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    done = _done(frames)
    assert 3 <= len(done) < 48 and not (out / "annotations.json").exists()
    for f in done:  # whatever was written is complete
        json.loads(f.read_text())
        Image.open(out / "labels" / f"{f.stem}.png").load()
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--resume", "--quiet"]) == 0
    assert _load(out / "annotations.json") == _load(ref / "annotations.json")


def test_crop_cuts_frames_labels_and_training_labels(tmp_path, scene, pitch, capsys):
    data = _make_dataset(tmp_path / "data", scene, pitch, 2)
    for p in sorted((data / "depth").glob("*.png")):  # a depth camera that does not see the colour border
        d = np.asarray(Image.open(p)).copy()
        d[:, :9] = 0
        d[:6] = 0
        d[:, -4:] = 0
        Image.fromarray(d).save(p)
    out, full = tmp_path / "out", tmp_path / "full"
    assert main(["label", "--rgbd", str(data), "--out", str(full), "--quiet"]) == 0
    assert main(["label", "--rgbd", str(data), "--out", str(out), "--crop", "auto", "--training-labels",
                 "--quiet"]) == 0
    assert "frames cut to x 9..155, y 6..119 (147x114 pixels)" in capsys.readouterr().out
    coco = _load(out / "annotations.json")
    for image in coco["images"]:
        assert image["crop"] == [9, 6, 156, 120] and (image["width"], image["height"]) == (147, 114)
        rgb = np.asarray(Image.open(out / image["file_name"]))  # the cut colour, lossless
        src = np.asarray(Image.open(data / "rgb" / f"{image['frame']}.png"))
        assert image["file_name"].endswith(".png") and np.array_equal(rgb, src[6:120, 9:156])
        labels = np.asarray(Image.open(out / "labels" / f"{image['frame']}.png"))
        full_labels = np.asarray(Image.open(full / "labels" / f"{image['frame']}.png"))
        assert labels.shape == (114, 147)
        # the same planes: the big ones' pixels agree with the uncut labelling's
        for k in range(1, int(labels.max()) + 1):
            if (labels == k).sum() > 500:
                inside = full_labels[6:120, 9:156][labels == k]
                assert np.bincount(inside).max() >= 0.97 * len(inside)
    train = _load(out / "training_labels.json")
    assert all(im["crop"] == [9, 6, 156, 120] and im["width"] == 147 for im in train["images"])
    # the cut frames have no depth-less border left, so (almost) nothing is ignored for lack of depth
    no_depth = [a for a in train["annotations"] if a.get("ignore") == "no_depth"]
    assert sum(a["area"] for a in no_depth) < 0.01 * 147 * 114 * len(train["images"])
    # resuming with another box would mix two framings in one folder
    capsys.readouterr()
    rc = main(["label", "--rgbd", str(data), "--out", str(out), "--crop", "0,0,100,100", "--resume", "--quiet"])
    assert rc == 1 and "other parameters" in capsys.readouterr().err
