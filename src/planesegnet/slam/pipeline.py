"""``planeseg slam`` as named steps around the core: read frames, register each, write the outputs, evaluate.

    SlamPipeline(reader, out_dir, planes=plane_source("labeller"), gt=None).run() -> report dict

Frames are read and prepared (features, depth maps) one or two ahead in a worker thread, their plane observations
computed in a second and label PNGs written in a third, while the caller's thread registers frames in order. ``report["fps"]`` is the
whole loop's frames per second; ``report["fps_slam"]`` counts only the SLAM part (features, depth maps and
``register_frame``: tracking, association, back end, map), not reading, the plane source or PNG writing;
``report["timing_s"]`` has each stage's seconds.

Outputs (DESIGN.md "SLAM output"): trajectory.txt (TUM, camera-to-world), map.ply (points coloured by map
plane, non-planar points grey), planes.json, labels/<stem>.png (uint16 map ids), report.json (+ trajectory.png
and map.png; ATE/RPE by evo where there is ground truth).
"""
from __future__ import annotations

import re
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..utils.io import write_bytes_atomic, write_image_atomic, write_json_atomic
from .core import PlanarSLAM, SlamParams


class NullVisualizer:
    """Stands in when no live view is asked for, so the loop has no ``if visualize``."""

    def update(self, frame, result) -> None:
        pass

    def close(self) -> None:
        pass


def frame_timestamp(frame, index: int) -> float:
    """The dataset's timestamp, else the number in the frame's name (frame-000042 -> 42), else the index."""
    if frame.timestamp is not None:
        return float(frame.timestamp)
    m = re.findall(r"\d+(?:\.\d+)?", frame.name)
    return float(m[-1]) if m else float(index)


class SlamPipeline:
    def __init__(self, reader, out_dir, *, planes=None, params: SlamParams | None = None, gt=None,
                 progress: bool = True, visualizer=None, limit: int | None = None, prefetch: int = 2):
        self.reader = reader
        self.out = Path(out_dir)
        self.slam = PlanarSLAM(planes, params)
        self.planes_kind = getattr(planes, "name", "none")
        self.gt = gt  # (timestamps, poses) or None: then the reader's own poses, where it has them
        self.progress = progress
        self.visualizer = visualizer or NullVisualizer()
        self.n = len(reader) if limit is None else min(limit, len(reader))
        self.names: list[str] = []
        self.timestamps: list[float] = []
        self.statuses: list[str] = []
        self.reader_gt: dict[int, np.ndarray] = {}
        self.label_ids: dict[str, tuple] = {}  # frame name -> the map ids in its label PNG
        self.seconds = 0.0
        self.prefetch = prefetch
        # seconds per stage, summed over frames, each in its own thread: read, planes (the plane source), features
        # (ORB + depth maps), slam (register_frame: tracking, association, back end, map), write (label PNGs),
        # wait (the registering thread waiting for the worker)
        self.timing = dict.fromkeys(("read", "planes", "features", "slam", "write", "wait"), 0.0)

    # ------------------------------------------------------------------ steps
    def run(self) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        self._run_pipeline()
        self._relabel_merged()
        poses = self.slam.trajectory()
        self.slam.map.rebuild(self.slam.keyframe_poses())
        self._write_trajectory(poses)
        self._write_map()
        self._write_planes()
        report = self._report(poses)
        report.update(self._run_evaluation(poses))
        write_json_atomic(self.out / "report.json", report, indent=2)
        return report

    def _load(self, i: int, planes_pool):
        """Worker-thread part of frame i: read it, hand it to the plane source's thread, prepare its features."""
        t0 = time.perf_counter()
        frame = self.reader[i]
        t1 = time.perf_counter()
        planes = planes_pool.submit(self.slam.observe, frame)
        prepared = self.slam.prepare(frame, with_planes=False)
        return frame, prepared, planes, t1 - t0, time.perf_counter() - t1

    def _run_pipeline(self) -> None:
        """Four threads: a worker reads the next ``prefetch`` frames and prepares their features, another runs the
        plane source on them, the caller's thread registers them in order (the map's part), a writer saves the
        label PNGs. Frames are registered in order, so the result is the same as a one-thread loop."""
        bar = tqdm(total=self.n, desc=f"slam ({self.planes_kind})", unit="frame", disable=not self.progress)
        timing = self.timing
        start = time.perf_counter()
        with ThreadPoolExecutor(1, thread_name_prefix="slam-prepare") as worker, \
                ThreadPoolExecutor(1, thread_name_prefix="slam-planes") as planes_pool, \
                ThreadPoolExecutor(1, thread_name_prefix="slam-write") as writer:
            ahead = deque(worker.submit(self._load, i, planes_pool) for i in range(min(self.prefetch, self.n)))
            writes = deque()
            try:
                for i in range(self.n):
                    t0 = time.perf_counter()
                    frame, prepared, planes, read_s, features_s = ahead.popleft().result()
                    prepared.observations, planes_s = planes.result()
                    timing["wait"] += time.perf_counter() - t0
                    if i + len(ahead) + 1 < self.n:
                        ahead.append(worker.submit(self._load, i + len(ahead) + 1, planes_pool))
                    timing["read"] += read_s
                    timing["planes"] += planes_s
                    timing["features"] += features_s
                    t0 = time.perf_counter()
                    result = self.slam.register_frame(frame, i, prepared)
                    timing["slam"] += time.perf_counter() - t0
                    self.names.append(frame.name)
                    self.timestamps.append(frame_timestamp(frame, i))
                    self.statuses.append(result.status)
                    if frame.pose is not None:
                        self.reader_gt[i] = frame.pose
                    if result.labels is not None:
                        self.label_ids[frame.name] = result.ids
                        writes.append(writer.submit(self._write_labels, frame.name, result.labels))
                    while writes and writes[0].done():
                        writes.popleft().result()  # re-raises a failed write here
                    self.visualizer.update(frame, result)
                    bar.update(1)
                    elapsed = time.perf_counter() - start
                    bar.set_postfix(fps=f"{(i + 1) / elapsed:.1f}", planes=len(self.slam.map.planes),
                                    kf=len(self.slam.keyframes), refresh=False)
                while writes:
                    writes.popleft().result()
            finally:
                for f in ahead:
                    f.cancel()
                for f in ahead:  # the worker may be inside one: let it end before the pools close
                    if not f.cancelled():
                        f.exception()
                self.seconds = time.perf_counter() - start
                bar.close()
                self.visualizer.close()

    def _write_labels(self, name: str, labels: np.ndarray) -> None:
        t0 = time.perf_counter()
        write_image_atomic(self.out / "labels" / f"{name}.png", labels, compress_level=1)
        self.timing["write"] += time.perf_counter() - t0

    def _relabel_merged(self) -> None:
        """Label PNGs written before two map planes were merged carry the retired id: rewrite those frames with
        the id it was merged into, so every frame names one physical plane by one id."""
        merged = self.slam.map.merged
        if not merged:
            return
        from PIL import Image

        lut = np.arange(max(self.slam.map.by_id) + 1, dtype=np.uint16)  # by_id: every id ever made
        lut[list(merged)] = list(merged.values())
        for name, ids in self.label_ids.items():
            if any(i in merged for i in ids):
                path = self.out / "labels" / f"{name}.png"
                self._write_labels(name, lut[np.asarray(Image.open(path))])

    def _write_trajectory(self, poses) -> None:
        from scipy.spatial.transform import Rotation

        lines = ["# timestamp tx ty tz qx qy qz qw (camera-to-world), planeseg slam"]
        for i, T in poses:
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            lines.append(f"{self.timestamps[i]:.6f} " + " ".join(f"{v:.7f}" for v in (*T[:3, 3], *q)))
        write_bytes_atomic(self.out / "trajectory.txt", ("\n".join(lines) + "\n").encode())

    def _map_points(self):
        from ..visualize import palette

        lms = self.slam.map.planes
        colours = palette(max(len(lms), 1))
        pts, cols = [], []
        for lm in lms:
            pts.append(lm.points)
            cols.append(np.broadcast_to(np.asarray(colours[(lm.id - 1) % len(colours)], np.uint8),
                                        lm.points.shape).copy())
        other, _ = self.slam.map.other_points(self.slam.keyframe_poses())
        pts.append(other)
        cols.append(np.full(other.shape, 160, np.uint8))
        return np.concatenate(pts) if pts else np.zeros((0, 3)), np.concatenate(cols) if cols else \
            np.zeros((0, 3), np.uint8)

    def _write_map(self) -> None:
        pts, cols = self._map_points()
        header = ("ply\nformat binary_little_endian 1.0\n"
                  f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\n"
                  "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n").encode()
        rec = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"),
                                        ("b", "u1")])
        rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        rec["r"], rec["g"], rec["b"] = cols[:, 0], cols[:, 1], cols[:, 2]
        write_bytes_atomic(self.out / "map.ply", header + rec.tobytes())
        from .evaluation import plot_map

        plot_map(self.out / "map.png", pts, cols, [T for _, T in self.slam.trajectory()],
                 title=f"map, top view ({len(self.slam.map.planes)} planes)")

    def _write_planes(self) -> None:
        rows = [{"id": lm.id, "plane": [round(float(v), 6) for v in lm.plane], "observations": lm.observations,
                 "extent": lm.extent(self.slam.map.voxel_m)} for lm in self.slam.map.planes]
        write_json_atomic(self.out / "planes.json", rows, indent=1)

    def _gaps(self) -> list[dict]:
        gaps, start = [], None
        for i, s in enumerate(self.statuses + ["end"]):
            lost = s in ("lost", "no depth", "no image")
            if lost and start is None:
                start = i
            if not lost and start is not None:
                reasons = sorted(set(self.statuses[start:i]))
                gaps.append({"first": self.names[start], "last": self.names[i - 1], "frames": i - start,
                             "reason": ", ".join(reasons)})
                start = None
        return gaps

    def _report(self, poses) -> dict:
        counts = {}
        for s in self.statuses:
            counts[s] = counts.get(s, 0) + 1
        t = self.timing
        slam_s = t["features"] + t["slam"]
        return {"frames": self.n, "frames_tracked": len(poses), "fps": round(self.n / max(self.seconds, 1e-9), 2),
                "seconds": round(self.seconds, 2),
                "fps_slam": round(self.n / max(slam_s, 1e-9), 2),
                "timing_s": {k: round(v, 3) for k, v in t.items()}, "planes_source": self.planes_kind,
                "keyframes": len(self.slam.keyframes), "map_planes": len(self.slam.map.planes),
                "status_counts": counts, "gaps": self._gaps(),
                "ate_rmse_m": None, "rpe_rmse_m": None}

    def _run_evaluation(self, poses) -> dict:
        from .evaluation import evaluate, plot_trajectories

        if self.gt is not None:
            gt_times, gt_poses = self.gt
        elif self.reader_gt:
            idx = sorted(self.reader_gt)
            gt_times, gt_poses = [self.timestamps[i] for i in idx], [self.reader_gt[i] for i in idx]
        else:
            return {}
        metrics, est, ref = evaluate([self.timestamps[i] for i, _ in poses], [T for _, T in poses],
                                     gt_times, gt_poses)
        plot_trajectories(self.out / "trajectory.png", est, ref,
                          title=f"ATE RMSE {metrics['ate_rmse_m'] * 100:.2f} cm ({self.planes_kind} planes)")
        return metrics


def summary_line(report: dict) -> str:
    ate = report.get("ate_rmse_m")
    gaps = report.get("gaps", [])
    return (f"{report['frames_tracked']}/{report['frames']} frames tracked, {report['keyframes']} keyframes, "
            f"{report['map_planes']} map planes, {report['fps']:.1f} frames/s"
            + (f", ATE RMSE {ate * 100:.2f} cm, RPE RMSE {report['rpe_rmse_m'] * 100:.2f} cm" if ate is not None
               else "")
            + (f"; {len(gaps)} gap(s): " + "; ".join(f"{g['first']}..{g['last']} ({g['frames']}, {g['reason']})"
                                                   for g in gaps[:5]) if gaps else ""))


__all__ = ["SlamPipeline", "NullVisualizer", "frame_timestamp", "summary_line"]
