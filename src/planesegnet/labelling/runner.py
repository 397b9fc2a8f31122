"""Label a whole RGB-D dataset (``planeseg label``): per-frame results written atomically, sharding across
machines, resuming, and assembly of one COCO ``annotations.json``.

Output folder::

    OUT/label_config.json        format, reader options, source folder and labeller parameters of the run
    OUT/frames/<stem>.json       one per labelled frame (written last, atomically: it marks the frame done)
    OUT/labels/<stem>.png        uint16 label map, k = k-th annotation of the frame
    OUT/rgb/<stem>.jpg           only for frames whose RGB is not a file on disk at that size (.mat, .npz, ...);
                                 <stem>.png for frames cut to a box (``crop``: lossless, they are evaluation images)
    OUT/annotations.json         COCO, assembled from frames/ once every frame is done
    OUT/annotations.shard-I-of-N.json   the frames of shard I, for a sharded run

Because every frame's output is complete or absent, an interrupted run loses at most the frames in flight, and
``--resume`` only has to skip frames whose JSON exists. Results do not depend on the order, the number of
workers or the sharding: each frame's RANSAC generator is seeded from (seed, frame name).
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError
from ..utils.io import atomic_path, write_image_atomic, write_json_atomic
from .ndt_ransac import NDTRansacParams, frame_rng, segment_planes

CONFIG_NAME = "label_config.json"
FORMAT_VERSION = 1


@dataclass
class LabelSummary:
    total: int                 # frames in the dataset
    selected: int              # frames of this shard
    labelled: int = 0          # labelled by this run
    skipped: int = 0           # already done (--resume)
    failed: list = field(default_factory=list)  # (name, message)
    annotations: Optional[Path] = None          # annotations.json if written
    shard_annotations: Optional[Path] = None
    seconds: float = 0.0
    crop: Optional[tuple] = None                # (x0, y0, x1, y1) every frame was cut to, if any


def parse_shard(text: Optional[str]) -> tuple[int, int]:
    """'i/n' (0 ≤ i < n) -> (i, n); None -> (0, 1)."""
    if text is None:
        return 0, 1
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise InputError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise InputError(f"--shard {text}: need 0 <= i < n")
    return i, n


# ---------------------------------------------------------------------------------------------- one frame
def label_one(reader, index: int, out: Path, params: NDTRansacParams) -> dict:
    """Label frame ``index`` of ``reader`` and write its outputs. Returns the per-frame record."""
    from ..utils.rle import encode

    t0 = time.perf_counter()
    frame = reader[index]
    seg = segment_planes(frame.depth, frame.intrinsics, params, rng=frame_rng(params.seed, frame.name), rgb=frame.rgb)
    h, w = frame.depth.shape
    labels = seg.labels.astype(np.uint16)
    annotations = []
    for k in range(len(seg)):
        mask = labels == k + 1
        ys, xs = np.nonzero(mask)
        x0, y0 = int(xs.min()), int(ys.min())
        annotations.append({
            "bbox": [x0, y0, int(xs.max()) + 1 - x0, int(ys.max()) + 1 - y0],
            "area": int(len(ys)),
            "segmentation": encode(mask),
            "plane": [round(float(v), 6) for v in seg.planes[k]],
            "rms_m": round(float(seg.rms_m[k]), 5),
        })
    if frame.rgb_path is not None:
        file_name = os.path.relpath(os.path.abspath(frame.rgb_path), os.path.abspath(out))
    elif frame.rgb is not None:  # not a file at this size (.mat, .npz, resized ScanNet colour): write it
        file_name = f"rgb/{frame.name}{getattr(reader, 'rgb_extension', '.jpg')}"
        write_image_atomic(out / file_name, frame.rgb, quality=95)
    else:
        file_name = ""
    write_image_atomic(out / "labels" / f"{frame.name}.png", labels)
    record = {"name": frame.name, "index": int(index), "width": int(w), "height": int(h), "file_name": file_name,
              "depth_valid": round(float((frame.depth > 0).mean()), 4),
              "ms": round((time.perf_counter() - t0) * 1e3, 1), "annotations": annotations}
    if frame.pose is not None:
        record["pose"] = np.asarray(frame.pose, float).round(6).tolist()
    if getattr(reader, "box", None) is not None:
        record["crop"] = list(reader.box)  # where this frame lies in the source frame
    # the frame JSON is written last: its presence means labels/ (and rgb/) are complete
    write_json_atomic(out / "frames" / f"{frame.name}.json", record)
    return record


_WORKER: dict = {}


def _worker_init(reader, out, params):
    import cv2

    cv2.setNumThreads(1)  # the workers are the parallelism (OpenCV has its own thread pool)
    _WORKER.update(reader=reader, out=Path(out), params=params)


def _worker_label(index: int):
    try:
        label_one(_WORKER["reader"], index, _WORKER["out"], _WORKER["params"])
        return index, None
    except Exception as e:  # a bad frame is reported and skipped; the run goes on
        return index, _describe(e)


def _describe(e: Exception) -> str:
    return str(e) if isinstance(e, InputError) else f"{e.__class__.__name__}: {e}"


# ---------------------------------------------------------------------------------------------- assembly
def frame_done(out: Path, name: str) -> bool:
    return (out / "frames" / f"{name}.json").is_file() and (out / "labels" / f"{name}.png").is_file()


def write_coco(path: Path, out: Path, names: list, indices: list, info: dict) -> int:
    """Stream a COCO file for the given frames (their frames/<name>.json) to ``path``, atomically.
    Image ids are dataset index + 1, so shard files and the full file agree. Returns the number of images."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write('{"info": ' + json.dumps(info) + ', "licenses": [], "categories": [{"id": 1, "name": "plane", '
                '"supercategory": "plane"}], "images": [')
        records_seen = 0
        for n_written, (name, idx) in enumerate(zip(names, indices)):
            rec = json.loads((out / "frames" / f"{name}.json").read_text())
            image = {"id": int(idx) + 1, "file_name": rec["file_name"], "width": rec["width"],
                     "height": rec["height"], "frame": name}
            for key in ("pose", "crop"):
                if key in rec:
                    image[key] = rec[key]
            f.write((", " if n_written else "") + json.dumps(image))
            records_seen += 1
        f.write('], "annotations": [')
        ann_id = 0
        for name, idx in zip(names, indices):
            rec = json.loads((out / "frames" / f"{name}.json").read_text())
            for a in rec["annotations"]:
                ann_id += 1
                ann = {"id": ann_id, "image_id": int(idx) + 1, "category_id": 1, "iscrowd": 0,
                       "segmentation": a["segmentation"], "area": a["area"], "bbox": a["bbox"], "plane": a["plane"]}
                f.write((", " if ann_id > 1 else "") + json.dumps(ann))
        f.write("]}\n")
        f.flush()
        os.fsync(f.fileno())
    return records_seen


# ---------------------------------------------------------------------------------------------- the job
def _check_config(out: Path, config: dict, resume: bool) -> None:
    path = out / CONFIG_NAME
    if resume and path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            old = None
        if old is not None and (old.get("params") != config["params"] or old.get("format") != config["format"]
                                or old.get("reader_options", {}) != config["reader_options"]
                                or old.get("crop") != config["crop"]):
            raise InputError(f"{path}: this folder was labelled with other parameters or format; "
                             "use a new --out, or run without --resume to relabel")
    write_json_atomic(path, config, indent=1)


def label_dataset(rgbd, out, *, format: Optional[str] = None, workers: int = 1, shard: tuple = (0, 1),
                  resume: bool = False, params: Optional[NDTRansacParams] = None, progress: bool = True,
                  limit: Optional[int] = None, reader_options: Optional[dict] = None, crop=None) -> LabelSummary:
    """Label every frame of an RGB-D dataset (see the module docstring for the output). ``crop``: None, "auto"
    (the depth camera's field of view, ``data.crop.depth_field_of_view``) or a box (x0, y0, x1, y1): every frame
    is cut to it before labelling (``data.crop``)."""
    from ..data.crop import CroppedReader, depth_field_of_view, parse_box
    from ..data.rgbd import detect_format, open_rgbd

    t0 = time.perf_counter()
    params = (params or NDTRansacParams()).validate()
    out = Path(out)
    fmt = detect_format(rgbd) if format in (None, "auto") else format
    reader = open_rgbd(rgbd, fmt, **(reader_options or {}))
    box = parse_box(crop)
    if box == "auto":
        box = depth_field_of_view(reader)
    if box is not None:
        reader = CroppedReader(reader, box)
    names = list(reader.names)
    if len(set(names)) != len(names):
        raise InputError(f"{rgbd}: frame names are not unique")
    if limit is not None:
        names = names[:limit]
    si, sn = shard
    selected = [i for i in range(len(names)) if i % sn == si]  # round-robin: shards stay balanced
    if (out / "annotations.json").is_file() and not (out / CONFIG_NAME).is_file():
        raise InputError(f"{out / 'annotations.json'} exists and was not written by planeseg label (ground "
                         "truth?); choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    config = {"version": FORMAT_VERSION, "format": fmt, "rgbd": str(Path(rgbd).resolve()),
              "params": json.loads(json.dumps(asdict(params))), "reader_options": dict(reader_options or {}),
              "crop": list(box) if box is not None else None}
    _check_config(out, config, resume)
    summary = LabelSummary(total=len(names), selected=len(selected), crop=box)
    todo = []
    for i in selected:
        if resume and frame_done(out, names[i]):
            summary.skipped += 1
        else:
            todo.append(i)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="label", unit="frame", dynamic_ncols=True)
    try:
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                try:
                    label_one(reader, i, out, params)
                    summary.labelled += 1
                except Exception as e:  # a bad frame is reported and skipped; the run goes on
                    summary.failed.append((names[i], _describe(e)))
                if bar is not None:
                    bar.update(1)
        else:
            _run_pool(reader, out, params, todo, workers, names, summary, bar)
    finally:
        if bar is not None:
            bar.close()
    info = {"description": "planeseg label (NDT-RANSAC plane instances)", "rgbd": config["rgbd"], "format": fmt,
            "labeller": "ndt-ransac", "version": FORMAT_VERSION}
    if sn > 1:
        done_sel = [i for i in selected if frame_done(out, names[i])]
        summary.shard_annotations = out / f"annotations.shard-{si}-of-{sn}.json"
        write_coco(summary.shard_annotations, out, [names[i] for i in done_sel], done_sel, info)
    all_done = [i for i in range(len(names)) if frame_done(out, names[i])]
    # the full file once every frame is done; an unsharded run also writes it when some frames failed
    if len(all_done) == len(names) or sn == 1:
        summary.annotations = out / "annotations.json"
        write_coco(summary.annotations, out, [names[i] for i in all_done], all_done, info)
    summary.seconds = time.perf_counter() - t0
    return summary


def _run_pool(reader, out, params, todo, workers, names, summary, bar):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    # one BLAS / OpenMP thread per worker: the workers are the parallelism
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({k: "1" for k in saved})
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init, initargs=(reader, str(out), params)) as pool:
            for index, err in pool.map(_worker_label, todo, chunksize=1):
                if err is None:
                    summary.labelled += 1
                else:
                    summary.failed.append((names[index], err))
                if bar is not None:
                    bar.update(1)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
