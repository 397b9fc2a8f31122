"""torch vs onnxruntime (fp32, and int8 where asked), side by side in one run: end-to-end FPS of `model.predict`,
its network / post-processing split, and the video pipeline (decode → infer → draw/encode) against a serial loop.

    .venv/bin/python bench/bench_runtimes.py                                  # planesegnet_lite, 2 threads
    .venv/bin/python bench/bench_runtimes.py --model my_model.safetensors --int8 --json
    .venv/bin/python bench/bench_runtimes.py --threads 4 --rounds 5 --video-frames 0

Runtimes are measured in interleaved rounds (torch, onnx, int8, torch, onnx, ...) and each figure is the median
over all rounds, so load from other jobs on a shared machine falls on all of them alike. Test pictures are real
RGB frames from ../shared/data/real where present (else procedural rooms). "input" = an image at the network input
size (no letterbox scaling); "VGA" = a 640x480 image (letterboxing and upsampling to it are part of the time).
int8 accuracy is measured as agreement with the fp32 graph on frames that were not used for calibration
(matched planes at mask IoU >= 0.5, their mean IoU, box error); with an untrained model that is only a proxy
for the AP cost, which needs a trained model and `planeseg eval`.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet import PlaneSegNet  # noqa: E402
from planesegnet.engine.export import export_onnx, quantize_int8  # noqa: E402
from planesegnet.engine.onnx_runtime import OnnxPlaneSegNet  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def real_frames(limit: int) -> list[np.ndarray]:
    """Up to ``limit`` RGB frames from the shared real data (different datasets first), as (H, W, 3) uint8."""
    from planesegnet.utils.io import IMAGE_SUFFIXES, read_rgb

    if not REAL.is_dir():
        return []
    per_set = []
    for folder in sorted(p for p in REAL.iterdir() if p.is_dir()):
        files = sorted(f for f in folder.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES
                       and "depth" not in f.as_posix().lower() and "label" not in f.name.lower())
        per_set.append(files[:4])
    frames = []
    for rank in range(4):  # round robin over datasets
        for files in per_set:
            if rank < len(files) and len(frames) < limit:
                try:
                    rgb = read_rgb(files[rank])
                except Exception:  # a file the reader rejects is simply not a test picture
                    continue
                if rgb.shape[0] >= 120 and rgb.shape[1] >= 160:
                    frames.append(rgb)
    return frames


def procedural_frames(n: int, *, rng: np.random.Generator, height: int = 480, width: int = 640) -> list[np.ndarray]:
    frames = []
    for _ in range(n):
        img = np.empty((height, width, 3), np.uint8)
        img[:] = rng.integers(40, 220, 3)
        for _ in range(6):
            x0, y0 = rng.integers(0, width - 40), rng.integers(0, height - 40)
            img[y0:y0 + rng.integers(30, height // 2), x0:x0 + rng.integers(30, width // 2)] = rng.integers(0, 255, 3)
        frames.append(np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8))
    return frames


def resize(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


def time_ms(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000.0)
    return out


def stage_times(model, rgb: np.ndarray, repeats: int) -> dict[str, list[float]]:
    """Per-call ms of the network alone, of detect + assemble, and of predict (end to end)."""
    x, lbs = model.preprocess([rgb])
    out = model.forward(x)
    det = model.detect(out, 0)
    return {
        "network": time_ms(lambda: model.forward(x), repeats),
        "post": time_ms(lambda: model.assemble(model.detect(out, 0), out.prototypes[0], lbs[0]), repeats),
        "total": time_ms(lambda: model.predict(rgb), repeats),
        "detections": [float(len(det))],
    }


def agreement(ref_model, test_model, frames, *, score_threshold: float) -> dict:
    """How far ``test_model``'s planes are from ``ref_model``'s. Planes are paired greedily by box IoU (>= 0.5, best
    first; boxes exist even where a random head's mask is empty); -> share of reference planes paired, the pairs'
    mean mask IoU (two empty masks agree) and median box error, and the relative change in the number of planes."""
    from planesegnet.ops.boxes import box_iou

    matched = total = 0
    ious, box_err, count_change = [], [], []
    for rgb in frames:
        a = ref_model.predict(rgb, score_threshold=score_threshold)
        b = test_model.predict(rgb, score_threshold=score_threshold)
        count_change.append(abs(len(b) - len(a)) / max(len(a), 1))
        total += len(a)
        if not len(a) or not len(b):
            continue
        overlap = box_iou(a.boxes, b.boxes)
        ma, mb = a.masks.flatten(1).float(), b.masks.flatten(1).float()
        used = set()
        for i in range(len(a)):
            j = next((j for j in torch.argsort(overlap[i], descending=True).tolist() if j not in used), None)
            if j is None or overlap[i, j] < 0.5:
                continue
            used.add(j)
            matched += 1
            inter = float(ma[i] @ mb[j])
            union = float(ma[i].sum() + mb[j].sum()) - inter
            ious.append(inter / union if union > 0 else 1.0)
            box_err.append(float((a.boxes[i] - b.boxes[j]).abs().max()))
    return {"planes_ref": total, "matched_pct": 100.0 * matched / max(total, 1),
            "mean_iou": float(np.mean(ious)) if ious else float("nan"),
            "box_err_px_median": float(np.median(box_err)) if box_err else float("nan"),
            "count_change_pct": 100.0 * float(np.mean(count_change)) if count_change else 0.0}


def write_video(path: Path, frames: list[np.ndarray], *, fps: float = 30.0) -> Path:
    import cv2

    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for f in frames:
        writer.write(cv2.cvtColor(resize(f, w, h), cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def serial_video(model, video: Path, out_dir: Path) -> float:
    """The same work as predict_video in one loop (decode, infer, JSON, draw, encode): frames per second."""
    import cv2

    from planesegnet.engine.predict import planes_to_json
    from planesegnet.visualize import draw_overlay

    cap = cv2.VideoCapture(str(video))
    writer = None
    n = 0
    t0 = time.perf_counter()
    with open(out_dir / "serial.jsonl", "w") as lines:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            planes, seconds = model.timed_predict(rgb)
            record = planes_to_json(planes, image=f"serial#{n}", width=rgb.shape[1], height=rgb.shape[0])
            lines.write(json.dumps(record) + "\n")
            overlay = draw_overlay(rgb, planes.sorted(), banner=f"{seconds * 1000:.0f} ms")
            if writer is None:
                writer = cv2.VideoWriter(str(out_dir / "serial.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0,
                                         (rgb.shape[1], rgb.shape[0]))
            writer.write(cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))
            n += 1
    seconds = time.perf_counter() - t0
    cap.release()
    if writer is not None:
        writer.release()
    return n / seconds


def pipelined_video(model, video: Path, out_dir: Path) -> float:
    from planesegnet.engine.predict import predict_video

    report = predict_video(model, "video", video, out_dir, progress=False)
    return report.done / report.seconds


def main(argv=None) -> int:
    import shutil

    tmp = Path(tempfile.mkdtemp(prefix="bench_runtimes_"))
    try:
        return run(argv, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run(argv, tmp: Path) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="planesegnet_lite", help="config name or model file (default: lite config)")
    ap.add_argument("--size", default=None, help="WxH network input (default: the model's)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20, help="calls per runtime per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--int8", action="store_true", help="also an int8 (static QDQ) graph, with its accuracy cost")
    ap.add_argument("--video-frames", type=int, default=60, help="frames of the 640x480 test video (0: skip)")
    ap.add_argument("--video-max-planes", type=int, default=15,
                    help="max detections in the video runs (0: the model's): an untrained head's 100 planes per "
                         "frame would make drawing and RLE-encoding dominate, unlike a trained model's ~5-15")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    overrides = []
    if args.size:
        w, h = (int(v) for v in args.size.lower().split("x"))
        overrides += [f"model.input.width={w}", f"model.input.height={h}"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch_model = PlaneSegNet.from_pretrained(args.model, overrides=overrides)
    in_h, in_w = torch_model.input_size
    frames = real_frames(16) or procedural_frames(16, rng=rng)
    source = "real frames" if REAL.is_dir() and frames else "procedural rooms"
    calib, held_out = frames[: len(frames) // 2], frames[len(frames) // 2:]

    t = time.perf_counter()
    onnx_model = OnnxPlaneSegNet.from_torch(torch_model, threads=args.threads)
    export_s = time.perf_counter() - t
    models = {"torch": torch_model, "onnx": onnx_model}
    notes = {"export_s": round(export_s, 2)}
    if args.int8:
        t = time.perf_counter()
        fp32_path = export_onnx(torch_model, tmp / "fp32.onnx").path
        quantize_int8(fp32_path, tmp / "int8.onnx",
                      [torch_model.preprocess([f])[0].contiguous().numpy() for f in calib])
        models["onnx-int8"] = OnnxPlaneSegNet.from_file(tmp / "int8.onnx", threads=args.threads)
        notes["int8_quantize_s"] = round(time.perf_counter() - t, 2)

    at_input = [resize(f, in_w, in_h) for f in held_out]
    at_vga = [resize(f, 640, 480) for f in held_out]
    samples: dict = {name: {} for name in models}
    for m in models.values():  # warm-up: first calls build kernels
        for img in (at_input[0], at_vga[0]):
            m.predict(img)
            m.predict(img)
    for _ in range(args.rounds):
        for name, m in models.items():
            for k, img in enumerate(at_input[:4]):
                for key, vals in stage_times(m, img, max(1, args.repeats // 4)).items():
                    samples[name].setdefault(key, []).extend(vals)
            samples[name].setdefault("total_vga", []).extend(
                time_ms(lambda: [m.predict(img) for img in at_vga[:4]], max(1, args.repeats // 4)))
    results = {}
    for name in models:
        s = samples[name]
        vga_ms = statistics.median(s["total_vga"]) / 4  # four images per call
        results[name] = {"network_ms": statistics.median(s["network"]), "post_ms": statistics.median(s["post"]),
                         "total_ms": statistics.median(s["total"]), "fps": 1000.0 / statistics.median(s["total"]),
                         "fps_vga": 1000.0 / vga_ms, "detections": statistics.mean(s["detections"])}
    if "onnx-int8" in models:
        thr = torch_model.cfg.post.score_threshold
        results["onnx-int8"]["agreement_with_fp32"] = agreement(onnx_model, models["onnx-int8"], at_vga,
                                                                score_threshold=thr)
        results["onnx"]["agreement_with_torch"] = agreement(torch_model, onnx_model, at_vga, score_threshold=thr)

    if args.video_frames > 0:
        video_frames = [resize(frames[i % len(frames)], 640, 480) for i in range(args.video_frames)]
        video = write_video(tmp / "clip.avi", video_frames)
        from planesegnet.config import replace as cfg_replace

        for name, m in models.items():
            out = tmp / f"video_{name}"
            out.mkdir()
            if args.video_max_planes > 0:
                m.cfg = cfg_replace(m.cfg, **{"post.max_detections": args.video_max_planes})
            results[name]["video_serial_fps"] = serial_video(m, video, out)
            results[name]["video_pipeline_fps"] = pipelined_video(m, video, out)

    report = {"model": torch_model.cfg.name, "trained": torch_model.trained, "input": f"{in_w}x{in_h}",
              "threads": args.threads, "pictures": source, "video_max_planes": args.video_max_planes,
              "rounds": args.rounds, "repeats": args.repeats,
              "machine": f"{platform.machine()} {os.cpu_count()} CPUs", "torch": torch.__version__,
              "onnxruntime": __import__("onnxruntime").__version__, **notes, "runtimes": results}
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{report['model']} ({'trained' if report['trained'] else 'UNTRAINED heads'}) at {report['input']}, "
          f"{args.threads} threads, {report['machine']}, {source}; medians of {args.rounds} interleaved rounds; "
          f"in-memory export {export_s:.1f} s; video: {args.video_frames} frames at 640x480"
          + (f", at most {args.video_max_planes} planes each" if args.video_max_planes > 0 else ""))
    print()
    print("| runtime | network ms | post ms | end-to-end ms | FPS (input-size image) | FPS (640x480 image) "
          "| video FPS, serial loop | video FPS, pipeline |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['network_ms']:.1f} | {r['post_ms']:.1f} | {r['total_ms']:.1f} | {r['fps']:.1f} | "
              f"{r['fps_vga']:.1f} | {r.get('video_serial_fps', float('nan')):.1f} | "
              f"{r.get('video_pipeline_fps', float('nan')):.1f} |")
    for name, key in (("onnx", "agreement_with_torch"), ("onnx-int8", "agreement_with_fp32")):
        a = results.get(name, {}).get(key)
        if a:
            print(f"\n{name} vs {key.split('_')[-1]}: {a['matched_pct']:.1f} % of {a['planes_ref']} planes paired "
                  f"(box IoU >= 0.5), mean mask IoU {a['mean_iou']:.3f}, median box error "
                  f"{a['box_err_px_median']:.2f} px, plane count change {a['count_change_pct']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
