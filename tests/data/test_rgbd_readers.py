"""RGB-D readers on the real third-party frames in ../shared/data/real (skipped where absent).

Where a dataset's own folder layout is not among the samples (TUM lists, the NYU raw dump, ScanNet exports,
the NYU .mat), the test builds that layout in a temporary folder from the real frames."""
import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

from conftest import real_dir
from planesegnet.data.rgbd import Intrinsics, RGBDFrame, detect_format, open_rgbd, quaternion_pose
from planesegnet.data.rgbd_nyu import NYU_RGB_INTRINSICS, decode_nyu_pgm, read_pgm
from planesegnet.data.rgbd_tum import TUM_INTRINSICS, associate
from planesegnet.errors import InputError


def _raw16(path):
    return np.asarray(Image.open(path)).astype(np.float64)


# ---------------------------------------------------------------------------------------------- generic
def _generic_from_redwood(tmp_path, n=2):
    src = real_dir("redwood_livingroom1_open3d")
    root = tmp_path / "redwood"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(n):
        shutil.copy(src / "color" / f"{i:05d}.jpg", root / "rgb" / f"{i:05d}.jpg")
        shutil.copy(src / "depth" / f"{i:05d}.png", root / "depth" / f"{i:05d}.png")
    (root / "intrinsics.json").write_text(json.dumps({"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5,
                                                      "width": 640, "height": 480, "depth_scale": 1000}))
    return src, root


def test_generic_reader_on_redwood_frames(tmp_path):
    src, root = _generic_from_redwood(tmp_path)
    assert detect_format(root) == "generic"
    reader = open_rgbd(root)
    assert reader.names == ["00000", "00001"]
    frame = reader[1]
    assert isinstance(frame, RGBDFrame) and frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    raw = _raw16(src / "depth" / "00001.png")
    assert np.allclose(frame.depth, raw / 1000.0)
    valid = frame.depth[frame.depth > 0]
    assert 0.9 < valid.min() and valid.max() < 2.8  # 955..2702 mm per PROVENANCE.md
    assert frame.intrinsics == Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    assert frame.rgb_path == root / "rgb" / "00001.jpg"


def test_generic_reader_errors(tmp_path):
    _, root = _generic_from_redwood(tmp_path, n=1)
    os.remove(root / "intrinsics.json")
    with pytest.raises(InputError, match="intrinsics.json: missing"):
        open_rgbd(root, "generic")
    (root / "intrinsics.json").write_text(json.dumps({"fx": 525, "fy": 525, "cx": 319.5, "depth_scale": 1000}))
    with pytest.raises(InputError, match="missing cy"):
        open_rgbd(root, "generic")
    (root / "intrinsics.json").write_text(json.dumps({"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5,
                                                      "depth_scale": 1000}))
    Image.open(root / "rgb" / "00000.jpg").resize((320, 240)).save(root / "rgb" / "00000.jpg")
    with pytest.raises(InputError, match="RGB is 320x240 but 00000.png is 640x480"):
        open_rgbd(root)[0]
    with pytest.raises(InputError, match="no such file"):
        open_rgbd(tmp_path / "nowhere")


# ---------------------------------------------------------------------------------------------- TUM
def _tum_layout(tmp_path, name="rgbd_dataset_freiburg2_desk"):
    src = real_dir("tum_pair_slambook2")
    root = tmp_path / name
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    stamps = [1311868164.363181, 1311868164.399454]
    for k, t in enumerate(stamps, 1):
        shutil.copy(src / f"{k}.png", root / "rgb" / f"{t + 0.007:.6f}.png")
        shutil.copy(src / f"{k}_depth.png", root / "depth" / f"{t:.6f}.png")
    (root / "rgb.txt").write_text("# color images\n# timestamp filename\n" + "".join(
        f"{t + 0.007:.6f} rgb/{t + 0.007:.6f}.png\n" for t in stamps))
    (root / "depth.txt").write_text("# depth maps\n# timestamp filename\n" + "".join(
        f"{t:.6f} depth/{t:.6f}.png\n" for t in stamps[::-1]))
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n"
                                          f"{stamps[0] - 0.002:.4f} 1.0 2.0 3.0 0 0 0 1\n"
                                          f"{stamps[1] + 0.004:.4f} 1.1 2.0 3.0 0 0 0.7071068 0.7071068\n")
    return src, root


def test_tum_reader_associates_by_timestamp(tmp_path):
    src, root = _tum_layout(tmp_path)
    assert detect_format(root) == "tum"
    reader = open_rgbd(root)
    assert reader.names == ["1311868164.363181", "1311868164.399454"]
    frame = reader[1]
    assert frame.intrinsics == TUM_INTRINSICS["fr2"]
    assert np.allclose(frame.depth, _raw16(src / "2_depth.png") / 5000.0)
    assert frame.rgb_path.name.startswith("1311868164.406")
    assert np.allclose(frame.rgb, np.asarray(Image.open(src / "2.png").convert("RGB")))
    assert frame.depth.max() < 10.6 and (frame.depth == 0).mean() > 0.2  # up to 10.5 m, ~33 % missing
    assert np.allclose(frame.pose[:3, 3], [1.1, 2.0, 3.0])
    assert np.allclose(frame.pose[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)


def test_tum_camera_must_be_known(tmp_path):
    _, root = _tum_layout(tmp_path, name="my_recording")
    with pytest.raises(InputError, match="which TUM camera"):
        open_rgbd(root, "tum")
    assert open_rgbd(root, "tum", camera="fr1")[0].intrinsics == TUM_INTRINSICS["fr1"]
    with pytest.raises(InputError, match="camera must be one of"):
        open_rgbd(root, "tum", camera="fr9")


def test_associate_is_one_to_one():
    pairs = associate([0.0, 0.01, 0.5], [0.004, 0.006, 0.9], 0.02)
    assert pairs == [(0, 0), (1, 1)]


def test_tum_open3d_frame(tmp_path):
    src = real_dir("tum_rgbd_open3d")
    root = tmp_path / "fr3_office"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    shutil.copy(src / "TUM_color.png", root / "rgb" / "1.0.png")
    shutil.copy(src / "TUM_depth.png", root / "depth" / "1.0.png")
    (root / "rgb.txt").write_text("1.0 rgb/1.0.png\n")
    (root / "depth.txt").write_text("1.0 depth/1.0.png\n")
    frame = open_rgbd(root)[0]
    valid = frame.depth[frame.depth > 0]
    assert frame.intrinsics == TUM_INTRINSICS["fr3"]
    assert valid.min() == pytest.approx(7320 / 5000) and valid.max() == pytest.approx(46655 / 5000)


# ---------------------------------------------------------------------------------------------- NYU
def test_nyu_raw_pgm_endianness_trap():
    src = real_dir("nyu_depth_v2_open3d")
    raw, order = read_pgm(src / "NYU_depth.pgm")
    assert order == "little"  # the NYU dump writes little-endian despite the PGM spec
    valid = raw[raw < 2047]
    assert valid.min() >= 839 and valid.max() < 1092 and (raw == 2047).mean() == pytest.approx(0.072, abs=0.01)
    depth, is_disp = decode_nyu_pgm(src / "NYU_depth.pgm")
    assert is_disp and np.median(depth[depth > 0]) == pytest.approx(3.27, abs=0.1)
    mm = real_dir("nyu_depth_v2_slambook2") / "depth" / "1.pgm"
    raw_mm, order_mm = read_pgm(mm)
    assert order_mm == "big"
    assert np.array_equal(raw_mm, np.asarray(Image.open(mm)).astype(np.uint16))  # PIL reads big-endian PGMs


def test_nyu_raw_reader_layouts(tmp_path):
    src = real_dir("nyu_depth_v2_open3d")
    frame = open_rgbd(src, "nyu")[0]  # NYU_depth.pgm + NYU_color.ppm
    assert frame.rgb.shape == (480, 640, 3) and frame.intrinsics == NYU_RGB_INTRINSICS
    assert 0.6 < (frame.depth > 0).mean() < 0.8  # registered into the RGB camera
    dump = tmp_path / "bedroom_0001"
    dump.mkdir()
    shutil.copy(src / "NYU_depth.pgm", dump / "d-1315108725.446573-2000.pgm")
    shutil.copy(src / "NYU_color.ppm", dump / "r-1315108725.460000-2010.ppm")
    shutil.copy(src / "NYU_color.ppm", dump / "r-1315108725.900000-2011.ppm")
    reader = open_rgbd(dump, "nyu")
    assert len(reader) == 1 and reader.rgb_paths[0].name == "r-1315108725.460000-2010.ppm"
    assert np.allclose(reader[0].depth, frame.depth)
    slam = real_dir("nyu_depth_v2_slambook2")
    reader = open_rgbd(slam, "nyu")  # color/N.png + depth/N.pgm, millimetres, already registered
    assert reader.names == ["1", "2", "3", "4", "5"]
    f1 = reader[0]
    assert np.allclose(f1.depth, np.asarray(Image.open(slam / "depth" / "1.pgm")).astype(np.float64) / 1000)
    assert 0.25 < (f1.depth == 0).mean() < 0.35


def test_nyu_labelled_mat(tmp_path):
    h5py = pytest.importorskip("h5py")
    slam = real_dir("nyu_depth_v2_slambook2")
    rgbs = [np.asarray(Image.open(slam / "color" / f"{i}.png").convert("RGB")) for i in (1, 2)]
    depths = [np.asarray(Image.open(slam / "depth" / f"{i}.pgm")).astype(np.float32) / 1000 for i in (1, 2)]
    path = tmp_path / "nyu_depth_v2_labeled.mat"
    with h5py.File(path, "w") as f:  # MATLAB v7.3 stores column-major: (N, 3, W, H) and (N, W, H)
        f["images"] = np.stack([im.transpose(2, 1, 0) for im in rgbs])
        f["rawDepths"] = np.stack([d.T for d in depths])
        f["depths"] = np.stack([np.where(d > 0, d, 2.0).T for d in depths])
    reader = open_rgbd(path)
    assert reader.format == "nyu" and reader.names == ["0000", "0001"]
    frame = reader[1]
    assert np.array_equal(frame.rgb, rgbs[1]) and np.allclose(frame.depth, depths[1])
    assert open_rgbd(path, depth_field="depths")[0].depth.min() > 0
    import pickle
    assert np.array_equal(pickle.loads(pickle.dumps(reader))[0].rgb, rgbs[0])  # workers reopen the file


# ---------------------------------------------------------------------------------------------- ScanNet
def test_scannet_export_reader(tmp_path):
    src = real_dir("scannet_planenet_gt_ml3d")
    z = np.load(src / "2.npz")
    root = tmp_path / "scene0205_00"
    for sub in ("color", "depth", "intrinsic", "pose"):
        (root / sub).mkdir(parents=True)
    big = Image.fromarray(z["image"][..., ::-1].copy()).resize((512, 384), Image.BILINEAR)
    big.save(root / "color" / "49.jpg", quality=95)
    mm = np.round(z["depth"][..., 0] * 1000).astype(np.uint16)
    Image.fromarray(mm).save(root / "depth" / "49.png")
    K = np.eye(4)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = 577.871 * 0.8, 577.871 * 0.8, 319.5 * 0.8, 239.5 * 0.8
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K)
    np.savetxt(root / "pose" / "49.txt", np.eye(4))
    reader = open_rgbd(root)
    assert reader.format == "scannet" and reader.names == ["49"]
    frame = reader[0]
    assert frame.rgb.shape == (192, 256, 3) and frame.rgb_path is None  # resized to the depth size
    assert np.allclose(frame.depth, mm / 1000.0)
    assert frame.intrinsics.fx == pytest.approx(577.871 * 256 / 640)
    assert np.allclose(frame.pose, np.eye(4))
    np.savetxt(root / "pose" / "49.txt", np.full((4, 4), -np.inf))
    assert open_rgbd(root)[0].pose is None  # a lost track


# ---------------------------------------------------------------------------------------------- 2D-3D-S
def test_stanford_2d3ds_frame():
    src = real_dir("stanford2d3ds_office5_sam3d")
    assert detect_format(src) == "2d3ds"
    frame = open_rgbd(src)[0]
    assert frame.name == "camera_5c2959c3089c4ac5a7c5c913cc0df78d_office_5_frame_41"
    assert frame.rgb.shape == (1080, 1080, 3)
    assert (frame.depth == 0).mean() == pytest.approx(0.019, abs=0.005)
    assert np.median(frame.depth[frame.depth > 0]) == pytest.approx(2.12, abs=0.02)
    assert frame.intrinsics.fx == pytest.approx(877.7806) and frame.intrinsics.cx == 540
    assert np.allclose(frame.pose[:3, 3], [21.554668, -2.93087, 1.374648], atol=1e-3)  # camera_location


# ---------------------------------------------------------------------------------------------- PlaneNet npz
def test_planenet_npz_with_plane_ground_truth():
    src = real_dir("scannet_planenet_gt_ml3d")
    reader = open_rgbd(src)
    assert reader.format == "planenet" and sorted(reader.names) == ["17", "2", "41"]
    for frame in reader:
        z = np.load(src / f"{frame.name}.npz")
        assert np.array_equal(frame.rgb, z["image"][..., ::-1])  # stored BGR
        k = int(z["num_planes"][0])
        assert frame.gt_labels.max() == k and frame.gt_planes.shape == (k, 4)
        assert np.allclose(np.linalg.norm(frame.gt_planes[:, :3], axis=1), 1, atol=1e-5)
        h, w = frame.depth.shape
        v, u = np.mgrid[:h, :w]
        K = frame.intrinsics
        X = np.stack([(u - K.cx) / K.fx * frame.depth, (v - K.cy) / K.fy * frame.depth, frame.depth], -1)
        residuals = []
        for i, plane in enumerate(frame.gt_planes):
            m = (frame.gt_labels == i + 1) & (frame.depth > 0)
            residuals.append(np.median(np.abs(X[m] @ plane[:3] + plane[3])))
        # about 1 cm per PROVENANCE.md (the bed of sample 41 is a rough "plane"); the sign convention is right
        # only if the points lie on the planes, so this also checks the axis conversion
        assert np.median(residuals) < 0.015 and max(residuals) < 0.05


def test_intrinsics_validation_and_pose():
    with pytest.raises(InputError, match="non-zero"):
        Intrinsics(0, 500, 320, 240)
    with pytest.raises(InputError, match="finite"):
        Intrinsics(float("nan"), 500, 320, 240)
    k = Intrinsics(500, 500, 319.5, 239.5, 640, 480).scaled(320, 240)
    assert (k.fx, k.cx, k.cy) == (250, 159.5, 119.5)
    T = quaternion_pose(0, 0, 0, 0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])
    with pytest.raises(InputError, match="RGB is"):
        RGBDFrame("x", np.ones((4, 5), np.float32), Intrinsics(1, 1, 1, 1), rgb=np.zeros((4, 6, 3), np.uint8))
    f = RGBDFrame("x", np.array([[np.nan, 1.0], [np.inf, -2.0]]), Intrinsics(1, 1, 0.5, 0.5))
    assert f.depth.tolist() == [[0.0, 1.0], [0.0, 0.0]] and f.intrinsics.width == 2
