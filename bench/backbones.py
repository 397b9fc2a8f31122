"""Forward time of the backbones on the CPU (random weights; the time does not depend on their values).

    .venv/bin/python bench/backbones.py                 # the default cases, Markdown table
    .venv/bin/python bench/backbones.py --json --runs 5
    .venv/bin/python bench/backbones.py --case resnet101-dcn@640x480 --runs 1

A case is NAME[-dcn]@WxH; "-dcn" means YOLACT++'s deformable stages 3, 4, 5 with interval 3 (ResNet only).
Frozen BatchNorm, eval mode, no_grad, channels_last, batch 1. GFLOP counts convolutions and matmuls (2 per
multiply-add); the deformable convs' bilinear sampling is not in it. Other jobs sharing the CPU slow the numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.config import BackboneConfig  # noqa: E402
from planesegnet.model.backbones import build_backbone  # noqa: E402

DEFAULT_CASES = ("efficientnet_lite0@320x240", "resnet18@320x240", "resnet50@640x480",
                 "resnet101@640x480", "resnet101-dcn@640x480")


def parse_case(case: str) -> tuple[BackboneConfig, int, int]:
    name, _, size = case.partition("@")
    width, _, height = size.partition("x")
    dcn = name.endswith("-dcn")
    name = name[: -len("-dcn")] if dcn else name
    cfg = BackboneConfig(name=name, dcn_stages=(3, 4, 5) if dcn else (), dcn_interval=3, frozen_bn=True)
    return cfg, int(width), int(height)


def measure(case: str, *, runs: int, channels_last: bool) -> dict:
    cfg, width, height = parse_case(case)
    torch.manual_seed(0)
    model = build_backbone(cfg).eval()
    x = torch.randn(1, 3, height, width)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        counter = FlopCounterMode(display=False)
        with counter:
            model(x)  # also the warm-up (oneDNN builds its kernels on the first call)
        times = []
        for _ in range(runs):
            start = time.perf_counter()
            model(x)
            times.append((time.perf_counter() - start) * 1000)
    return {"case": case, "backbone": cfg.name, "dcn": bool(cfg.dcn_stages), "width": width, "height": height,
            "channels_last": channels_last, "runs": runs, "ms_median": statistics.median(times),
            "ms_min": min(times), "gflop": counter.get_total_flops() / 1e9}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", action="append", help="NAME[-dcn]@WxH, repeatable (default: a standard set)")
    parser.add_argument("--runs", type=int, default=3, help="timed forwards per case after one warm-up")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--contiguous", action="store_true", help="NCHW instead of channels_last")
    parser.add_argument("--json", action="store_true", help="print one JSON list instead of the table")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = [measure(c, runs=args.runs, channels_last=not args.contiguous) for c in args.case or DEFAULT_CASES]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"threads: {args.threads}, torch {torch.__version__}, cpu count {os.cpu_count()}\n")
    print("| backbone | input | DCN | GFLOP | ms (median) | ms (min) | runs |")
    print("|---|---|---|---:|---:|---:|---:|")
    for r in results:
        print(f"| {r['backbone']} | {r['width']}×{r['height']} | {'3,4,5 / 3' if r['dcn'] else '-'} | "
              f"{r['gflop']:.2f} | {r['ms_median']:.1f} | {r['ms_min']:.1f} | {r['runs']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
