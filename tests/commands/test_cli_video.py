"""`planeseg predict` on a video: the decode → infer → draw/encode pipeline, JSON lines, the annotated video, and a
corrupt frame that is reported and skipped while the rest is processed."""
import json
import struct
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest

from planesegnet import PlaneSegNet
from planesegnet.engine import predict as predict_module
from planesegnet.utils import rle
from conftest import save_tiny_model

TINY = ["model.backbone.pretrained=null", "model.input.width=128", "model.input.height=96",
        "model.post.conf_threshold=0.0", "model.post.score_threshold=0.0", "model.post.max_detections=20"]
W, H, FRAMES, BAD = 160, 120, 10, 4


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return save_tiny_model(tmp_path_factory, TINY)


def write_video(path, *, corrupt: int | None = None):
    """FRAMES frames of a moving box, MJPG in AVI. ``corrupt``: zero that frame's JPEG bytes in the file, which
    OpenCV's FFmpeg reader reports as a failed read ("No JPEG data found") before it goes on with the next frame."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    assert writer.isOpened()
    for i in range(FRAMES):
        frame = np.full((H, W, 3), 40 + 15 * i, np.uint8)
        cv2.rectangle(frame, (10 + 6 * i, 15), (70 + 6 * i, 95), (200, 120, 40), -1)
        writer.write(frame)
    writer.release()
    if corrupt is not None:
        data = bytearray(path.read_bytes())
        # AVI video chunks: b"00dc", little-endian uint32 size, then the JPEG (starting with FF D8)
        chunks = []
        at = data.find(b"00dc")
        while at >= 0:
            size = struct.unpack("<I", data[at + 4:at + 8])[0]
            if size and data[at + 8:at + 10] == b"\xff\xd8":
                chunks.append((at + 8, size))
            at = data.find(b"00dc", at + 4)
        assert len(chunks) == FRAMES
        start, size = chunks[corrupt]
        data[start:start + size] = bytes(size)
        path.write_bytes(bytes(data))
    return path


def read_all(path):
    cap = cv2.VideoCapture(str(path))
    results = []
    for _ in range(int(cap.get(cv2.CAP_PROP_FRAME_COUNT))):
        ok, frame = cap.read()
        results.append(frame if ok else None)
    cap.release()
    return results


def test_video_with_a_corrupt_frame(tmp_path, model_file):
    video = write_video(tmp_path / "walk.avi", corrupt=BAD)
    frames = read_all(video)  # the corruption really makes OpenCV fail on that frame, and only on it
    assert [f is None for f in frames] == [i == BAD for i in range(FRAMES)]
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "planesegnet", "predict", str(video), "--out", str(out),
                           "--model", str(model_file), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr  # something failed, the rest was processed
    assert "Traceback" not in proc.stderr
    assert f"walk.avi: frame {BAD} could not be decoded" in proc.stderr
    assert f"{FRAMES - 1} frames" in proc.stdout and "1 failed" in proc.stdout
    lines = [json.loads(line) for line in (out / "walk.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in lines] == [i for i in range(FRAMES) if i != BAD]
    for r in lines:
        assert set(r) >= {"image", "width", "height", "planes", "frame", "time_ms", "timestamp_ms"}
        assert (r["width"], r["height"]) == (W, H) and r["time_ms"] > 0
        assert r["timestamp_ms"] == pytest.approx(r["frame"] * 100.0)  # 10 FPS file
        scores = [p["score"] for p in r["planes"]]
        assert scores == sorted(scores, reverse=True) and all(s > 0 for s in scores)
        for p in r["planes"]:
            assert rle.decode(p["segmentation"]).sum() == p["area"]
    assert any(r["planes"] for r in lines)
    overlay = read_all(out / "walk_overlay.mp4")
    assert len(overlay) == FRAMES - 1 and all(f is not None and f.shape == (H, W, 3) for f in overlay)
    assert sorted(p.name for p in out.iterdir()) == ["walk.jsonl", "walk_overlay.mp4"]  # no temporary files


def test_pipeline_stages_run_in_their_threads(tmp_path, model_file, monkeypatch):
    model = PlaneSegNet.from_pretrained(model_file)
    video = write_video(tmp_path / "clip.avi")
    seen = {"infer": set(), "draw": set(), "banners": []}
    draw, infer = predict_module.draw_overlay, model.timed_predict

    def spy_draw(rgb, planes, **kw):
        seen["draw"].add(threading.current_thread().name)
        seen["banners"].append(kw.get("banner"))
        return draw(rgb, planes, **kw)

    def spy_infer(rgb, **kw):
        seen["infer"].add(threading.current_thread().name)
        return infer(rgb, **kw)

    monkeypatch.setattr(predict_module, "draw_overlay", spy_draw)
    monkeypatch.setattr(model, "timed_predict", spy_infer)
    out = tmp_path / "out"
    out.mkdir()
    report = predict_module.predict_video(model, "video", video, out, progress=False, max_frames=6,
                                          banner="UNTRAINED", queue_size=2)
    assert report.done == 6 and not report.failed
    assert seen["infer"] == {threading.main_thread().name} and seen["draw"] == {"planeseg-encode"}
    assert len(seen["banners"]) == 6
    assert all(b.split()[1] == "FPS" and float(b.split()[0]) > 0 and b.endswith("UNTRAINED")
               for b in seen["banners"])
    assert len((out / "clip.jsonl").read_text().splitlines()) == 6
    assert len(read_all(out / "clip_overlay.mp4")) == 6
    assert not any(t.name.startswith("planeseg-") for t in threading.enumerate())  # threads finished


def test_unreadable_video_is_a_one_line_error(tmp_path, model_file, capsys):
    from planesegnet.cli import main

    bad = tmp_path / "bad.mp4"
    bad.write_text("not a video")
    status = main(["predict", str(bad), "--out", str(tmp_path / "o"), "--model", str(model_file)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status != 0 and len(err) == 1 and "bad.mp4" in err[0] and "cannot open" in err[0]
    assert not list((tmp_path / "o").iterdir())  # nothing half-written
