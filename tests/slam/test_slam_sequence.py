"""End to end on the synthetic sequence: accuracy, map-consistent ids, damaged frames, a bad folder."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from planesegnet.cli import main


def _labels(folder, name):
    return np.asarray(Image.open(folder / "labels" / f"{name}.png")).astype(np.int64)


def test_synthetic_sequence_is_consistent(sequence):
    """Ground truth of the sequence: each labelled pixel's depth lies on its world plane seen from its pose."""
    from planesegnet.data.rgbd import open_rgbd

    reader = open_rgbd(sequence)
    assert reader.format == "tum" and len(reader) == 60
    planes = {p["id"]: np.array(p["plane"]) for p in json.loads((sequence / "planes.json").read_text())}
    for i in (0, 59):
        f = reader[i]
        assert f.pose is not None
        lab = _labels(sequence, f.name)
        k = f.intrinsics
        ys, xs = np.nonzero((lab > 0) & (f.depth > 0))
        z = f.depth[ys, xs]
        X = np.stack([(xs - k.cx) / k.fx * z, (ys - k.cy) / k.fy * z, z], 1) @ f.pose[:3, :3].T + f.pose[:3, 3]
        P = np.array([planes[g] for g in lab[ys, xs]])
        r = np.abs(np.sum(P[:, :3] * X, 1) + P[:, 3])
        # the simulated sensor's noise is ~1 cm at 3 m (1.5 mm z^2) plus 1/8-px disparity steps: the median
        # point-to-plane distance must be well below 2 cm; a wrong pose or id gives decimetres
        assert np.median(r) < 0.02


def test_slam_labeller_accuracy_and_outputs(sequence, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["slam", str(sequence), "--out", str(out), "--planes", "labeller", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 60 and report["frames_tracked"] == 60 and report["gaps"] == []
    # ICP on exact-geometry synthetic depth tracks to ~1 mm; the issue asks for < 1 cm
    assert report["ate_rmse_m"] < 0.01
    lines = [l for l in (out / "trajectory.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(lines) == 60 and all(len(l.split()) == 8 for l in lines)
    planes = json.loads((out / "planes.json").read_text())
    assert planes and {"id", "plane", "observations", "extent"} <= set(planes[0])
    assert len(list((out / "labels").glob("*.png"))) == 60
    assert (out / "map.ply").read_bytes().startswith(b"ply\n")
    assert (out / "trajectory.png").is_file() and (out / "map.png").is_file()
    assert json.loads((out / "report.json").read_text())["ate_rmse_m"] == report["ate_rmse_m"]


class GroundTruthMasks:
    """A plane source from the sequence's own plane masks (planes fitted to the noisy depth): isolates association
    and mapping from the segmenter, whose merges and splits are not the map's to fix."""

    name = "gt-masks"

    def __init__(self, folder):
        from planesegnet.slam.planes import PlaneParams

        self.folder = folder
        self.params = PlaneParams()
        self.rng = np.random.default_rng(0)

    def __call__(self, frame):
        from planesegnet.labelling import fit_mask_planes
        from planesegnet.slam.planes import observations_from_masks

        lab = _labels(self.folder, frame.name)
        ids = [g for g in np.unique(lab) if g]
        masks = np.stack([lab == g for g in ids]) if ids else np.zeros((0, *lab.shape), bool)
        planes = fit_mask_planes(masks, frame.depth, frame.intrinsics).astype(np.float64)
        return observations_from_masks(masks, planes, frame.depth, frame.intrinsics, frame.rgb, self.params,
                                       self.rng)


def test_map_ids_match_ground_truth_one_to_one(sequence):
    from planesegnet.data.rgbd import open_rgbd
    from planesegnet.slam import PlanarSLAM

    reader = open_rgbd(sequence)
    source = GroundTruthMasks(sequence)
    slam = PlanarSLAM(source)
    votes: dict[int, dict[int, int]] = {}
    frames_seen: dict[int, int] = {}
    min_px = source.params.min_area_fraction * 320 * 240  # what the source observes at all
    for i in range(len(reader)):
        f = reader[i]
        res = slam.register_frame(f, i)
        gt = _labels(sequence, f.name)
        for g in np.unique(gt):
            sel = gt == g
            if g == 0 or sel.sum() < min_px:
                continue
            frames_seen[g] = frames_seen.get(g, 0) + 1
            ids, counts = np.unique(res.labels[sel], return_counts=True)
            for m, c in zip(ids, counts):
                votes.setdefault(int(g), {})[int(m)] = votes.setdefault(int(g), {}).get(int(m), 0) + int(c)
    often = [g for g, n in frames_seen.items() if n >= 10]
    assert len(often) >= 8  # the scene shows many planes; fewer means the fixture is not the scene tested
    owner = {}
    for g in often:
        mapped = {m: c for m, c in votes[g].items() if m}
        m, c = max(mapped.items(), key=lambda mc: mc[1])
        # one map plane carries (almost) all of this plane's labelled pixels: >= 95 %, the rest being where a
        # frame's first sighting of a far part has no map points yet
        assert c >= 0.95 * sum(mapped.values()), (g, mapped)
        assert m not in owner, f"ground-truth planes {owner.get(m)} and {g} share map plane {m}"
        owner[m] = g


def test_damaged_frames_are_gaps(sequence, tmp_path, capsys):
    """A black frame, a frame without depth and a repeated frame in a 20-frame cut of the sequence."""
    seq = tmp_path / "damaged"
    shutil.copytree(sequence, seq, ignore=shutil.ignore_patterns("labels"))
    rgb_rows = [l.split() for l in (seq / "rgb.txt").read_text().splitlines() if not l.startswith("#")][:20]
    depth_rows = [l.split() for l in (seq / "depth.txt").read_text().splitlines() if not l.startswith("#")][:20]
    black = np.zeros_like(np.asarray(Image.open(seq / rgb_rows[8][1])))
    Image.fromarray(black).save(seq / rgb_rows[8][1])
    Image.fromarray(np.zeros((240, 320), np.uint16)).save(seq / depth_rows[12][1])
    rgb_rows[15][1], depth_rows[15][1] = rgb_rows[14][1], depth_rows[14][1]  # frame 14 again, at 15's time
    (seq / "rgb.txt").write_text("\n".join(" ".join(r) for r in rgb_rows) + "\n")
    (seq / "depth.txt").write_text("\n".join(" ".join(r) for r in depth_rows) + "\n")
    out = tmp_path / "out"
    assert main(["slam", str(seq), "--out", str(out), "--planes", "none", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 20 and report["frames_tracked"] == 18
    stamps = [l.split()[0] for l in (out / "trajectory.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(stamps) == 18 and rgb_rows[8][0] not in stamps and rgb_rows[12][0] not in stamps
    assert rgb_rows[15][0] in stamps
    reasons = {g["first"]: g["reason"] for g in report["gaps"]}
    assert len(reasons) == 2 and set(reasons.values()) == {"no image", "no depth"}
    # the repeated frame is where frame 14 was: its pose equals frame 14's (same images), to tracking noise
    rows = {l.split()[0]: np.array(l.split()[1:4], float) for l in (out / "trajectory.txt").read_text().splitlines()
            if not l.startswith("#")}
    assert np.linalg.norm(rows[rgb_rows[15][0]] - rows[rgb_rows[14][0]]) < 0.005


@pytest.mark.parametrize("args", [["slam", "/nonexistent/sequence"], ["slam", "{tmp}"]])
def test_bad_sequence_folder_is_one_line_error(args, tmp_path, capsys):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args] + ["--out", str(tmp_path / "out")]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("planeseg slam: error:") and args[1] in err
