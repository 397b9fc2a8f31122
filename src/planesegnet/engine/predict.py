"""`planeseg predict`: run a model on an image, a folder, a glob, a video file or a camera, and write the outputs
DESIGN.md lists: OUT/<stem>.json, OUT/<stem>_labels.png, OUT/<stem>_overlay.jpg and OUT/results.json (COCO results).
Videos and cameras give OUT/<stem>.jsonl (one line per frame) and OUT/<stem>_overlay.mp4 instead."""
from __future__ import annotations

import glob
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..errors import InputError, PlaneSegError
from ..structures import Planes
from ..utils import rle
from ..utils.io import IMAGE_SUFFIXES, read_depth_png, read_json, read_rgb, write_image_atomic, write_json_atomic
from ..visualize import draw_overlay

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg"}


@dataclass
class SourceItem:
    stem: str
    path: Optional[Path]  # None for camera frames


@dataclass
class PredictReport:
    done: int = 0
    failed: list = field(default_factory=list)  # (name, message)
    skipped_non_images: int = 0
    seconds: float = 0.0


def resolve_source(source: str) -> tuple[str, list]:
    """-> ("images", [Path]) | ("video", [Path]) | ("camera", [int]). Raises InputError with the reason."""
    if source.isdigit() and not Path(source).exists():
        return "camera", [int(source)]
    p = Path(source)
    if any(ch in source for ch in "*?[") and not p.exists():
        files = sorted(Path(f) for f in glob.glob(source, recursive=True) if Path(f).is_file())
        if not files:
            raise InputError(f"{source}: the pattern matches no files")
        return "images", files
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith("."))
        images = [f for f in files if f.suffix.lower() in IMAGE_SUFFIXES]
        if not images:
            raise InputError(f"{p}: the directory contains no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        return "images", images
    if p.suffix.lower() in VIDEO_SUFFIXES:
        return "video", [p]
    return "images", [p]


def _unique_stems(paths: list[Path]) -> list[str]:
    stems, seen = [], {}
    for p in paths:
        s = p.stem
        if s in seen:  # a.png and a.jpg: keep both, distinguish by suffix
            s = f"{p.stem}_{p.suffix.lstrip('.')}"
        seen[s] = True
        stems.append(s)
    return stems


def planes_to_json(planes: Planes, *, image: str, width: int, height: int) -> dict:
    """The per-image JSON of DESIGN.md. bbox is COCO [x, y, w, h]; ids are 1-based in score order."""
    order = np.argsort(-planes.scores.numpy(), kind="stable")
    planes = planes[order.tolist()] if len(planes) else planes
    rles = rle.encode_many(planes.masks.numpy())
    out = []
    for i in range(len(planes)):
        x1, y1, x2, y2 = (float(v) for v in planes.boxes[i])
        entry = {"id": i + 1, "score": round(float(planes.scores[i]), 5),
                 "bbox": [round(x1, 2), round(y1, 2), round(x2 - x1, 2), round(y2 - y1, 2)],
                 "area": int(planes.masks[i].sum()), "segmentation": rles[i]}
        if planes.planes is not None:
            p = planes.planes[i].tolist()
            entry["plane"] = None if any(np.isnan(p)) else [round(v, 6) for v in p]
        out.append(entry)
    return {"image": image, "width": width, "height": height, "planes": out}


def _image_id(stem: str, index: int) -> int:
    return int(stem) if stem.isdigit() else index + 1


class _DepthSource:
    def __init__(self, depth_dir: Optional[str], intrinsics_file: Optional[str]):
        self.dir = Path(depth_dir) if depth_dir else None
        self.intrinsics = None
        if self.dir is None:
            if intrinsics_file:
                raise InputError("--intrinsics needs --depth DIR")
            return
        if not self.dir.is_dir():
            raise InputError(f"{self.dir}: no such depth directory")
        if not intrinsics_file:
            guess = self.dir.parent / "intrinsics.json"
            if not guess.is_file():
                raise InputError(f"--depth {self.dir} needs --intrinsics FILE (no {guess})")
            intrinsics_file = str(guess)
        data = read_json(intrinsics_file)
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise InputError(f"{intrinsics_file}: intrinsics lack {', '.join(missing)}")
        self.intrinsics = data
        self.scale = float(data.get("depth_scale", 1000.0))

    def load(self, stem: str, shape) -> Optional[np.ndarray]:
        if self.dir is None:
            return None
        path = self.dir / f"{stem}.png"
        depth = read_depth_png(path, self.scale)
        if depth.shape != tuple(shape[:2]):
            raise InputError(f"{path}: depth is {depth.shape[1]}x{depth.shape[0]} but the image is "
                             f"{shape[1]}x{shape[0]}")
        return depth


def write_image_outputs(out_dir: Path, stem: str, image_name: str, rgb: np.ndarray, planes: Planes,
                        *, banner: Optional[str] = None) -> dict:
    h, w = rgb.shape[:2]
    record = planes_to_json(planes, image=image_name, width=w, height=h)
    sorted_planes = planes.sorted()
    write_image_atomic(out_dir / f"{stem}_labels.png", sorted_planes.to_label_map())
    write_image_atomic(out_dir / f"{stem}_overlay.jpg", draw_overlay(rgb, sorted_planes, banner=banner), quality=90)
    write_json_atomic(out_dir / f"{stem}.json", record)
    return record


def predict_images(model, paths: list[Path], out_dir: Path, *, score_threshold=None, nms=None,
                   depth: Optional[_DepthSource] = None, progress: bool = True, banner: Optional[str] = None,
                   log=print) -> PredictReport:
    from tqdm import tqdm

    report = PredictReport()
    results = []
    t0 = time.perf_counter()
    stems = _unique_stems(paths)
    bar = tqdm(list(zip(paths, stems)), desc="predict", unit="img", disable=not progress or len(paths) < 2,
               file=sys.stderr)
    for index, (path, stem) in enumerate(bar):
        try:
            rgb = read_rgb(path)
            d = depth.load(stem, rgb.shape) if depth is not None else None
            planes = model.predict(rgb, score_threshold=score_threshold, nms=nms, depth=d,
                                   intrinsics=depth.intrinsics if depth is not None else None)
            record = write_image_outputs(out_dir, stem, path.name, rgb, planes, banner=banner)
        except PlaneSegError as e:
            report.failed.append((str(path), str(e)))
            bar.write(f"planeseg predict: skipped: {e}", file=sys.stderr)
            continue
        image_id = _image_id(stem, index)
        for p in record["planes"]:
            results.append({"image_id": image_id, "file_name": path.name, "category_id": 1,
                            "segmentation": p["segmentation"], "bbox": p["bbox"], "score": p["score"]})
        report.done += 1
    report.seconds = time.perf_counter() - t0
    write_json_atomic(out_dir / "results.json", results)
    return report


def _frames(kind: str, target) -> Iterator[tuple[int, Optional[np.ndarray]]]:
    import cv2

    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        raise InputError(f"{target}: cannot open {'camera' if kind == 'camera' else 'video file'}")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if kind == "video" else -1
    index = 0
    failures_in_a_row = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                if kind == "video" and 0 < n and index < n and failures_in_a_row < 10:
                    # a corrupt frame inside the file: report it and try the next one
                    failures_in_a_row += 1
                    yield index, None
                    index += 1
                    continue
                break
            failures_in_a_row = 0
            yield index, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            index += 1
    finally:
        cap.release()


def predict_video(model, kind: str, target, out_dir: Path, *, score_threshold=None, nms=None, progress=True,
                  max_frames: Optional[int] = None, banner: Optional[str] = None) -> PredictReport:
    """Video file or camera: OUT/<stem>.jsonl (one JSON object per frame, with "frame" and "time_ms") and an
    annotated OUT/<stem>_overlay.mp4. A frame that cannot be decoded is reported and skipped."""
    import cv2
    from tqdm import tqdm

    stem = Path(target).stem if kind == "video" else f"camera{target}"
    report = PredictReport()
    t0 = time.perf_counter()
    writer = None
    video_tmp = out_dir / f".{stem}_overlay.tmp.mp4"
    jsonl_tmp = out_dir / f".{stem}.tmp.jsonl"
    total = None
    if kind == "video":
        cap = cv2.VideoCapture(str(target))
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
        fps_in = cap.get(cv2.CAP_PROP_FPS) or 30.0
        cap.release()
    else:
        fps_in = 30.0
    try:
        with open(jsonl_tmp, "w") as jl:
            bar = tqdm(_frames(kind, str(target) if kind == "video" else int(target)), total=total, desc="predict",
                       unit="frame", disable=not progress, file=sys.stderr)
            fps_smooth = None
            for index, rgb in bar:
                if max_frames is not None and index >= max_frames:
                    break
                if rgb is None:
                    report.failed.append((f"{target}#frame{index}", "frame could not be decoded"))
                    bar.write(f"planeseg predict: skipped: {target}: frame {index} could not be decoded",
                              file=sys.stderr)
                    continue
                planes, seconds = model.timed_predict(rgb, score_threshold=score_threshold, nms=nms)
                fps = 1.0 / max(seconds, 1e-6)
                fps_smooth = fps if fps_smooth is None else 0.9 * fps_smooth + 0.1 * fps
                record = planes_to_json(planes, image=f"{stem}#{index}", width=rgb.shape[1], height=rgb.shape[0])
                record["frame"] = index
                record["time_ms"] = round(seconds * 1000, 2)
                jl.write(json.dumps(record) + "\n")
                text = f"{fps_smooth:.1f} FPS" + (f"  {banner}" if banner else "")
                overlay = draw_overlay(rgb, planes.sorted(), banner=text)
                if writer is None:
                    writer = cv2.VideoWriter(str(video_tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps_in,
                                             (rgb.shape[1], rgb.shape[0]))
                writer.write(cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))
                report.done += 1
        if writer is not None:
            writer.release()
            writer = None
            video_tmp.replace(out_dir / f"{stem}_overlay.mp4")
        jsonl_tmp.replace(out_dir / f"{stem}.jsonl")
    finally:
        if writer is not None:
            writer.release()
        for tmp in (video_tmp, jsonl_tmp):
            if tmp.exists():
                tmp.unlink()
    report.seconds = time.perf_counter() - t0
    return report
