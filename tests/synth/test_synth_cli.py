"""`planeseg synth` end to end in a subprocess."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _planeseg(*args, cwd):
    return subprocess.run([sys.executable, "-m", "planesegnet", "synth", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_synth_writes_two_frames(tmp_path):
    r = _planeseg("out", "--count", "2", "--seed", "3", "--size", "64x48", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "wrote 2 frames" in r.stdout
    meta = json.loads((tmp_path / "out" / "annotations.json").read_text())
    assert [im["file_name"] for im in meta["images"]] == ["rgb/000000.png", "rgb/000001.png"]
    assert meta["info"]["seed"] == 3 and len(meta["annotations"]) > 0
    assert (tmp_path / "out" / "depth" / "000001.png").is_file()


@pytest.mark.parametrize("args, message", [
    (["--size", "abc"], "--size 'abc'"),
    (["--count", "0"], "--count 0"),
    (["--count", "many"], "--count 'many'"),
    (["--seed", "-2"], "--seed -2"),
    (["--workers", "0"], "--workers 0"),
    (["--min-plane-area", "2"], "--min-plane-area '2'"),
    (["--min-plane-area", "big"], "--min-plane-area 'big'"),
    (["--merge-coplanar", "--sequence", "4"], "--merge-coplanar: not available with --sequence"),
    (["--camera", "handheld", "--sequence", "4"], "--camera: not available with --sequence"),
])
def test_bad_arguments_give_one_line_errors(tmp_path, args, message):
    r = _planeseg("out", *args, "--quiet", cwd=tmp_path)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not (tmp_path / "out").exists()


def test_output_path_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "taken").write_text("x")
    r = _planeseg("taken", "--count", "1", "--quiet", cwd=tmp_path)
    assert r.returncode != 0 and "not a folder" in r.stderr


def test_help_shows_examples():
    r = subprocess.run([sys.executable, "-m", "planesegnet", "synth", "--help"], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "planeseg synth" in r.stdout and "--size" in r.stdout
