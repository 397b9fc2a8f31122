"""A synthetic RGB-D *sequence*: one scene seen along a smooth camera path, with exact poses and plane ids.

    from planesegnet.synth.sequence import generate_sequence
    generate_sequence("seq/", count=60, seed=0, width=320, height=240)

Layout of ``out_dir`` (the TUM RGB-D layout, so ``open_rgbd`` reads it as ``tum``):

    rgb.txt, depth.txt      "timestamp path" per frame (30 Hz, starting at 1.0 s)
    groundtruth.txt         "timestamp tx ty tz qx qy qz qw", camera-to-world (world: z up, metres)
    rgb/<t>.png             uint8 RGB
    depth/<t>.png           uint16, metres = raw / 5000 (TUM's scale), simulated sensor noise and holes
    labels/<t>.png          uint16 *global* plane ids: the same surface has the same id in every frame, 0 = non-planar
    planes.json             [{"id", "plane": [nx, ny, nz, d] world (n·X + d = 0), "name"}] for every id used
    intrinsics.json         {"fx", "fy", "cx", "cy", "width", "height", "depth_scale": 5000}

The path: the camera starts where ``render_scene`` would put it and pans (yaw ±``pan_deg``), tilts a little and
slides sideways and forwards along smooth sine curves; the frame-to-frame motion is that of a slowly walked
hand-held camera at 30 Hz (about 1 cm and 1° per frame for the defaults and 60 frames).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..utils.io import write_bytes_atomic, write_image_atomic, write_json_atomic
from .render import _preview_score, camera_geometry, default_min_instance_pixels, rasterize, shade
from .scene import Camera, rotation_axis

TUM_DEPTH_SCALE = 5000.0
FRAME_RATE_HZ = 30.0
_PNG_LEVEL = 3


def _write_text(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode())


def camera_path(position: np.ndarray, rotation: np.ndarray, count: int, *, pan_deg: float = 20.0,
                tilt_deg: float = 5.0, slide_m: float = 0.25) -> list[np.ndarray]:
    """``count`` (4, 4) world-from-camera poses along a smooth path around a start pose (world z up).

    Yaw sweeps one full sine period of amplitude ``pan_deg``, pitch half a period of ``tilt_deg``; the optical
    centre slides sideways by ``slide_m`` (one sine period) and forward by up to ``slide_m / 2``."""
    right0, forward0 = rotation[:, 0], rotation[:, 2]
    flat_fwd = np.array([forward0[0], forward0[1], 0.0])
    flat_fwd /= max(np.linalg.norm(flat_fwd), 1e-9)
    poses = []
    for i in range(count):
        s = i / max(count - 1, 1)  # 0 .. 1 along the path
        yaw = np.deg2rad(pan_deg) * np.sin(2 * np.pi * s)
        pitch = np.deg2rad(tilt_deg) * np.sin(np.pi * s)
        rot = rotation_axis([0.0, 0.0, 1.0], yaw) @ rotation @ rotation_axis([1.0, 0.0, 0.0], pitch)
        pos = position + right0 * slide_m * np.sin(2 * np.pi * s) + flat_fwd * 0.5 * slide_m * (1 - np.cos(np.pi * s))
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rot, pos
        poses.append(pose)
    return poses


def _start_camera(rng, scene, room, targets, width, height, fx) -> Camera:
    """The start pose render_scene's way: the best of up to 10 candidate poses by the preview score."""
    from .layout import sample_camera_pose

    best = None
    for _ in range(10):
        pos, rot = sample_camera_pose(rng, room, targets)
        cam = Camera(width, height, fx, fx, width / 2.0, height / 2.0, rot, pos)
        ok, score = _preview_score(scene, cam)
        if best is None or score > best[0]:
            best = (score, cam)
        if ok:
            break
    return best[1]


def _quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    return -q if q[3] < 0 else q


def generate_sequence(out_dir, *, count: int, seed: int, width: int = 320, height: int = 240,
                      focal_px: float | None = None, progress: bool = True) -> Path:
    """Render a ``count``-frame sequence of scene ``seed`` into ``out_dir`` (layout in the module docstring).

    A pure function of its arguments. Frames are written as they are rendered; ``groundtruth.txt`` is written
    last, so its presence means the sequence is complete."""
    from .layout import build_scene
    from .sensor import ColorCamera, DepthSensor

    if count < 2:
        raise ValueError(f"a sequence needs at least 2 frames, got {count}")
    if width < 32 or height < 24:
        raise ValueError(f"image size must be at least 32x24, got {width}x{height}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir}: exists and is not a folder")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E0]))
    scene, room, targets = build_scene(rng)
    fx = float(focal_px) if focal_px is not None else 0.9 * width
    start = _start_camera(rng, scene, room, targets, width, height, fx)
    colour, sensor = ColorCamera.random(rng), DepthSensor.random(rng)
    min_px = default_min_instance_pixels(width, height)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "intrinsics.json", {"fx": fx, "fy": fx, "cx": width / 2.0, "cy": height / 2.0,
                                                    "width": width, "height": height,
                                                    "depth_scale": TUM_DEPTH_SCALE}, indent=2)
    rows_rgb, rows_depth, rows_gt, used = [], [], [], set()
    for i, pose in enumerate(tqdm(camera_path(start.position, start.rotation, count), desc="synth sequence",
                                  unit="frame", disable=not progress)):
        cam = Camera(width, height, fx, fx, width / 2.0, height / 2.0, pose[:3, :3], pose[:3, 3])
        frame_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E0, i + 1]))
        geom = camera_geometry(scene, cam)
        raster = rasterize(scene, cam, geom)
        hit = raster.element >= 0
        with np.errstate(divide="ignore"):
            depth_clean = np.where(hit, 1.0 / np.where(hit, raster.inv_depth, 1.0), 0.0).astype(np.float32)
        shading = shade(scene, cam, raster, geom, depth_clean, frame_rng)
        rgb = colour.apply(shading.linear_rgb, frame_rng)
        depth = sensor.apply(depth_clean, shading.normals, shading.ir_dropout, fx=fx, fy=fx, cx=cam.cx, cy=cam.cy,
                             rng=frame_rng, bank=scene.bank)
        # global ids: surface index + 1, kept where the surface covers enough of this frame
        surf = np.where(hit, raster.element_surface[np.maximum(raster.element, 0)], -1) \
            if len(raster.element_surface) else np.full(hit.shape, -1)
        counts = np.bincount(surf[surf >= 0].ravel(), minlength=len(scene.surfaces))
        lut = np.zeros(len(scene.surfaces) + 1, np.uint16)
        keep = np.flatnonzero(counts >= min_px)
        lut[keep] = keep + 1
        used.update(int(k) for k in keep)
        labels = lut[np.where(surf >= 0, surf, len(scene.surfaces))]
        stamp = f"{1.0 + i / FRAME_RATE_HZ:.6f}"
        write_image_atomic(out_dir / "rgb" / f"{stamp}.png", rgb, compress_level=_PNG_LEVEL)
        write_image_atomic(out_dir / "depth" / f"{stamp}.png",
                           np.clip(np.round(depth * TUM_DEPTH_SCALE), 0, 65535).astype(np.uint16),
                           compress_level=_PNG_LEVEL)
        write_image_atomic(out_dir / "labels" / f"{stamp}.png", labels, compress_level=_PNG_LEVEL)
        rows_rgb.append(f"{stamp} rgb/{stamp}.png")
        rows_depth.append(f"{stamp} depth/{stamp}.png")
        t, q = pose[:3, 3], _quaternion_xyzw(pose[:3, :3])
        rows_gt.append(f"{stamp} " + " ".join(f"{v:.9f}" for v in (*t, *q)))
    planes = [{"id": k + 1, "plane": [round(float(v), 9) for v in (*scene.surfaces[k].normal,
                                                                     scene.surfaces[k].offset)],
               "name": scene.surfaces[k].name} for k in sorted(used)]
    write_json_atomic(out_dir / "planes.json", planes, indent=1)
    header = "# planeseg synth --sequence: seed {} {}x{}\n".format(seed, width, height)
    _write_text(out_dir / "rgb.txt", header + "\n".join(rows_rgb) + "\n")
    _write_text(out_dir / "depth.txt", header + "\n".join(rows_depth) + "\n")
    _write_text(out_dir / "groundtruth.txt", header + "# timestamp tx ty tz qx qy qz qw\n"
                      + "\n".join(rows_gt) + "\n")
    return out_dir
