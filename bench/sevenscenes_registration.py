"""How far 7-Scenes' depth sits from its colour, and the registration that puts it back (edge alignment).

    .venv/bin/python bench/sevenscenes_registration.py ../shared/data/sequences/7scenes_redkitchen
    .venv/bin/python bench/sevenscenes_registration.py SEQ --step 40 --offset 10     # other frames

Model: a depth pixel (u, v) at depth Z (depth camera 585, 585, 320, 240) lands in the colour image at
    u_c = (f_c / 585)·(u - 320) + 320 + dx + f_c·b / Z,   v_c = (f_c / 585)·(v - 240) + 240 + dy
(colour focal f_c, principal point shift dx, dy, baseline b along x). The score of a model is the mean colour
gradient (Sobel of the blurred grey image, divided by its 99th percentile) at the foreground side of every depth
jump (> 5 %) mapped by it; a grid search finds the best model. The reader's constants
(planesegnet.data.rgbd_7scenes.COLOUR_INTRINSICS, DEPTH_TO_COLOUR_T) come from this script.
"""
from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.data.rgbd_7scenes import SevenScenesReader  # noqa: E402


def edge_samples(rgb: np.ndarray, depth: np.ndarray):
    """(gradient map, u, v, Z of the depth-edge pixels)"""
    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.0)
    mag = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    mag /= np.percentile(mag, 99) + 1e-6
    edge = np.zeros(depth.shape, bool)
    for shift in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        nb = np.roll(depth, shift, (0, 1))
        edge |= (depth > 0) & (nb > 0) & (nb - depth > 0.05 * depth)
    edge[:2], edge[-2:], edge[:, :2], edge[:, -2:] = False, False, False, False
    v, u = np.nonzero(edge)
    return mag, u.astype(np.float32), v.astype(np.float32), depth[v, u].astype(np.float32)


def score(samples, fc: float, b: float, dx: float, dy: float, *, f_depth=585.0, c_depth=(320.0, 240.0)) -> float:
    total = count = 0.0
    for mag, u, v, z in samples:
        r = fc / f_depth
        uc = (r * (u - c_depth[0]) + c_depth[0] + dx + fc * b / z).astype(np.float32)
        vc = (r * (v - c_depth[1]) + c_depth[1] + dy).astype(np.float32)
        h, w = mag.shape
        ok = (uc >= 0) & (uc < w - 1) & (vc >= 0) & (vc < h - 1)
        if ok.any():
            total += float(cv2.remap(mag, uc[ok][None], vc[ok][None], cv2.INTER_LINEAR).sum())
            count += int(ok.sum())
    return total / max(count, 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sequence", help="a 7-Scenes sequence folder")
    ap.add_argument("--step", type=int, default=20, help="use every STEP-th frame of the reader (default 20)")
    ap.add_argument("--offset", type=int, default=5, help="first frame index (default 5)")
    ap.add_argument("--top", type=int, default=5, help="print the best TOP models")
    args = ap.parse_args(argv)
    reader = SevenScenesReader(args.sequence, register=False)
    samples = []
    for i in range(args.offset, len(reader), args.step):
        f = reader[i]
        samples.append(edge_samples(f.rgb, f.depth))
    print(f"{len(samples)} frames of {args.sequence}")
    print(f"unregistered (colour = depth pixel):        {score(samples, 585, 0, 0, 0):.3f}")
    print(f"DSAC's calibration (f_c 525, b -0.0256 m): {score(samples, 525, -0.0256, 0, 0):.3f}")
    grid = itertools.product(range(515, 541, 2), (-0.045, -0.04, -0.035, -0.03, -0.025, -0.02, -0.015, 0.0),
                             range(-4, 9), range(-5, 3))
    best = sorted(((score(samples, *m), m) for m in grid), reverse=True)
    print("best models: score  f_c  b  dx  dy")
    for s, m in best[:args.top]:
        print(f"  {s:.3f}  {m}")
    fc, b, dx, dy = best[0][1]
    shifts = []
    for one in samples:  # per-frame residual shift at the best model: how stable the registration is
        shifts.append(max(((score([one], fc, b, dx + ex, dy + ey), ex, ey) for ex in range(-4, 5)
                           for ey in range(-4, 5))))
    ex = np.array([s[1] for s in shifts])
    ey = np.array([s[2] for s in shifts])
    print(f"per-frame best extra shift at the best model: dx median {np.median(ex):+.0f} (|dx| <= 1 in "
          f"{np.mean(np.abs(ex) <= 1):.0%} of frames, max {np.abs(ex).max()}), dy median {np.median(ey):+.0f} "
          f"(|dy| <= 1 in {np.mean(np.abs(ey) <= 1):.0%}, max {np.abs(ey).max()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
