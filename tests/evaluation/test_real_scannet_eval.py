"""Evaluation on real ScanNet frames with PlaneNet's plane ground truth and real (holey) depth
(../shared/data/real/scannet_planenet_gt_ml3d; skipped where that folder is absent)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from planesegnet.cli import main
from planesegnet.evaluation.segmentation import segmentation_scores
from planesegnet.utils import rle

SAMPLES = ("2", "17", "41")  # 4, 2 and 6 planes (PROVENANCE.md)


def _bbox(m):
    ys, xs = np.nonzero(m)
    return [float(xs.min()), float(ys.min()), float(xs.max() + 1 - xs.min()), float(ys.max() + 1 - ys.min())]


@pytest.fixture(scope="module")
def scannet(real_data, tmp_path_factory):
    """annotations.json, depth/<stem>.png (mm) and label maps built from the three .npz samples."""
    folder = real_data / "scannet_planenet_gt_ml3d"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    out = tmp_path_factory.mktemp("scannet")
    (out / "depth").mkdir()
    images, anns, labels, depths = [], [], {}, {}
    for image_id, stem in enumerate(SAMPLES, start=1):
        with np.load(folder / f"{stem}.npz") as z:
            seg = z["segmentation"][..., 0].astype(np.int64)
            depth_m = z["depth"][..., 0]
        h, w = seg.shape
        label = np.where(seg == 20, 0, seg + 1).astype(np.uint16)  # PlaneNet: 20 = non-planar
        labels[image_id], depths[image_id] = label, depth_m
        images.append({"id": image_id, "file_name": f"{stem}.png", "width": w, "height": h})
        for k in range(1, int(label.max()) + 1):
            m = label == k
            if m.any():
                anns.append({"id": len(anns) + 1, "image_id": image_id, "category_id": 1,
                             "segmentation": rle.encode(m), "bbox": _bbox(m), "area": int(m.sum()), "iscrowd": 0})
        Image.fromarray(np.round(depth_m * 1000).astype(np.uint16)).save(out / "depth" / f"{stem}.png")
    (out / "annotations.json").write_text(json.dumps({"images": images, "annotations": anns,
                                                      "categories": [{"id": 1, "name": "plane"}]}))
    return out, labels, depths


def _results(labels, merge_first_two=False):
    records = []
    for image_id, label in labels.items():
        label = label.copy()
        if merge_first_two:
            label[label == 2] = 1
        for k in range(1, int(label.max()) + 1):
            m = label == k
            if m.any():
                records.append({"image_id": image_id, "category_id": 1, "segmentation": rle.encode(m),
                                "bbox": _bbox(m), "score": 1.0 - 0.01 * k})
    return records


def _run(out, records, capsys):
    path = out / "results.json"
    path.write_text(json.dumps(records))
    code = main(["eval", "--annotations", str(out / "annotations.json"), "--results", str(path),
                 "--depth", str(out / "depth"), "--depth-scale", "1000", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def test_ground_truth_as_prediction_is_perfect_on_real_frames(scannet, capsys):
    out, labels, _ = scannet
    report = _run(out, _results(labels), capsys)
    assert report["images"] == 3
    assert report["mask_AP50"] == pytest.approx(100.0) and report["box_AP"] == pytest.approx(100.0)
    for convention in ("valid_depth", "gt_planar"):
        assert report["VOI"][convention] == pytest.approx(0.0, abs=1e-9)
        assert report["RI"][convention] == pytest.approx(1.0) and report["SC"][convention] == pytest.approx(1.0)


def test_merged_planes_are_penalised_as_the_metrics_say(scannet, capsys):
    out, labels, depths = scannet
    report = _run(out, _results(labels, merge_first_two=True), capsys)
    # every image loses one of its planes to a merged prediction (which matches neither at IoU 0.5 unless one
    # of the two planes dominates), so AP drops and VOI rises in both conventions
    assert report["mask_AP50"] < 100.0
    # recompute the valid-depth numbers directly from the arrays: the CLI must agree
    expected = []
    for image_id, label in labels.items():
        merged = label.copy()
        merged[merged == 2] = 1
        expected.append(segmentation_scores(label, merged, valid_mask=depths[image_id] > 1e-4))
    assert report["VOI"]["valid_depth"] == pytest.approx(np.mean([s.voi for s in expected]))
    assert report["RI"]["valid_depth"] == pytest.approx(np.mean([s.ri for s in expected]))
    assert report["SC"]["valid_depth"] == pytest.approx(np.mean([s.sc for s in expected]))
    assert report["VOI"]["valid_depth"] > 0 and report["VOI"]["gt_planar"] > 0


def test_real_depth_has_holes_so_the_conventions_count_different_pixels(scannet, capsys, tmp_path):
    out, labels, depths = scannet
    path = out / "results.json"
    path.write_text(json.dumps(_results(labels, merge_first_two=True)))
    assert main(["eval", "--annotations", str(out / "annotations.json"), "--results", str(path), "--depth",
                 str(out / "depth"), "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    header, *rows = (tmp_path / "per_image.csv").read_text().splitlines()
    columns = header.split(",")
    for row, (image_id, label) in zip(rows, labels.items()):
        values = dict(zip(columns, row.split(",")))
        assert int(values["pixels_valid_depth"]) == int((depths[image_id] > 1e-4).sum())
        assert int(values["pixels_gt_planar"]) == int((label > 0).sum())
        assert int(values["gt_planes"]) == len(np.unique(label[label > 0]))
    assert any((d <= 1e-4).any() for d in depths.values())  # the frames do have depth holes


def test_stats_on_real_frames(scannet, capsys):
    out, labels, _ = scannet
    assert main(["stats", str(out / "annotations.json"), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["planes_per_image"] == pytest.approx(sum(len(np.unique(l[l > 0])) for l in labels.values()) / 3)
    assert 0 <= stats["overlap_frames_pct"] <= 100 and stats["instances"] >= 10
