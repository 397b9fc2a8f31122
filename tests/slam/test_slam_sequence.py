"""End to end on the synthetic sequence: accuracy, map-consistent ids, damaged frames, a bad folder."""
from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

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


@pytest.fixture(scope="module")
def labeller_run(sequence, tmp_path_factory):
    """One `planeseg slam --planes labeller --json` run of the synthetic sequence: (out folder, printed report)."""
    out = tmp_path_factory.mktemp("slam_labeller") / "out"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["slam", str(sequence), "--out", str(out), "--planes", "labeller", "--json"]) == 0
    return out, json.loads(printed.getvalue().strip().splitlines()[-1])


def test_slam_labeller_accuracy_and_outputs(labeller_run):
    out, report = labeller_run
    assert report["frames"] == 60 and report["frames_tracked"] == 60 and report["gaps"] == []
    # ICP on exact-geometry synthetic depth tracks to ~1 mm; the issue asks for < 1 cm
    assert report["ate_rmse_m"] < 0.01
    assert set(report["timing_s"]) == {"read", "planes", "features", "slam", "write", "wait"}
    assert report["fps_slam"] > 0 and report["timing_s"]["planes"] > 0
    lines = [l for l in (out / "trajectory.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(lines) == 60 and all(len(l.split()) == 8 for l in lines)
    planes = json.loads((out / "planes.json").read_text())
    assert planes and {"id", "plane", "observations", "extent"} <= set(planes[0])
    assert len(list((out / "labels").glob("*.png"))) == 60
    assert (out / "map.ply").read_bytes().startswith(b"ply\n")
    assert (out / "trajectory.png").is_file() and (out / "map.png").is_file()
    assert json.loads((out / "report.json").read_text())["ate_rmse_m"] == report["ate_rmse_m"]


def test_map_ids_match_ground_truth_one_to_one(sequence, labeller_run):
    """Labeller planes (NDT-RANSAC on the synthetic depth), map ids from the same run: every ground-truth plane
    observed in >= 10 frames is carried by one map plane, and no two ground-truth planes share one.

    Ground-truth surfaces with identical plane parameters (an armchair's base and arm fronts) are one physical
    plane here: no depth cue separates them, so the labeller cannot. A plane counts as observed in a frame when
    it covers >= 1 % of the image and the run labelled at least half of its pixels (the labeller misses thin or
    far planes; their absence is the segmenter's, not the map's)."""
    out, _ = labeller_run
    planes = {p["id"]: tuple(np.round(p["plane"], 6)) for p in json.loads((sequence / "planes.json").read_text())}
    map_planes = {p["id"]: np.array(p["plane"]) for p in json.loads((out / "planes.json").read_text())}
    physical = {}
    canonical = np.zeros(max(planes) + 1, np.int64)
    for g, plane in planes.items():
        canonical[g] = physical.setdefault(plane, g)
    names = [l.split()[1].split("/")[-1][:-4] for l in (sequence / "rgb.txt").read_text().splitlines()
             if not l.startswith("#")]
    votes: dict[int, dict[int, int]] = {}
    frames_seen: dict[int, int] = {}
    min_px = 0.01 * 320 * 240
    for name in names:
        gt = canonical[_labels(sequence, name)]
        est = _labels(out, name)
        assert set(np.unique(est)) - {0} <= set(map_planes), "a label names a map plane planes.json lacks"
        for g in np.unique(gt):
            sel = gt == g
            if g == 0 or sel.sum() < min_px or (est[sel] > 0).mean() < 0.5:
                continue
            frames_seen[g] = frames_seen.get(g, 0) + 1
            ids, counts = np.unique(est[sel], return_counts=True)
            for m, c in zip(ids, counts):
                if m:
                    votes.setdefault(int(g), {})[int(m)] = votes.setdefault(int(g), {}).get(int(m), 0) + int(c)
    often = [g for g, n in frames_seen.items() if n >= 10]
    assert len(often) >= 8  # the scene shows many planes; fewer means the fixture is not the scene tested
    owner = {}
    for g in often:
        total = sum(votes[g].values())
        m, c = max(votes[g].items(), key=lambda mc: mc[1])
        # one map plane carries most of this plane's labelled pixels; the rest are labeller masks that bridge
        # two neighbouring surfaces (a plane fitted between two walls 13 degrees apart, its own map plane) and
        # border pixels. Ids that drift (a plane re-found as a new map plane) spread a plane over several ids
        assert c > 0.5 * total, (g, votes[g])
        assert m not in owner, f"ground-truth planes {owner.get(m)} and {g} share map plane {m}"
        owner[m] = g
        # and no second map plane is the same surface: a map plane labelling >= 1 % of this plane's pixels with
        # the dominant one's parameters (within 3 degrees and 3 cm: the labeller's fits of one surface scatter
        # by ~1 degree and < 2 cm on the far wall; the bridging planes are 7 degrees off) is a split that was
        # not merged, e.g. the back wall, seen in two pieces behind an armchair in frame 0
        n, d = map_planes[m][:3], map_planes[m][3]
        for k, ck in votes[g].items():
            cos = n @ map_planes[k][:3]
            same = np.degrees(np.arccos(min(1.0, abs(cos)))) < 3 and abs(d - np.sign(cos) * map_planes[k][3]) < 0.03
            assert k == m or ck < 0.01 * total or not same, f"ground-truth plane {g} is map planes {m} and {k}"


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


def test_two_lost_frames_reinitialise(sequence, tmp_path, capsys):
    """A cut in the recording: two black frames, then the camera 35 frames further on its path. The tracker
    re-initialises (a second 'initialised' keyframe with a loose prior, its own map planes) and finishes; one
    gap, starting at the first black frame (the frame after them is lost too: it is first tracked against the
    recent keyframes, and re-initialises only when that fails; after two black frames alone the next frame is
    tracked against the keyframe before them, as it should, with no re-initialisation)."""
    seq = tmp_path / "lost"
    shutil.copytree(sequence, seq, ignore=shutil.ignore_patterns("labels"))
    rgb_rows = [l.split() for l in (seq / "rgb.txt").read_text().splitlines() if not l.startswith("#")]
    depth_rows = [l.split() for l in (seq / "depth.txt").read_text().splitlines() if not l.startswith("#")]
    rgb_rows, depth_rows = rgb_rows[:10] + rgb_rows[45:51], depth_rows[:10] + depth_rows[45:51]
    for i in (8, 9):
        Image.fromarray(np.zeros((240, 320, 3), np.uint8)).save(seq / rgb_rows[i][1])
    (seq / "rgb.txt").write_text("\n".join(" ".join(r) for r in rgb_rows) + "\n")
    (seq / "depth.txt").write_text("\n".join(" ".join(r) for r in depth_rows) + "\n")
    assert main(["slam", str(seq), "--out", str(tmp_path / "out"), "--planes", "labeller", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["status_counts"]["initialised"] == 2
    (gap,) = report["gaps"]
    assert gap["first"] == Path(rgb_rows[8][1]).stem and gap["frames"] >= 2
    assert report["frames_tracked"] == 16 - gap["frames"]
    planes = json.loads((tmp_path / "out" / "planes.json").read_text())
    assert len(planes) == report["map_planes"] and planes  # both segments' planes are in the map
    # the segments keep apart: the planes seen after the gap get new ids (the new segment starts at the last
    # known pose, a guess; that segments are never merged is tested in test_map_merge.py)
    def ids(rows):
        return set().union(*(set(np.unique(_labels(tmp_path / "out", Path(r[1]).stem))) for r in rows)) - {0}

    before, after = ids(rgb_rows[:8]), ids(rgb_rows[8 + gap["frames"]:])
    assert before and after and not before & after


@pytest.mark.parametrize("args", [["slam", "/nonexistent/sequence"], ["slam", "{tmp}"]])
def test_bad_sequence_folder_is_one_line_error(args, tmp_path, capsys):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args] + ["--out", str(tmp_path / "out")]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("planeseg slam: error:") and args[1] in err
