"""TUM RGB-D benchmark sequences (Sturm et al., IROS 2012).

Layout: ``rgb.txt`` and ``depth.txt`` ("timestamp path" per line, '#' comments), the images they name
(640×480; depth uint16 with metres = raw / 5000, 0 = missing, registered to the RGB camera), and optionally
``groundtruth.txt`` ("timestamp tx ty tz qx qy qz qw", camera-to-world).

Depth and RGB frames are associated one-to-one by nearest timestamp within ``max_time_difference_s``
(as TUM's associate.py does). A frame's ``timestamp`` is its colour image's (``depth_timestamps`` has the
depth's); its ``pose`` is the ``groundtruth.txt`` row nearest that time if within ``max_pose_gap_s``
(default 20 ms; the motion capture runs at 100 Hz), else None.

``sync_depth=True`` (``planeseg label --sync-depth``) moves each depth map to its colour image's time: the
camera motion between the two (from ``groundtruth.txt``, interpolated, with the depth taken at its stamp +
``depth_time_offset_s``) is undone by re-projecting the depth. In fast motion (fr1_rpy) colour and depth are up
to 20 ms apart and depth edges sit a median 2-3.5 px off the colour edges; labels made from the synced depth
fall on the colour image. It uses the ground truth, so it is for labelling, never for SLAM input. Intrinsics: the per-camera calibration ``fr1``/``fr2``/``fr3`` given by
``camera=``, else an ``intrinsics.json`` in the folder, else the ``freiburgN`` / ``frN`` in the folder name.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError
from ..utils.io import read_depth_png, read_rgb
from .rgbd import (Intrinsics, RGBDFrame, RGBDReader, load_intrinsics_json, quaternion_pose, reproject_depth,
                   safe_stem)

TUM_DEPTH_SCALE = 5000.0
#: a TUM depth map is taken this long after its time stamp relative to the colour image's (seconds): the
#: offset that best aligns depth edges with colour edges once the ground-truth motion between the two times is
#: undone (fr1_rpy, bench/tum_depth_sync.py: mean colour gradient at depth edges 0.265 -> 0.319)
DEPTH_TIME_OFFSET_S = -0.0175
# TUM's published RGB calibrations (fx, fy, cx, cy) at 640×480; the depth is registered to these
TUM_INTRINSICS = {
    "fr1": Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480),
    "fr2": Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480),
    "fr3": Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480),
}


def read_tum_list(path: Path) -> list[tuple[float, list[str]]]:
    """A TUM list file -> [(timestamp, [fields...])], skipping comments and blank lines."""
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            rows.append((float(parts[0]), parts[1:]))
        except (ValueError, IndexError):
            raise InputError(f"{path}:{lineno}: expected 'timestamp ...', got {line!r}") from None
    return rows


def associate(t_a: np.ndarray, t_b: np.ndarray, max_difference: float) -> list[tuple[int, int]]:
    """One-to-one nearest-timestamp association: pairs (i, j) with |t_a[i] - t_b[j]| < max_difference,
    closest pairs first (each index used once), returned sorted by i."""
    t_a = np.asarray(t_a, np.float64)
    t_b = np.asarray(t_b, np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return []
    order_b = np.argsort(t_b)
    sb = t_b[order_b]
    # candidate partners: the two neighbours of each t_a in the sorted t_b
    pos = np.searchsorted(sb, t_a)
    cand_i, cand_j, diff = [], [], []
    for off in (-1, 0):
        j = np.clip(pos + off, 0, len(sb) - 1)
        d = np.abs(sb[j] - t_a)
        ok = d < max_difference
        cand_i.append(np.nonzero(ok)[0])
        cand_j.append(order_b[j[ok]])
        diff.append(d[ok])
    ci, cj, cd = np.concatenate(cand_i), np.concatenate(cand_j), np.concatenate(diff)
    used_a, used_b, pairs = set(), set(), []
    for k in np.argsort(cd, kind="stable"):
        i, j = int(ci[k]), int(cj[k])
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def nearest_within(t_query, t_ref, max_gap: float) -> list[tuple[int, int]]:
    """For each query time, the index of the nearest reference time if it is within ``max_gap`` (seconds):
    pairs (i, j), sorted by i. Many queries may share a reference (a 100 Hz trajectory against 30 Hz frames)."""
    t_query = np.asarray(t_query, np.float64)
    t_ref = np.asarray(t_ref, np.float64)
    if len(t_query) == 0 or len(t_ref) == 0:
        return []
    order = np.argsort(t_ref, kind="stable")
    s = t_ref[order]
    pos = np.clip(np.searchsorted(s, t_query), 1, max(len(s) - 1, 1))
    left = np.clip(pos - 1, 0, len(s) - 1)
    right = np.clip(pos, 0, len(s) - 1)
    pick = np.where(np.abs(s[left] - t_query) <= np.abs(s[right] - t_query), left, right)
    gap = np.abs(s[pick] - t_query)
    return [(int(i), int(order[pick[i]])) for i in np.nonzero(gap <= max_gap)[0]]


def interpolate_pose(trajectory: np.ndarray, t: float, *, max_gap_s: float = 0.05) -> Optional[np.ndarray]:
    """Camera-to-world (4, 4) at time ``t`` from a trajectory (N, 8) [t, tx, ty, tz, qx, qy, qz, qw] sorted by
    time: linear in translation, spherical-linear in rotation between the two rows around ``t``. None where
    ``t`` is outside the trajectory or those rows are more than ``max_gap_s`` apart (a gap in the capture)."""
    times = trajectory[:, 0]
    j = int(np.searchsorted(times, t))
    if j == 0 or j == len(times):
        if len(times) and abs(times[min(j, len(times) - 1)] - t) < 1e-9:
            return quaternion_pose(*trajectory[min(j, len(times) - 1), 1:8])
        return None
    a, b = trajectory[j - 1], trajectory[j]
    if b[0] - a[0] > max_gap_s:
        return None
    w = (t - a[0]) / (b[0] - a[0]) if b[0] > a[0] else 0.0
    qa, qb = a[4:8] / np.linalg.norm(a[4:8]), b[4:8] / np.linalg.norm(b[4:8])
    if np.dot(qa, qb) < 0:  # the shorter way round
        qb = -qb
    angle = np.arccos(np.clip(np.dot(qa, qb), -1.0, 1.0))
    if angle < 1e-9:
        q = qa
    else:
        q = (np.sin((1 - w) * angle) * qa + np.sin(w * angle) * qb) / np.sin(angle)
    tr = (1 - w) * a[1:4] + w * b[1:4]
    return quaternion_pose(*tr, *q)


def tum_camera_from_name(path: Path) -> Optional[str]:
    """'fr1' / 'fr2' / 'fr3' from a folder name like rgbd_dataset_freiburg1_xyz or fr2_desk, else None."""
    for part in reversed(Path(path).resolve().parts):
        m = re.search(r"(?:freiburg|(?<![a-z])fr)([123])(?![0-9])", part.lower())
        if m:
            return f"fr{m.group(1)}"
    return None


class TUMReader(RGBDReader):
    format = "tum"

    def __init__(self, root, *, camera: Optional[str] = None, intrinsics=None,
                 max_time_difference_s: float = 0.02, max_pose_gap_s: float = 0.02,
                 depth_scale: float = TUM_DEPTH_SCALE, sync_depth: bool = False,
                 depth_time_offset_s: float = DEPTH_TIME_OFFSET_S):
        super().__init__(root)
        root = self.root
        if intrinsics is not None:
            self.intrinsics = Intrinsics.from_any(intrinsics)
        elif camera is not None:
            if camera not in TUM_INTRINSICS:
                raise InputError(f"TUM camera must be one of {', '.join(TUM_INTRINSICS)}, got {camera!r}")
            self.intrinsics = TUM_INTRINSICS[camera]
        elif (root / "intrinsics.json").is_file():
            self.intrinsics, _ = load_intrinsics_json(root / "intrinsics.json")
        else:
            cam = tum_camera_from_name(root)
            if cam is None:
                raise InputError(f"{root}: cannot tell which TUM camera (fr1/fr2/fr3) recorded this; name the "
                                 "folder like rgbd_dataset_freiburg1_xyz, add an intrinsics.json, or pass camera=")
            self.intrinsics = TUM_INTRINSICS[cam]
        self.depth_scale = float(depth_scale)
        rgb_rows = read_tum_list(root / "rgb.txt")
        depth_rows = read_tum_list(root / "depth.txt")
        for rows, f in ((rgb_rows, "rgb.txt"), (depth_rows, "depth.txt")):
            if any(not r[1] for r in rows):
                raise InputError(f"{root / f}: a line has a timestamp but no file name")
        pairs = associate([t for t, _ in depth_rows], [t for t, _ in rgb_rows], max_time_difference_s)
        pairs.sort(key=lambda ij: depth_rows[ij[0]][0])  # frames in time order, whatever the list order
        self.depth_paths = [root / depth_rows[i][1][0] for i, _ in pairs]
        self.rgb_paths = [root / rgb_rows[j][1][0] for _, j in pairs]
        # a frame's time is its colour image's: the labels and the network see the colour image
        self.timestamps = [rgb_rows[j][0] for _, j in pairs]
        self.depth_timestamps = [depth_rows[i][0] for i, _ in pairs]
        self.names = [safe_stem(Path(depth_rows[i][1][0]).stem) for i, _ in pairs]
        if len(set(self.names)) != len(self.names):  # stems should be timestamps; fall back to indices
            self.names = [f"{k:06d}" for k in range(len(pairs))]
        self.poses: list[Optional[np.ndarray]] = [None] * len(pairs)
        gt = root / "groundtruth.txt"
        if gt.is_file():
            rows = read_tum_list(gt)
            bad = [k for k, r in enumerate(rows) if len(r[1]) < 7]
            if bad:
                raise InputError(f"{gt}: ground-truth row {bad[0] + 1} has {len(rows[bad[0]][1]) + 1} fields, "
                                 "expected 'timestamp tx ty tz qx qy qz qw'")
            t_gt = np.array([t for t, _ in rows], np.float64)
            for i, j in nearest_within(self.timestamps, t_gt, max_pose_gap_s):
                self.poses[i] = quaternion_pose(*(float(x) for x in rows[j][1][:7]))
        # sync_depth: per frame, X_colour_cam = motion @ X_depth_cam (None: no ground truth around both times)
        self.depth_motion: list[Optional[np.ndarray]] = [None] * len(pairs)
        if sync_depth:
            if not gt.is_file():
                raise InputError(f"{gt}: sync_depth needs the ground-truth trajectory (no such file)")
            traj = np.array([[t] + [float(x) for x in f[:7]] for t, f in rows], np.float64)
            traj = traj[np.argsort(traj[:, 0], kind="stable")]
            for i in range(len(pairs)):
                p_rgb = interpolate_pose(traj, self.timestamps[i])
                p_depth = interpolate_pose(traj, self.depth_timestamps[i] + depth_time_offset_s)
                if p_rgb is not None and p_depth is not None:
                    self.depth_motion[i] = np.linalg.inv(p_rgb) @ p_depth

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "rgb.txt").is_file() and (root / "depth.txt").is_file()

    def load(self, i: int) -> RGBDFrame:
        depth = read_depth_png(self.depth_paths[i], self.depth_scale)
        rgb = read_rgb(self.rgb_paths[i])
        if rgb.shape[:2] != depth.shape:
            raise InputError(f"{self.rgb_paths[i]}: RGB is {rgb.shape[1]}x{rgb.shape[0]} but "
                             f"{self.depth_paths[i].name} is {depth.shape[1]}x{depth.shape[0]}")
        motion = self.depth_motion[i]
        if motion is not None:
            k = self.intrinsics.with_size(depth.shape[1], depth.shape[0])
            depth = reproject_depth(depth, k, k, motion[:3, :3], motion[:3, 3])
        return RGBDFrame(name=self.names[i], depth=depth, intrinsics=self.intrinsics, rgb=rgb,
                         pose=self.poses[i], timestamp=self.timestamps[i], rgb_path=self.rgb_paths[i],
                         source=str(self.depth_paths[i]))
