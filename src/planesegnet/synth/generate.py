"""Write synthetic frames as a generic RGB-D folder with COCO plane annotations.

Layout of ``out_dir`` (see docs/DESIGN.md "File formats"):

    rgb/<stem>.png          uint8 RGB
    depth/<stem>.png        uint16 millimetres (depth_scale 1000), simulated sensor, 0 = missing
    depth_clean/<stem>.png  uint16 millimetres, exact depth (for labeller benchmarks)
    labels/<stem>.png       uint16 label map, 0 = non-planar / unlabelled, k = k-th annotation of the image
    intrinsics.json         {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}
    annotations.json        COCO instance segmentation, one category "plane", RLE masks, "plane" per annotation

Frame i of a dataset made with seed S is ``render_scene(frame_seed(S, i), W, H, focal_px=fx)``; its seed is
also stored in the image entry. ``frame_seed`` mixes (S, i) with ``numpy.random.SeedSequence``, so datasets
made with different seeds do not share frames (seed S + i would make seed 1 a shifted copy of seed 0).
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..utils import rle
from ..utils.io import write_image_atomic, write_json_atomic
from .photo import photo_bank
from .render import SynthFrame, default_min_instance_pixels, render_scene

DEPTH_SCALE = 1000.0  # PNG units per metre (millimetres)
_PNG_LEVEL = 3  # zlib level: level 6+ costs ~2x the time for a few % smaller files


def frame_seed(dataset_seed: int, index: int) -> int:
    """Seed of frame ``index`` in a dataset generated with ``dataset_seed`` (a 53-bit int, exact in JSON)."""
    if dataset_seed < 0 or index < 0:
        raise ValueError(f"seed and index must be non-negative, got {dataset_seed}, {index}")
    state = np.random.SeedSequence([int(dataset_seed), int(index)]).generate_state(2, dtype=np.uint32)
    return ((int(state[0]) << 21) ^ int(state[1])) & ((1 << 53) - 1)


def default_focal_px(width: int) -> float:
    """Focal length of a dataset: 0.9·W (a 58° horizontal field of view, like a Kinect or RealSense)."""
    return 0.9 * width


def _depth_png(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def frame_annotations(frame: SynthFrame) -> list[dict]:
    """COCO annotation dicts (without ids) for the instances of a frame, in label order 1..K."""
    k = len(frame.planes)
    if k == 0:
        return []
    masks = frame.labels[None, :, :] == np.arange(1, k + 1, dtype=np.uint16)[:, None, None]
    rles = rle.encode_many(masks)
    rows_any = masks.any(2)
    cols_any = masks.any(1)
    out = []
    for i in range(k):
        ys = np.flatnonzero(rows_any[i])
        xs = np.flatnonzero(cols_any[i])
        x0, y0 = int(xs[0]), int(ys[0])
        out.append({
            "category_id": 1,
            "segmentation": rles[i],
            "area": int(masks[i].sum()),
            "bbox": [x0, y0, int(xs[-1]) + 1 - x0, int(ys[-1]) + 1 - y0],
            "iscrowd": 0,
            "plane": [round(float(v), 7) for v in frame.planes[i]],
            "part": frame.part_names[i],
        })
    return out


def _write_frame(task) -> tuple[dict, list[dict]]:
    """Render one frame and write its images; returns (image entry, annotations). Runs in worker processes."""
    index, seed, out_dir, width, height, focal_px, stem, min_px, photo_dir, photo_fraction, merge, poses = task
    out_dir = Path(out_dir)
    photos = None if photo_dir is None else photo_bank(photo_dir)
    frame = render_scene(seed, width, height, focal_px=focal_px, min_instance_pixels=min_px, photo_textures=photos,
                         photo_fraction=photo_fraction, merge_coplanar=merge, camera_poses=poses)
    write_image_atomic(out_dir / "rgb" / f"{stem}.png", frame.rgb, compress_level=_PNG_LEVEL)
    write_image_atomic(out_dir / "depth" / f"{stem}.png", _depth_png(frame.depth), compress_level=_PNG_LEVEL)
    write_image_atomic(out_dir / "depth_clean" / f"{stem}.png", _depth_png(frame.depth_clean),
                       compress_level=_PNG_LEVEL)
    write_image_atomic(out_dir / "labels" / f"{stem}.png", frame.labels, compress_level=_PNG_LEVEL)
    image = {
        "id": index + 1,
        "file_name": f"rgb/{stem}.png",
        "depth_file": f"depth/{stem}.png",
        "depth_clean_file": f"depth_clean/{stem}.png",
        "label_file": f"labels/{stem}.png",
        "width": width,
        "height": height,
        "seed": seed,
        "room": frame.room_kind,
        "intrinsics": frame.intrinsics,
    }
    if photos is not None:
        image["photos"] = [Path(f).name for f in frame.photos]
    return image, frame_annotations(frame)


def _init_worker() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core; nested thread pools only contend


@contextlib.contextmanager
def _single_threaded_children():
    """Environment inherited by spawned workers: one BLAS/OpenMP thread each."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {n: os.environ.get(n) for n in names}
    os.environ.update({n: "1" for n in names})
    try:
        yield
    finally:
        for n, v in saved.items():
            if v is None:
                os.environ.pop(n, None)
            else:
                os.environ[n] = v


def generate_dataset(out_dir, *, count: int, seed: int, width: int, height: int, workers: int = 1,
                     progress: bool = True, focal_px: float | None = None,
                     min_plane_area: float | None = None, photo_textures=None,
                     photo_fraction: float = 0.5, merge_coplanar: bool = False,
                     camera_poses: str = "room") -> Path:
    """Render ``count`` frames into ``out_dir`` (layout in the module docstring) and return its path.

    Frames are written as they finish (each file atomically); ``annotations.json`` is written last, so
    its presence means the dataset is complete. Existing files of the same names are replaced.
    ``focal_px`` (fx = fy) defaults to 0.9·width; all frames of a dataset share one intrinsics.json.
    ``min_plane_area``: planes visible on less than this fraction of the image are labelled 0 and get no
    annotation (default None: render_scene's 0.05 %). 0.01 gives the statistics of the real plane datasets
    of the paper's Table I (docs/DATA.md).
    ``photo_textures``: a folder of photos; each material of the walls, floors, cabinet fronts and table tops
    gets a crop of one with probability ``photo_fraction`` (``planesegnet.synth.photo``). Ground truth and
    depth are those of the same seed without photos; each image entry lists its ``photos`` (file names).
    ``merge_coplanar``: coplanar faces that touch in the image are one instance (``planesegnet.synth.coplanar``),
    as ``planeseg label`` labels real frames; recorded in ``info["merge_coplanar"]``.
    ``camera_poses``: ``"room"`` (default) or ``"handheld"``, the camera's pitch and roll
    (``planesegnet.synth.layout.camera``); other than the default, recorded in ``info["camera_poses"]``.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if width < 8 or height < 8:
        raise ValueError(f"image size must be at least 8x8, got {width}x{height}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    from .layout.camera import check_camera_poses

    check_camera_poses(camera_poses, "camera_poses")  # before anything is written
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir}: exists and is not a folder")
    focal = float(focal_px) if focal_px is not None else default_focal_px(width)
    if min_plane_area is not None and not 0.0 <= min_plane_area < 1.0:
        raise ValueError(f"min_plane_area must be a fraction of the image in [0, 1), got {min_plane_area}")
    min_px = None if min_plane_area is None else max(1, int(np.ceil(min_plane_area * width * height)))
    photo_dir = None
    if photo_textures is not None:
        if not 0.0 <= photo_fraction <= 1.0:
            raise ValueError(f"photo_fraction must be in [0, 1], got {photo_fraction}")
        photo_dir = str(Path(photo_textures).resolve())
        photos = photo_bank(photo_dir)  # a missing or empty folder fails here, before anything is written
    digits = max(6, len(str(count - 1)))
    tasks = [(i, frame_seed(seed, i), str(out_dir), width, height, focal, f"{i:0{digits}d}", min_px,
              photo_dir, photo_fraction, bool(merge_coplanar), camera_poses) for i in range(count)]
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "intrinsics.json", {"fx": focal, "fy": focal, "cx": width / 2.0, "cy": height / 2.0,
                                                    "width": width, "height": height, "depth_scale": DEPTH_SCALE},
                      indent=2)
    images, annotations = [], []
    bar = tqdm(total=count, desc="synth", unit="frame", disable=not progress)
    try:
        if workers == 1:
            results = map(_write_frame, tasks)
            for image, anns in results:
                images.append(image)
                annotations.append(anns)
                bar.update(1)
        else:
            with _single_threaded_children():
                pool = mp.get_context("spawn").Pool(min(workers, count), initializer=_init_worker)
            with pool:
                for image, anns in pool.imap(_write_frame, tasks, chunksize=1):
                    images.append(image)
                    annotations.append(anns)
                    bar.update(1)
    finally:
        bar.close()
    coco_annotations = []
    for image, anns in zip(images, annotations):
        for ann in anns:
            coco_annotations.append({"id": len(coco_annotations) + 1, "image_id": image["id"], **ann})
    coco = {
        "info": {
            "description": "PlaneSegNet procedural indoor RGB-D frames with exact plane ground truth",
            "generator": "planeseg synth",
            "seed": int(seed),
            "count": int(count),
            "width": int(width),
            "height": int(height),
            "focal_px": focal,
            "min_instance_pixels": min_px if min_px is not None else default_min_instance_pixels(width, height),
            "frame_seed": "image['seed'] = SeedSequence([seed, index]) -> 53 bits; "
                          "planesegnet.synth.render_scene(image['seed'], width, height, focal_px=focal_px) "
                          "re-renders a frame",
            "plane": "[nx, ny, nz, d] camera frame (x right, y down, z forward), n.X + d = 0, |n| = 1, d >= 0",
        },
        "images": images,
        "annotations": coco_annotations,
        "categories": [{"id": 1, "name": "plane", "supercategory": "plane"}],
    }
    if camera_poses != "room":
        coco["info"]["camera_poses"] = camera_poses
    if merge_coplanar:
        from .coplanar import merge_settings

        coco["info"]["merge_coplanar"] = merge_settings(width)
    if photo_dir is not None:
        coco["info"]["photo_textures"] = {"folder": photo_dir, "photos": len(photos), "fraction": photo_fraction,
                                          "surfaces": "walls, floors, cabinet/drawer/counter fronts, table/desk "
                                                      "tops (planesegnet.synth.photo.PHOTO_SURFACES)"}
    write_json_atomic(out_dir / "annotations.json", coco)
    return out_dir
