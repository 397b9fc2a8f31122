"""End-to-end speed of two (or more) model files, measured interleaved in one process so that both see the same
machine state (load, clocks, caches): ``PlaneSegNet.predict`` on one image, models alternating call by call.

    python bench/bench_ab_speed.py --model old=/work/runs/lite_v4.safetensors \
        --model new=src/planesegnet/assets/models/planesegnet_lite.safetensors [--image FILE] [--calls 80]

Prints min and median milliseconds per model. Use it when a retrained model replaces the bundled one: the issue's
"speed no worse" is a comparison on the same machine, and interleaving keeps a busy neighbour from favouring one.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", action="append", required=True, metavar="NAME=PATH")
    p.add_argument("--image", type=Path, default=None, help="default: the bundled sample tum_fr1_rpy_1.jpg")
    p.add_argument("--calls", type=int, default=80, help="timed calls per model (after 5 warm-up calls)")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)

    import torch
    from PIL import Image

    from planesegnet import PlaneSegNet

    torch.set_num_threads(args.threads)
    image = args.image or Path(__file__).resolve().parents[1] / "src/planesegnet/assets/samples/tum_fr1_rpy_1.jpg"
    rgb = np.asarray(Image.open(image).convert("RGB"))
    models = {}
    for spec in args.model:
        name, _, path = spec.partition("=")
        if not path:
            p.error(f"--model {spec!r}: expected NAME=PATH")
        models[name] = PlaneSegNet.from_pretrained(path)
    for m in models.values():
        for _ in range(5):
            m.predict(rgb)
    times = {k: [] for k in models}
    for _ in range(args.calls):
        for k, m in models.items():
            t0 = time.perf_counter()
            m.predict(rgb)
            times[k].append(time.perf_counter() - t0)
    print(f"{image.name} {rgb.shape[1]}x{rgb.shape[0]}, torch {args.threads} threads, {args.calls} interleaved calls "
          f"each, {platform.processor() or platform.machine()}, torch CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}")
    for k, v in times.items():
        ms = np.asarray(v) * 1000
        print(f"  {k}: min {ms.min():.1f} ms, median {np.median(ms):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
