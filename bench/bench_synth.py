"""Speed of the synthetic RGB-D generator (planesegnet.synth.render_scene), one process, one thread.

    .venv/bin/python bench/bench_synth.py                  # 320x240 and 640x480, Markdown table
    .venv/bin/python bench/bench_synth.py --frames 40 --sizes 320x240 --json

Frames per second per core is what matters for `planeseg synth --workers N` (it scales by processes).
"""
from __future__ import annotations

import os

# one core: set before numpy/OpenCV start their thread pools
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402

cv2.setNumThreads(1)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.synth import generate_dataset, render_scene  # noqa: E402

STAGES = ("scene", "cast", "shade", "sensor", "labels")


def bench_size(width: int, height: int, frames: int, first_seed: int) -> dict:
    render_scene(first_seed + 10_000, width, height)  # warm-up: imports, caches
    totals, stages = [], {k: [] for k in STAGES}
    planes = []
    for i in range(frames):
        t = {}
        start = time.perf_counter()
        f = render_scene(first_seed + i, width, height, timings=t)
        totals.append(time.perf_counter() - start)
        for k in STAGES:
            stages[k].append(t[k])
        planes.append(len(f.planes))
    mean = statistics.fmean(totals)
    return {
        "size": f"{width}x{height}",
        "frames": frames,
        "fps": 1.0 / mean,
        "ms": {"mean": 1e3 * mean, "median": 1e3 * statistics.median(totals), "max": 1e3 * max(totals),
               **{k: 1e3 * statistics.median(v) for k, v in stages.items()}},
        "planes_per_frame": statistics.fmean(planes),
    }


def bench_write(width: int, height: int, frames: int, first_seed: int) -> float:
    """Frames per second including PNG writing and COCO encoding (generate_dataset, workers=1)."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        generate_dataset(Path(tmp) / "d", count=frames, seed=first_seed, width=width, height=height, progress=False)
        return frames / (time.perf_counter() - start)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=30, help="frames per size (default 30)")
    p.add_argument("--sizes", default="320x240,640x480", help="comma-separated WxH (default 320x240,640x480)")
    p.add_argument("--seed", type=int, default=1000, help="first scene seed (default 1000)")
    p.add_argument("--no-write", action="store_true", help="skip the dataset-writing measurement")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = p.parse_args(argv)
    results = []
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.lower().split("x"))
        r = bench_size(w, h, args.frames, args.seed)
        if not args.no_write:
            r["fps_with_writing"] = bench_write(w, h, max(4, args.frames // 3), args.seed)
        results.append(r)
    if args.json:
        print(json.dumps({"threads": 1, "results": results}, indent=2))
        return 0
    print("| size | frames | frames/s (1 core) | mean ms | median ms | max ms | scene | cast | shade | sensor | "
          "labels | frames/s incl. writing | planes/frame |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        ms = r["ms"]
        write = f"{r['fps_with_writing']:.1f}" if "fps_with_writing" in r else "-"
        print(f"| {r['size']} | {r['frames']} | {r['fps']:.1f} | {ms['mean']:.0f} | {ms['median']:.0f} | "
              f"{ms['max']:.0f} | " + " | ".join(f"{ms[k]:.0f}" for k in STAGES) +
              f" | {write} | {r['planes_per_frame']:.1f} |")
    print("\nStage columns are per-frame medians in ms (scene = layout + camera search).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
