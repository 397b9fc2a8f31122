"""Planar SLAM on the real sequences: ATE / RPE (evo) for --planes none, labeller and network, with Open3D's
RGB-D odometry (frame to frame, hybrid photometric + geometric term) as the anchor in the same run.

    .venv/bin/python bench/bench_slam.py                         # both sequences, all modes, Markdown table
    .venv/bin/python bench/bench_slam.py --sequences tum_fr1_rpy --modes none labeller --json
    .venv/bin/python bench/bench_slam.py --limit 100             # a quick look
    .venv/bin/python bench/bench_slam.py --modes none --set extra_links=3 keyframe_rotation_deg=15  # SlamParams

Sequences are read from ../shared/data/sequences (override with --root), each once into memory (the 7-Scenes
reader registers depth to colour at ~0.3-0.6 s a frame; its ms/frame is printed), so every mode runs on the same
decoded frames. Per mode: "fps slam" is the SLAM part alone (ORB features, depth maps, tracking, association,
back end, map: report.json's fps_slam), "planes ms" the plane source per frame (labeller or network), "fps" the
whole `planeseg slam` loop from memory (threads: features, planes, registering, PNG writing) on the threads given
by --threads; Open3D's fps is its odometry alone. Open3D is optional (`make open3d`); without it the anchor row
is left out.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet.data.rgbd import open_rgbd  # noqa: E402
from planesegnet.slam.core import SlamParams  # noqa: E402
from planesegnet.slam.evaluation import evaluate  # noqa: E402
from planesegnet.slam.pipeline import SlamPipeline, frame_timestamp  # noqa: E402
from planesegnet.slam.planes import plane_source  # noqa: E402

ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "sequences"
SEQUENCES = ("tum_fr1_rpy", "7scenes_redkitchen")


class CachedReader:
    """A reader's frames decoded once (``open_rgbd`` readers decode, and 7-Scenes registers, on every access)."""

    def __init__(self, reader, limit):
        n = len(reader) if limit is None else min(limit, len(reader))
        t0 = time.perf_counter()
        self.frames = [reader[i] for i in range(n)]
        self.read_ms = 1000 * (time.perf_counter() - t0) / max(n, 1)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i):
        return self.frames[i]


def slam_params(settings) -> SlamParams:
    """SlamParams with ``name=value`` overrides (dotted for the parts: ``planes.min_inlier_fraction=0.7``,
    ``merge=None``); values are Python literals."""
    import ast

    params = SlamParams()
    for item in settings or []:
        name, _, value = item.partition("=")
        *path, field = name.split(".")
        obj = params
        for part in path:
            obj = getattr(obj, part)
        if not hasattr(obj, field):
            raise SystemExit(f"bench_slam: --set {item}: {type(obj).__name__} has no field {field!r}")
        setattr(obj, field, ast.literal_eval(value))
    return params


def run_slam(reader, mode: str, limit, model=None, params=None) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_slam_") as out:
        pl = plane_source(mode, model, params.planes if params else None)
        report = SlamPipeline(reader, out, planes=pl, params=params, progress=False, limit=limit).run()
    return {k: report.get(k) for k in ("ate_rmse_m", "rpe_rmse_m", "rpe_rmse_deg", "fps", "fps_slam", "frames",
                                       "frames_tracked", "keyframes", "map_planes", "timing_s")} | \
        {"gaps": len(report["gaps"]), "planes_ms": round(1000 * report["timing_s"]["planes"] / report["frames"], 1)}


def run_open3d(reader, limit) -> dict:
    import open3d as o3d

    n = len(reader) if limit is None else min(limit, len(reader))
    option = o3d.pipelines.odometry.OdometryOption()
    jacobian = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    prev = None
    pose = np.eye(4)
    times, poses, gt_times, gt_poses = [], [], [], []
    seconds = 0.0
    for i in range(n):
        frame = reader[i]
        ts = frame_timestamp(frame, i)
        if frame.pose is not None:
            gt_times.append(ts)
            gt_poses.append(frame.pose)
        k = frame.intrinsics
        t0 = time.perf_counter()
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(frame.rgb)), o3d.geometry.Image(frame.depth.astype(np.float32)),
            depth_scale=1.0, depth_trunc=4.0, convert_rgb_to_intensity=True)
        cam = o3d.camera.PinholeCameraIntrinsic(k.width, k.height, k.fx, k.fy, k.cx, k.cy)
        if prev is not None:
            ok, T_prev_cur, _ = o3d.pipelines.odometry.compute_rgbd_odometry(rgbd, prev, cam, np.eye(4), jacobian,
                                                                             option)
            # Open3D returns the transform taking the source (current) frame into the target (previous)
            pose = pose @ (T_prev_cur if ok else np.eye(4))
        seconds += time.perf_counter() - t0
        prev = rgbd
        times.append(ts)
        poses.append(pose.copy())
    metrics, _, _ = evaluate(times, poses, gt_times, gt_poses)
    return {**metrics, "fps": round(n / seconds, 2), "frames": n, "frames_tracked": n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES))
    ap.add_argument("--modes", nargs="+", default=["none", "labeller", "network", "open3d"])
    ap.add_argument("--model", default=None, help="model file for the network mode (default: bundled)")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--set", nargs="+", metavar="NAME=VALUE", help="SlamParams overrides, e.g. extra_links=3")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    params = slam_params(args.set)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import cv2
    import torch

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    rows = []
    for name in args.sequences:
        folder = args.root / name
        if not folder.is_dir():
            print(f"skip {name}: {folder} missing", file=sys.stderr)
            continue
        reader = CachedReader(open_rgbd(folder), args.limit)
        print(f"{name}: {len(reader)} frames read, {reader.read_ms:.0f} ms/frame", file=sys.stderr, flush=True)
        for mode in args.modes:
            try:
                r = run_open3d(reader, args.limit) if mode == "open3d" else run_slam(reader, mode, args.limit,
                                                                                     args.model, params)
            except ImportError as e:
                print(f"skip {mode}: {e}", file=sys.stderr)
                continue
            rows.append({"sequence": name, "mode": mode, "read_ms": round(reader.read_ms, 1),
                         "load1": round(os.getloadavg()[0], 1), **r})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| sequence | planes | ATE RMSE (cm) | RPE RMSE (cm/frame) | RPE (deg/frame) | tracked | keyframes | "
          "map planes | fps slam | planes ms | fps |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        mode = "Open3D RGB-D odometry (anchor)" if r["mode"] == "open3d" else r["mode"]
        slam = f"{r['fps_slam']:.1f}" if r.get("fps_slam") else "-"
        planes = f"{r['planes_ms']:.0f}" if r.get("planes_ms") else "-"
        print(f"| {r['sequence']} | {mode} | {r['ate_rmse_m'] * 100:.2f} | {r['rpe_rmse_m'] * 100:.2f} | "
              f"{r['rpe_rmse_deg']:.2f} | {r['frames_tracked']}/{r['frames']} | {r.get('keyframes', '-')} | "
              f"{r.get('map_planes', '-')} | {slam} | {planes} | {r['fps']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
