"""Sequence readers with poses and time: 7-Scenes (on its real frames in ../shared/data/sequences, skipped where
absent, and on hand-made folders) and TUM's ground-truth association (on a hand-made groundtruth.txt)."""
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from conftest import REPO
from planesegnet.data.rgbd import detect_format, open_rgbd
from planesegnet.data.rgbd_7scenes import COLOUR_INTRINSICS, NOMINAL_DEPTH_INTRINSICS, SevenScenesReader
from planesegnet.data.rgbd_tum import nearest_within
from planesegnet.errors import InputError

SEQUENCES = Path(os.environ.get("PLANESEG_SEQUENCES", REPO.parent / "shared" / "data" / "sequences"))


def sequence_dir(name: str) -> Path:
    p = SEQUENCES / name
    if not p.is_dir():
        pytest.skip(f"sequence folder {p} is absent")
    return p


# ---------------------------------------------------------------------------------------------- 7-Scenes
def _fake_7scenes(root: Path, n: int = 2, *, intrinsics: bool = False) -> Path:
    root.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for k in range(0, 2 * n, 2):
        Image.fromarray(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)).save(root / f"frame-{k:06d}.color.png")
        raw = np.full((480, 640), 2000, np.uint16)
        raw[:10] = 65535  # invalid
        raw[-10:] = 0     # invalid too
        Image.fromarray(raw).save(root / f"frame-{k:06d}.depth.png")
        T = np.eye(4)
        T[:3, 3] = (k, 0.5, -1.0)
        np.savetxt(root / f"frame-{k:06d}.pose.txt", T)
    if intrinsics:
        np.savetxt(root / "camera-intrinsics.txt", [[580.0, 0, 321], [0, 581, 239], [0, 0, 1]])
    return root


def test_7scenes_invalid_depth_values_and_poses(tmp_path):
    root = _fake_7scenes(tmp_path / "seq-01")
    assert detect_format(root) == "7scenes"
    raw_reader = open_rgbd(root, register=False)
    assert raw_reader.names == ["frame-000000", "frame-000002"] and raw_reader.timestamps == [0.0, 2.0]
    frame = raw_reader[1]
    assert frame.intrinsics == NOMINAL_DEPTH_INTRINSICS  # no camera-intrinsics.txt: the nominal values
    assert frame.timestamp == 2.0 and frame.rgb_path.name == "frame-000002.color.png"
    assert (frame.depth[:10] == 0).all() and (frame.depth[-10:] == 0).all()  # 65535 and 0 are both missing
    assert np.allclose(frame.depth[10:-10], 2.0)
    assert np.allclose(frame.pose[:3, 3], [2, 0.5, -1]) and np.allclose(frame.pose[:3, :3], np.eye(3))
    # registered: a fronto-parallel wall at 2 m stays at 2 m, in the colour camera's intrinsics
    reg = open_rgbd(root)[1]
    assert reg.intrinsics == COLOUR_INTRINSICS
    valid = reg.depth[reg.depth > 0]
    assert np.allclose(valid, 2.0)
    # the colour camera sees more than the depth camera (focal 527 < 585): its left/right border has no depth
    assert (reg.depth[:, :20] == 0).all() and (reg.depth[:, -20:] == 0).all() and (reg.depth[240, 60:580] > 0).all()


def test_7scenes_intrinsics_file_and_colour_jpg(tmp_path):
    root = _fake_7scenes(tmp_path / "seq", n=1, intrinsics=True)
    png = root / "frame-000000.color.png"
    Image.open(png).save(root / "frame-000000.color.jpg", quality=95)
    png.unlink()
    frame = open_rgbd(root, "7scenes", register=False)[0]
    assert (frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx, frame.intrinsics.cy) == (580, 581, 321, 239)
    assert frame.rgb_path.suffix == ".jpg" and frame.rgb.shape == (480, 640, 3)


def test_7scenes_bad_folders_give_one_line_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="not a 7-Scenes sequence") as e:
        open_rgbd(empty, "7scenes")
    assert "\n" not in str(e.value)
    root = _fake_7scenes(tmp_path / "seq")
    (root / "frame-000002.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(InputError, match=r"frame-000002.pose.txt: expected 16 numbers") as e:
        open_rgbd(root)[1]
    assert "\n" not in str(e.value)
    np.savetxt(root / "frame-000002.pose.txt", np.full((4, 4), np.nan))
    assert open_rgbd(root)[1].pose is None  # a lost track
    (root / "camera-intrinsics.txt").write_text("585 0 320\n0 585\n")
    with pytest.raises(InputError, match="camera-intrinsics.txt: expected a 3x3 matrix"):
        open_rgbd(root)
    (root / "camera-intrinsics.txt").unlink()
    Image.fromarray(np.zeros((240, 320), np.uint16)).save(root / "frame-000000.depth.png")
    (root / "frame-000000.color.png").unlink()  # no colour: the depth size itself is checked
    with pytest.raises(InputError, match="frame-000000.depth.png: depth is 320x240"):
        open_rgbd(root)[0]


def _edge_alignment(frame) -> float:
    """Mean normalised colour gradient at the foreground side of depth jumps (> 5 %): high when the depth
    edges lie on colour edges."""
    grey = cv2.GaussianBlur(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.0)
    mag = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    mag /= np.percentile(mag, 99)
    d = frame.depth
    edge = np.zeros(d.shape, bool)
    for shift in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        nb = np.roll(d, shift, (0, 1))
        edge |= (d > 0) & (nb > 0) & (nb - d > 0.05 * d)
    edge[:3], edge[-3:], edge[:, :3], edge[:, -3:] = False, False, False, False
    return float(mag[edge].mean())


def test_7scenes_real_sequence_poses_and_registration():
    src = sequence_dir("7scenes_redkitchen")
    assert detect_format(src) == "7scenes"
    reader = open_rgbd(src)
    assert isinstance(reader, SevenScenesReader) and len(reader) == 500  # every 2nd frame of 1,000 (PROVENANCE)
    assert reader.names[:2] == ["frame-000000", "frame-000002"] and reader.timestamps[-1] == 998.0
    raw_reader = open_rgbd(src, register=False)
    for i in (0, 117, 499):  # frame-000234 (index 117) is one of the 28 files that use 65535 (the rest use 0)
        frame = reader[i]
        R, t = frame.pose[:3, :3], frame.pose[:3, 3]
        # orthonormal to rounding (the reader projects the file's matrix onto the rotations)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
        file_pose = np.loadtxt(src / f"{frame.name}.pose.txt")
        # the projection moves the rotation by about the file's own deviation from orthonormal (<= 4e-4)
        assert np.allclose(frame.pose[:3, :3], file_pose[:3, :3], atol=1e-3) and np.allclose(t, file_pose[:3, 3])
        raw = np.asarray(Image.open(src / f"{frame.name}.depth.png"))
        unregistered = raw_reader[i].depth
        assert (unregistered[(raw == 0) | (raw == 65535)] == 0).all()
        assert np.allclose(unregistered[(raw > 0) & (raw < 65535)], raw[(raw > 0) & (raw < 65535)] / 1000.0)
        assert frame.depth.max() <= unregistered.max()  # registration moves depths, never invents 65 m ones
    assert (np.asarray(Image.open(src / "frame-000234.depth.png")) == 65535).any()
    # registration: depth edges land on colour edges; measured 0.18 raw vs 0.35 registered over 50 frames,
    # so a 1.3x margin on three frames is far from both noise and the measured effect
    frames = (0, 200, 400)
    registered = np.mean([_edge_alignment(reader[i]) for i in frames])
    unregistered = np.mean([_edge_alignment(raw_reader[i]) for i in frames])
    assert registered > 1.3 * unregistered


# ---------------------------------------------------------------------------------------------- TUM poses
def _tum_folder(tmp_path: Path) -> Path:
    root = tmp_path / "rgbd_dataset_freiburg1_test"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_t = [10.000, 10.033, 10.500, 10.533]
    for t in rgb_t:
        Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(root / "rgb" / f"{t:.6f}.png")
        Image.fromarray(np.full((48, 64), 5000, np.uint16)).save(root / "depth" / f"{t + 0.004:.6f}.png")
    (root / "rgb.txt").write_text("# timestamp filename\n" + "".join(f"{t:.6f} rgb/{t:.6f}.png\n" for t in rgb_t))
    (root / "depth.txt").write_text("".join(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png\n" for t in rgb_t))
    # mocap rows: 10.005 (nearest to 10.000), 10.020 (nearest to 10.033, 13 ms), a gap, then 10.540 only
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n"
                                          "10.005 1 0 0 0 0 0 1\n"
                                          "10.020 2 0 0 0 0 0 1\n"
                                          "10.540 3 0 0 0 0 0.7071068 0.7071068\n")
    return root


def test_tum_pose_is_nearest_groundtruth_row_of_the_colour_time(tmp_path):
    root = _tum_folder(tmp_path)
    reader = open_rgbd(root, intrinsics=(50, 50, 32, 24))
    assert reader.timestamps == pytest.approx([10.000, 10.033, 10.500, 10.533])  # colour times
    assert reader.depth_timestamps == pytest.approx([10.004, 10.037, 10.504, 10.537])
    xs = [None if p is None else p[0, 3] for p in reader.poses]
    # 10.500 is 40 ms from the nearest row (gap > 20 ms): no pose; 10.533 is 7 ms from 10.540
    assert xs == [1.0, 2.0, None, 3.0]
    frame = reader[3]
    assert frame.timestamp == pytest.approx(10.533)
    assert np.allclose(frame.pose[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    assert reader[2].pose is None
    # a tighter gap drops the 13 ms match
    tight = open_rgbd(root, intrinsics=(50, 50, 32, 24), max_pose_gap_s=0.01)
    assert [p is not None for p in tight.poses] == [True, False, False, True]


def test_tum_bad_groundtruth_row_is_named(tmp_path):
    root = _tum_folder(tmp_path)
    (root / "groundtruth.txt").write_text("10.0 1 0 0 0 0 0 1\n10.1 1 2 3\n")
    with pytest.raises(InputError, match=r"groundtruth.txt: ground-truth row 2 has 4 fields") as e:
        open_rgbd(root, intrinsics=(50, 50, 32, 24))
    assert "\n" not in str(e.value)


def test_nearest_within_shares_reference_rows():
    # several frames may take the same 100 Hz mocap row; ties go to the earlier row; unsorted reference times
    assert nearest_within([0.0, 0.004, 0.005, 0.5], [0.01, 0.0, 0.9], 0.02) == [(0, 1), (1, 1), (2, 1)]
    assert nearest_within([1.0], [], 0.02) == [] and nearest_within([], [1.0], 0.02) == []
    assert nearest_within([5.0, -5.0], [1.0], 10) == [(0, 0), (1, 0)]  # one reference row


def test_real_tum_fr1_rpy_poses():
    src = sequence_dir("tum_fr1_rpy")
    reader = open_rgbd(src)
    assert len(reader) == 362
    has_pose = [p is not None for p in reader.poses]
    # the motion capture has a gap near t = 1305031244.9 (two frames without a row within 20 ms)
    assert sum(has_pose) >= 355
    gt = np.loadtxt(src / "groundtruth.txt")
    i = has_pose.index(True)
    j = np.argmin(np.abs(gt[:, 0] - reader.timestamps[i]))
    assert abs(gt[j, 0] - reader.timestamps[i]) <= 0.02
    assert np.allclose(reader[i].pose[:3, 3], gt[j, 1:4])


W, H, F = 128, 96, 100.0


def _spin(t, omega=10.0):
    """Camera-to-world rotation of a camera turning about its y axis at ``omega`` rad/s (0 at t = 10.04)."""
    a = omega * (t - 10.04)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _render(t):
    """Depth (m) at time t: a 0.6 m square 2 m ahead of the origin in front of a wall at 3 m."""
    v, u = np.mgrid[:H, :W]
    rays = np.stack([(u - 63.5) / F, (v - 47.5) / F, np.ones((H, W))], -1)
    d_world = rays @ _spin(t).T
    s_square = 2.0 / d_world[..., 2]
    hit = (np.abs(s_square * d_world[..., 0]) < 0.3) & (np.abs(s_square * d_world[..., 1]) < 0.3)
    return np.where(hit, s_square, 3.0 / d_world[..., 2])  # camera-frame z = s (the ray's z is 1)


def _rotating_camera_folder(tmp_path: Path) -> Path:
    """TUM layout: colour at t = 10.04, depth stamped 10.058 but taken at 10.048 (stamp - 10 ms), mocap at 100 Hz."""
    root = tmp_path / "rgbd_dataset_freiburg1_spin"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    Image.fromarray(np.round(_render(10.048) * 5000).astype(np.uint16)).save(root / "depth" / "10.058000.png")
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(root / "rgb" / "10.040000.png")
    (root / "rgb.txt").write_text("10.040000 rgb/10.040000.png\n")
    (root / "depth.txt").write_text("10.058000 depth/10.058000.png\n")
    rows = []
    for k in range(11):
        t = 10.0 + 0.01 * k
        a = 10.0 * (t - 10.04)
        rows.append(f"{t:.4f} 0 0 0 0 {np.sin(a / 2):.9f} 0 {np.cos(a / 2):.9f}\n")
    (root / "groundtruth.txt").write_text("".join(rows))
    (root / "intrinsics.json").write_text(json.dumps({"fx": F, "fy": F, "cx": 63.5, "cy": 47.5, "width": W,
                                                      "height": H}))
    return root


def test_tum_sync_depth_moves_depth_to_the_colour_time(tmp_path):
    root = _rotating_camera_folder(tmp_path)
    truth = _render(10.04)  # what a depth camera at the colour image's time would have seen
    near = truth < 2.5

    def agreement(depth):
        """share of the square's true pixels (at the colour time) where the depth map shows the square"""
        return float(((depth > 0) & (depth < 2.5))[near].mean())

    raw = open_rgbd(root)[0]
    synced_reader = open_rgbd(root, sync_depth=True, depth_time_offset_s=-0.01)
    synced = synced_reader[0]
    # 8 ms at 10 rad/s = 0.08 rad = ~8 px of a ~30 px square: the raw depth misses a quarter of it; the sync
    # puts it back up to the z-buffer's nearest-pixel rounding and the re-projection's holes (a pixel column)
    assert agreement(raw.depth) < 0.8
    assert agreement(synced.depth) > 0.95
    both = (synced.depth > 0) & (truth > 0)
    assert np.median(np.abs(synced.depth[both] - truth[both])) < 0.01
    assert np.allclose(synced_reader.depth_motion[0][:3, 3], 0, atol=1e-9)
    assert synced.timestamp == pytest.approx(10.04)
    (root / "groundtruth.txt").unlink()
    with pytest.raises(InputError, match="sync_depth needs the ground-truth"):
        open_rgbd(root, sync_depth=True)


def test_interpolate_pose_slerp_and_gaps():
    from planesegnet.data.rgbd_tum import interpolate_pose

    def row(t, angle, x):
        return [t, x, 0, 0, 0, 0, np.sin(angle / 2), np.cos(angle / 2)]  # rotation about z

    traj = np.array([row(0.0, 0.0, 0.0), row(0.01, 0.2, 1.0), row(0.5, 0.4, 2.0)])
    T = interpolate_pose(traj, 0.0025)
    assert np.allclose(T[:3, 3], [0.25, 0, 0])
    assert np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(0.05)  # a quarter of the way in angle too
    assert interpolate_pose(traj, 0.2) is None      # between rows 0.49 s apart: a gap in the capture
    assert interpolate_pose(traj, -0.1) is None and interpolate_pose(traj, 0.6) is None
    assert np.allclose(interpolate_pose(traj, 0.0), np.eye(4))


def test_7scenes_registration_keeps_slanted_planes_smooth():
    """A slanted plane seen by the depth camera, registered into the colour camera, must be that plane seen by
    the colour camera: the z-buffer alone leaves a nearest-pixel saw-tooth (measured p99 10 mm here), the
    interpolation removes it (p99 0.03 mm; bilinear depth is exact up to the 1/Z curvature within a pixel)."""
    from planesegnet.data.rgbd import reproject_depth
    from planesegnet.data.rgbd_7scenes import DEPTH_TO_COLOUR_T, register_depth

    n = np.array([0.0, -0.8, -0.6])
    n /= np.linalg.norm(n)

    def plane_depth(k, origin_shift):
        v, u = np.mgrid[:480, :640]
        rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones((480, 640))], -1)
        z = -(1.5 - n @ np.asarray(origin_shift)) / (rays @ n)  # n·X + 1.5 = 0 in a frame shifted by t
        return np.where((z > 0) & (z < 8), z, 0).astype(np.float32)

    src = plane_depth(NOMINAL_DEPTH_INTRINSICS, (0, 0, 0))
    truth = plane_depth(COLOUR_INTRINSICS, DEPTH_TO_COLOUR_T)
    registered = register_depth(src, NOMINAL_DEPTH_INTRINSICS, COLOUR_INTRINSICS, DEPTH_TO_COLOUR_T)
    zbuffer = reproject_depth(src, NOMINAL_DEPTH_INTRINSICS, COLOUR_INTRINSICS, np.eye(3), np.asarray(DEPTH_TO_COLOUR_T))
    both = (registered > 0) & (truth > 0)
    assert both.sum() > 0.75 * (truth > 0).sum()
    err = np.abs(registered[both] - truth[both])
    assert np.percentile(err, 99) < 5e-4
    assert np.percentile(np.abs(zbuffer[both] - truth[both]), 99) > 5e-3
