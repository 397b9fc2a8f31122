"""Training throughput with one dataset, a two-dataset mixture, and a mixture with ignore regions (lite config).

    .venv/bin/python bench/bench_mixture.py                       # renders 2 x 48 frames at 320x240 in a temp dir
    .venv/bin/python bench/bench_mixture.py --data-a A --data-b B --iters 50 --workers 2

Each variant runs in its own process, one after another: images/s = batch / the median step time after the
first 5 iterations (the train_log.csv `step_s`, data wait included). The ignore variant marks B's planes under
3 % of the image `iscrowd: 1`. Then the parts a mixture adds, timed on their own (best of 15): drawing an epoch,
the per-dataset counts of a log row, and matching a batch whose images all have an ignore region.
Other jobs on the CPU change the absolute rates: the load average before each run is printed.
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
import time
from pathlib import Path


def _variants(a: Path, b: Path) -> dict:
    return {
        "one dataset": f"train.data={a}",
        "mixture 0.5/0.5": f"train.data=[{{annotations: {a}, weight: 0.5}}, {{annotations: {b}, weight: 0.5}}]",
        "mixture 0.5/0.5, ignore regions": f"train.data=[{{annotations: {a}, weight: 0.5}}, "
                                           f"{{annotations: {b}/annotations_ignore.json, weight: 0.5}}]",
    }


def _make_ignore(b: Path, frac: float = 0.03) -> tuple[int, int]:
    data = json.loads((b / "annotations.json").read_text())
    size = {img["id"]: img["width"] * img["height"] for img in data["images"]}
    marked = 0
    for ann in data["annotations"]:
        if ann["area"] < frac * size[ann["image_id"]]:
            ann["iscrowd"] = 1
            marked += 1
    (b / "annotations_ignore.json").write_text(json.dumps(data))
    return marked, len(data["annotations"])


def run_one(override: str, *, iters: int, batch: int, workers: int, out: Path) -> dict:
    from planesegnet.config import load_config
    from planesegnet.engine.trainer import Trainer

    cfg = load_config("planesegnet_lite", [override, f"train.out={out}", f"train.batch_size={batch}",
                                           f"train.max_iters={iters}", f"train.workers={workers}", "train.log_every=1",
                                           "train.tensorboard=false", "train.val_data="])
    Trainer(cfg, progress=False, log=lambda m: None).train()
    with open(out / "train_log.csv") as f:
        rows = list(csv.DictReader(f))[5:]
    step = statistics.median(float(r["step_s"]) for r in rows)
    return {"images_per_s": batch / step, "data_wait_s": statistics.median(float(r["data_s"]) for r in rows)}


def parts(batch: int = 8) -> dict:
    """Best-of-15 milliseconds of what a mixture adds, outside the training loop."""
    import torch

    from planesegnet.config import load_config
    from planesegnet.engine.sampler import EpochBatchSampler, MixtureBatchSampler
    from planesegnet.losses import match_batch
    from planesegnet.model.network import build_model

    torch.set_num_threads(1)
    anchors = build_model(load_config("planesegnet_lite", ["model.backbone.pretrained=null"]).model).anchors(240, 320)
    boxes = [torch.tensor([[10., 10., 200., 150.], [150., 100., 300., 230.], [0., 0., 60., 240.]])] * batch
    ignore = torch.zeros(240, 320, dtype=torch.bool)
    ignore[20:80, 200:300] = True
    mix = MixtureBatchSampler([6000, 290], [0.5, 0.5], global_batch_size=batch)
    one = EpochBatchSampler(6290, global_batch_size=batch)

    def fresh_draws():
        mix._last_draws = (None, None)  # time the draw itself, not its cache
        mix.draws(0)

    fns = {"draw an epoch of 6,290 (mixture)": fresh_draws, "permute an epoch of 6,290 (one dataset)": lambda: one.order(0),
           "per-dataset counts of a log row": lambda: mix.drawn_counts(100_000),
           f"match a batch of {batch}": lambda: match_batch(boxes, anchors),
           f"match a batch of {batch}, all with an ignore region": lambda: match_batch(
               boxes, anchors, ignore_masks=[ignore] * batch)}
    best = {k: float("inf") for k in fns}
    for _ in range(15):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return {k: 1e3 * v for k, v in best.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-a", default=None, help="dataset A (default: planeseg synth, 48 frames, seed 101)")
    p.add_argument("--data-b", default=None, help="dataset B (default: planeseg synth, 48 frames, seed 202)")
    p.add_argument("--iters", type=int, default=50)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--run-one", default=None, help=argparse.SUPPRESS)  # internal: override, out folder
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.run_one:
        print(json.dumps(run_one(args.run_one, iters=args.iters, batch=args.batch, workers=args.workers,
                                 out=Path(args.out))))
        return 0

    with tempfile.TemporaryDirectory(prefix="bench_mixture_") as tmp:
        tmp = Path(tmp)
        folders = []
        for given, seed, name in ((args.data_a, 101, "synth_a"), (args.data_b, 202, "synth_b")):
            if given:
                folders.append(Path(given))
                continue
            from planesegnet.synth import generate_dataset

            folders.append(generate_dataset(tmp / name, count=48, seed=seed, width=320, height=240,
                                            min_plane_area=0.01, progress=False))
        marked, total = _make_ignore(folders[1])
        print(f"ignore variant: {marked} of {total} planes of B made iscrowd: 1", file=sys.stderr)
        env = dict(os.environ, OMP_WAIT_POLICY=os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
        print(f"| train.data | images/s | data wait per step | load average before |\n|---|---|---|---|")
        for k, (label, override) in enumerate(_variants(*folders).items()):
            load = os.getloadavg()[0]
            cmd = [sys.executable, __file__, "--run-one", override, "--out", str(tmp / f"run{k}"), "--iters",
                   str(args.iters), "--batch", str(args.batch), "--workers", str(args.workers)]
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if proc.returncode:
                print(proc.stderr[-3000:], file=sys.stderr)
                return proc.returncode
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"| {label} | {r['images_per_s']:.2f} | {r['data_wait_s']:.3f} s | {load:.1f} |", flush=True)
    print()
    for k, ms in parts(args.batch).items():
        print(f"- {k}: {ms:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
