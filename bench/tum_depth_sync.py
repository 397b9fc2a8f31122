"""How far TUM depth edges sit from the colour edges in fast motion, and the depth time offset that syncs them.

    .venv/bin/python bench/tum_depth_sync.py ../shared/data/sequences/tum_fr1_rpy
    .venv/bin/python bench/tum_depth_sync.py SEQ --offsets 0,-0.01,-0.0175,-0.025 --step 12 --start 7

Score: the mean colour gradient at the foreground side of depth jumps (bench/sevenscenes_registration.py), for the
depth as recorded and for the depth moved to the colour image's time with the ground-truth motion, taking the
depth at its stamp + offset (``TUMReader(sync_depth=True, depth_time_offset_s=...)``). Then, for the raw and the
synced depth at the chosen offset, the per-frame image shift (|dx|, |dy| <= 6 px) that maximises the score: the
misalignment left.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from planesegnet.data.rgbd_tum import DEPTH_TIME_OFFSET_S, TUMReader  # noqa: E402
from sevenscenes_registration import edge_samples, score  # noqa: E402


def frame_score(reader, i, shift=(0, 0)) -> float:
    f = reader[i]
    k = reader.intrinsics
    return score([edge_samples(f.rgb, f.depth)], k.fx, 0.0, shift[0], shift[1], f_depth=k.fx, c_depth=(k.cx, k.cy))


def best_shift(reader, i, radius=6):
    f = reader[i]
    k = reader.intrinsics
    s = [edge_samples(f.rgb, f.depth)]
    return max((score(s, k.fx, 0.0, dx, dy, f_depth=k.fx, c_depth=(k.cx, k.cy)), dx, dy)
               for dx in range(-radius, radius + 1) for dy in range(-radius, radius + 1))[1:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sequence")
    ap.add_argument("--offsets", default="0,-0.01,-0.015,-0.0175,-0.02,-0.025,-0.03",
                    help="depth time offsets to try, seconds")
    ap.add_argument("--step", type=int, default=12)
    ap.add_argument("--start", type=int, default=7)
    args = ap.parse_args(argv)
    raw = TUMReader(args.sequence)
    frames = [i for i in range(args.start, len(raw), args.step)]
    base = np.array([frame_score(raw, i) for i in frames])
    print(f"{len(frames)} frames; depth as recorded: {base.mean():.3f}")
    for off in (float(x) for x in args.offsets.split(",")):
        synced = TUMReader(args.sequence, sync_depth=True, depth_time_offset_s=off)
        use = [n for n, i in enumerate(frames) if synced.depth_motion[i] is not None]
        s = np.array([frame_score(synced, frames[n]) for n in use])
        print(f"synced, offset {off * 1e3:+.1f} ms: {s.mean():.3f} (raw on the same {len(use)} frames "
              f"{base[use].mean():.3f}; better in {np.mean(s > base[use]):.0%})", flush=True)
    synced = TUMReader(args.sequence, sync_depth=True, depth_time_offset_s=DEPTH_TIME_OFFSET_S)
    for name, reader in (("raw", raw), (f"synced at {DEPTH_TIME_OFFSET_S * 1e3:+.1f} ms", synced)):
        shifts = np.array([best_shift(reader, i) for i in frames])
        a = np.abs(shifts)
        print(f"residual shift, {name}: median |dx| {np.median(a[:, 0]):.1f}, |dy| {np.median(a[:, 1]):.1f} px; "
              f"both <= 1 px in {np.mean(a.max(1) <= 1):.0%}, <= 2 px in {np.mean(a.max(1) <= 2):.0%} of frames; "
              f"max {a.max()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
