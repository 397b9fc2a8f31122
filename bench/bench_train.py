"""Training throughput: images/s (and images/hour) and peak memory of the real training loop (data loading and
augmentation in DataLoader workers, matching, losses, backward, optimiser step) for

    lite  planesegnet_lite at its input size 320×240, batch 8 (ImageNet backbone, as it is trained)
    r50   planesegnet_r50 at 550×550, batch 8, a few iterations only (random init: no ResNet weights ship)

Each configuration runs in its own process (so the peak memory is its own) on `planeseg synth` frames rendered
into a temporary folder (or --data). Time per iteration is the median over the iterations after the first
(which pays for allocation); images/s = batch / that median.

    .venv/bin/python bench/bench_train.py                # Markdown table
    .venv/bin/python bench/bench_train.py --json         # one JSON object
    .venv/bin/python bench/bench_train.py --only lite --iters 20 --workers 1
    .venv/bin/python bench/bench_train.py --omp-passive  # on a CPU shared with other jobs

Other jobs sharing the CPU slow this down: the load average before and after is printed with the table.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CONFIGS = {
    # name: (config, overrides, source frame size W×H, default iterations)
    "lite": ("planesegnet_lite", ["model.backbone.pretrained=imagenet"], (320, 240), 12),
    "r50": ("planesegnet_r50", ["model.backbone.pretrained=null"], (640, 480), 3),
}


def _make_data(folder: Path, width: int, height: int, count: int) -> Path:
    try:
        from planesegnet.synth import generate_dataset

        return generate_dataset(folder, count=count, seed=0, width=width, height=height, progress=False)
    except ImportError:  # synth not installed in this tree: procedural rectangles from the test helpers
        sys.path.insert(0, str(REPO / "tests"))
        from toy_planes import write_toy_dataset

        return write_toy_dataset(folder, count=count, seed=0, width=width, height=height, planes=(3, 8))


def run_one(name: str, *, iters: int, batch: int, workers: int, data: str | None, device: str) -> dict:
    import torch

    from planesegnet.config import load_config
    from planesegnet.engine.trainer import Trainer

    config, overrides, (w, h), _ = CONFIGS[name]
    with tempfile.TemporaryDirectory(prefix=f"bench_train_{name}_") as tmp:
        tmp = Path(tmp)
        data_dir = Path(data) if data else _make_data(tmp / "data", w, h, count=max(2 * batch, 16))
        cfg = load_config(config, [*overrides, f"train.data={data_dir}", f"train.out={tmp / 'run'}",
                                   f"train.batch_size={batch}", f"train.max_iters={iters}", f"train.workers={workers}",
                                   "train.log_every=1", "train.val_data=", "train.tensorboard=false",
                                   f"train.device={device}"])
        result = Trainer(cfg, progress=False, log=lambda m: None).train()
        with open(tmp / "run" / "train_log.csv") as f:
            rows = list(csv.DictReader(f))
    steps = [float(r["step_s"]) for r in rows[1:]] or [float(rows[0]["step_s"])]
    data_wait = [float(r["data_s"]) for r in rows[1:]] or [0.0]
    step_s = statistics.median(steps)
    return {
        "name": name, "config": config, "input": f"{cfg.model.input.width}x{cfg.model.input.height}",
        "batch": batch, "iterations_timed": len(steps), "s_per_iter": step_s,
        "data_wait_s": statistics.median(data_wait), "images_per_s": batch / step_s,
        "images_per_hour": 3600.0 * batch / step_s, "peak_memory_mb": result.peak_memory_mb,
        "device": result.device, "threads": torch.get_num_threads(),
        "workers": workers, "final_losses": result.final_losses,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", choices=sorted(CONFIGS), action="append", help="run only these configurations")
    p.add_argument("--iters", type=int, default=None, help="iterations per configuration (default: 12 lite, 3 r50)")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers (train.workers)")
    p.add_argument("--data", default=None, help="a dataset folder to use instead of rendering frames")
    p.add_argument("--device", default="auto", help="train.device (auto | cpu | cuda)")
    p.add_argument("--omp-passive", action="store_true",
                   help="run with OMP_WAIT_POLICY=PASSIVE (OpenMP threads sleep instead of spinning: far faster "
                        "when other jobs share the CPU)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--run-one", default=None, help=argparse.SUPPRESS)  # internal: one configuration, JSON out
    args = p.parse_args(argv)

    if args.run_one:
        iters = args.iters or CONFIGS[args.run_one][3]
        print(json.dumps(run_one(args.run_one, iters=iters, batch=args.batch, workers=args.workers,
                                 data=args.data, device=args.device)))
        return 0

    load_before = os.getloadavg()
    results = []
    for name in args.only or ["lite", "r50"]:
        cmd = [sys.executable, __file__, "--run-one", name, "--batch", str(args.batch), "--workers",
               str(args.workers), "--device", args.device]
        if args.iters:
            cmd += ["--iters", str(args.iters)]
        if args.data:
            cmd += ["--data", args.data]
        env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE") if args.omp_passive else None
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return proc.returncode
        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    load_after = os.getloadavg()
    report = {"results": results, "load_average_before": load_before[:2], "load_average_after": load_after[:2],
              "cpu_count": os.cpu_count(), "omp_wait_policy": "PASSIVE" if args.omp_passive
              else os.environ.get("OMP_WAIT_POLICY", "default")}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("| config | input | batch | device | s/iter | data wait s | images/s | images/hour | peak memory MB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['config']} | {r['input']} | {r['batch']} | {r['device']} ({r['threads']} threads, "
              f"{r['workers']} workers) | {r['s_per_iter']:.2f} | {r['data_wait_s']:.3f} | {r['images_per_s']:.2f} | "
              f"{r['images_per_hour']:,.0f} | {r['peak_memory_mb']:,.0f} |")
    print(f"\nmedian over {', '.join(str(r['iterations_timed']) for r in results)} timed iterations; "
          f"load average (1 min) {load_before[0]:.1f} before, {load_after[0]:.1f} after on {os.cpu_count()} CPUs "
          f"(other jobs may share them); OMP_WAIT_POLICY {report['omp_wait_policy']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
