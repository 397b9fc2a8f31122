"""Training labels from labeller output: which labelled planes a network is trained on, and where it is told
nothing (ignore regions).

    planeseg label --rgbd SEQ --out OUT --training-labels [--min-area 0.01 --fragments ignore --border-ignore 2]
    planeseg label --rgbd SEQ --out OUT --resume --training-labels --holdout 0.2 --holdout-gap 1.0

The labeller (``planeseg label``) reports every planar segment it finds, down to 1/1000 of the image: on real
frames ~60 per image, most of them fragments of clutter (shelves, keyboards, papers). A *training label* is:

- **a plane** = a labelled instance covering at least ``min_area`` of the image (default 1 %, as the bundled model
  is trained and evaluated). Enclosed holes in it that have no depth (dark or shiny spots: screens, black plastic)
  or are tiny (< ``small_hole`` of the image) are filled: the sensor saw nothing there, the plane goes on. With
  ``grow_no_depth`` (ΔE, ``--grow-no-depth``) a plane also takes the depth-less pixels that continue it
  (``labelling/depthless.py``).
- **ignore regions**, written as COCO crowd annotations (``iscrowd: 1``, RLE, ``"ignore": reason``), which the
  trainer reads as "no loss here" and COCO evaluation as "detections here are neither right nor wrong":
  ``fragments``: the labelled instances under ``min_area`` (they are planar, so calling them background would
  teach the network that they are not; ``--fragments drop`` makes them background instead);
  ``no_depth``: pixels without depth that no plane covers (the sensor's blind border, windows, far walls: the
  labeller could not tell what they are);
  ``border``: a band of ``border_px`` pixels on each side of every plane's outline, where depth and colour
  disagree by a pixel or two (7-Scenes after registration, TUM after syncing: bench/sevenscenes_registration.py,
  bench/tum_depth_sync.py) and where the labeller's fine stage places the boundary to a pixel or so.
  Plane masks themselves keep their band pixels, so boxes are not shrunk.

One crowd annotation per reason and image. Output files in the labeller's OUT folder (``file_name`` relative to
it, as the labeller writes them): ``training_labels.json`` (every frame), or with ``holdout`` a time split:
``training_labels_train.json`` (frames up to ``holdout_gap_s`` before the hold-out), ``training_labels_holdout.json``
(the last ``holdout`` fraction of the frames by time stamp) and ``annotations_holdout.json`` (all labelled planes of
the hold-out frames, no ignore regions: for "all labelled planes" evaluation). Image entries carry ``frame``,
``timestamp`` and ``pose`` (camera-to-world) where the reader has them.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from ..errors import InputError
from ..utils.io import read_json, write_json_atomic
from ..utils.rle import encode

IGNORE_REASONS = ("fragments", "no_depth", "border")


@dataclass(frozen=True)
class TrainingLabelRules:
    min_area: float = 0.01        # a plane covers at least this fraction of the image
    fragments: str = "ignore"     # instances under min_area: "ignore" (crowd region) or "drop" (background)
    no_depth: str = "ignore"      # depth-less pixels no plane covers: "ignore" or "background"
    border_px: int = 2            # ignore band on each side of a plane's outline (0: none)
    fill_holes: bool = True       # fill enclosed depth-less or tiny holes of a plane
    small_hole: float = 0.0005    # "tiny" hole: under this fraction of the image
    grow_no_depth: float = 0.0    # > 0: depth-less pixels continuing a plane within this ΔE join it (depthless.py)

    def validate(self) -> "TrainingLabelRules":
        if not 0.0 <= self.min_area < 1.0:
            raise InputError(f"--min-area must be in [0, 1), got {self.min_area}")
        if self.fragments not in ("ignore", "drop"):
            raise InputError(f"--fragments must be 'ignore' or 'drop', got {self.fragments!r}")
        if self.no_depth not in ("ignore", "background"):
            raise InputError(f"--no-depth must be 'ignore' or 'background', got {self.no_depth!r}")
        if self.border_px < 0:
            raise InputError(f"--border-ignore must be >= 0 pixels, got {self.border_px}")
        if not 0.0 <= self.small_hole < 1.0:
            raise InputError(f"small_hole must be in [0, 1), got {self.small_hole}")
        if not (0.0 <= self.grow_no_depth < 100.0):
            raise InputError(f"--grow-no-depth must be a colour distance (ΔE) in [0, 100), 0 = off; "
                             f"got {self.grow_no_depth}")
        return self


@dataclass
class FrameLabels:
    """Training labels of one frame: ``planes`` = [(instance index k of the label map's k + 1, mask)],
    ``ignore`` = {reason: mask} (non-empty masks only)."""
    planes: list
    ignore: dict


def _fill_holes(mask: np.ndarray, free: np.ndarray, no_depth: np.ndarray, small_px: int) -> np.ndarray:
    """Fill the enclosed holes of ``mask`` made only of ``free`` pixels that are mostly depth-less or tiny."""
    inv = (~mask).astype(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 1:
        return mask
    h, w = mask.shape
    x, y, bw, bh, area = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3], stats[:, 4]
    enclosed = (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)  # does not touch the image border
    enclosed[0] = False  # label 0 is the mask itself
    cand = np.nonzero(enclosed)[0]
    if len(cand) == 0:
        return mask
    flat = comp.ravel()
    ids = flat[flat > 0]
    not_free = np.bincount(ids, weights=(~free).ravel()[flat > 0], minlength=n)
    depthless = np.bincount(ids, weights=no_depth.ravel()[flat > 0], minlength=n)
    ok = np.zeros(n, bool)
    ok[cand] = (not_free[cand] == 0) & ((depthless[cand] >= 0.5 * area[cand]) | (area[cand] < small_px))
    return mask | ok[comp]


def frame_training_labels(label_map: np.ndarray, depth_valid: Optional[np.ndarray],
                          rules: TrainingLabelRules, *, rgb: Optional[np.ndarray] = None,
                          equations: Optional[list] = None, intrinsics=None) -> FrameLabels:
    """label_map (H, W) uint16 (k = instance k - 1, 0 = none); depth_valid (H, W) bool or None (unknown:
    no ``no_depth`` region and only tiny holes filled). ``rules.grow_no_depth`` needs ``rgb`` (H, W, 3) uint8,
    ``equations`` (instance k's [nx, ny, nz, d] at index k) and ``intrinsics``."""
    h, w = label_map.shape
    n = int(label_map.max())
    areas = np.bincount(label_map.ravel(), minlength=n + 1)
    big = areas >= rules.min_area * h * w  # big[k]: instance k (label k) is a plane; big[0] is unused
    big[0] = False
    no_depth = ~depth_valid if depth_valid is not None else np.zeros((h, w), bool)
    unlabelled = label_map == 0
    small_px = int(math.ceil(rules.small_hole * h * w))
    planes = []
    for label in np.nonzero(big)[0]:
        mask = label_map == label
        if rules.fill_holes:
            mask = _fill_holes(mask, unlabelled, no_depth, small_px)
        planes.append((int(label) - 1, mask))
    if rules.grow_no_depth > 0 and depth_valid is not None and planes:
        if rgb is None or equations is None or intrinsics is None:
            raise InputError("--grow-no-depth needs the frame's RGB image, plane equations and intrinsics")
        from .depthless import GrowParams, grow_into_no_depth

        grown = grow_into_no_depth([m for _, m in planes], [equations[k] for k, _ in planes], no_depth, unlabelled,
                                   rgb, intrinsics, GrowParams(max_colour=rules.grow_no_depth))
        planes = [(k, m) for (k, _), m in zip(planes, grown)]
    covered = np.zeros((h, w), bool)
    for _, m in planes:
        covered |= m
    ignore = {}
    if rules.fragments == "ignore":
        frag = (label_map > 0) & ~big[label_map] & ~covered
        ignore["fragments"] = frag
    if rules.no_depth == "ignore":
        ignore["no_depth"] = no_depth & ~covered & unlabelled
    if rules.border_px > 0 and planes:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rules.border_px + 1, 2 * rules.border_px + 1))
        band = np.zeros((h, w), bool)
        for _, m in planes:
            m8 = m.astype(np.uint8)
            # erode's default border keeps the image edge from eroding: no band along the frame's own edge
            band |= cv2.dilate(m8, kernel).astype(bool) & ~cv2.erode(m8, kernel).astype(bool)
        ignore["border"] = band
    return FrameLabels(planes=planes, ignore={r: m for r, m in ignore.items() if m.any()})


# ---------------------------------------------------------------------------------------------- files
def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    x0, y0 = int(xs.min()), int(ys.min())
    return [x0, y0, int(xs.max()) + 1 - x0, int(ys.max()) + 1 - y0]


def _coco(images: list, annotations: list, info: dict) -> dict:
    return {"info": info, "licenses": [], "categories": [{"id": 1, "name": "plane", "supercategory": "plane"}],
            "images": images, "annotations": [dict(a, id=i + 1) for i, a in enumerate(annotations)]}


def holdout_split(timestamps: list, fraction: float, gap_s: float) -> tuple[list[int], list[int]]:
    """Indices (train, holdout): the last ``fraction`` of the frames by time are held out, training frames end
    at least ``gap_s`` before the first held-out one."""
    if not 0.0 < fraction < 1.0:
        raise InputError(f"--holdout must be between 0 and 1, got {fraction}")
    order = sorted(range(len(timestamps)), key=lambda i: timestamps[i])
    n_hold = max(1, int(math.ceil(fraction * len(order))))
    hold = order[len(order) - n_hold:]
    start = timestamps[hold[0]]
    train = [i for i in order[:len(order) - n_hold] if timestamps[i] <= start - gap_s]
    if not train:
        raise InputError(f"--holdout {fraction} --holdout-gap {gap_s}: no training frame is left")
    return train, hold


def write_training_labels(out, reader, rules: TrainingLabelRules, *, holdout: Optional[float] = None,
                          holdout_gap_s: float = 1.0, progress: bool = True) -> dict:
    """Training-label files for the labeller output folder ``out`` (frames/, labels/) of ``reader``'s frames.
    Returns {"files": {name: path}, "frames": n, "planes": n, "ignored_pct": {reason: % of pixels}}."""
    from PIL import Image

    out = Path(out)
    rules = rules.validate()
    names = list(reader.names)
    done = [i for i, name in enumerate(names) if (out / "frames" / f"{name}.json").is_file()]
    if not done:
        raise InputError(f"{out / 'frames'}: no labelled frame (run planeseg label first)")
    times = list(getattr(reader, "timestamps", None) or [None] * len(names))
    images, kept_anns, raw_anns = {}, {}, {}
    ignored = {r: 0 for r in IGNORE_REASONS}
    pixels = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(done), desc="training labels", unit="frame", dynamic_ncols=True)
    for i in done:
        name = names[i]
        rec = read_json(out / "frames" / f"{name}.json")
        label_map = np.asarray(Image.open(out / "labels" / f"{name}.png")).astype(np.uint16)
        if label_map.shape != (rec["height"], rec["width"]) or int(label_map.max()) > len(rec["annotations"]):
            raise InputError(f"{out / 'labels' / (name + '.png')}: does not match frames/{name}.json")
        frame = reader[i]
        try:
            result = frame_training_labels(label_map, frame.depth > 0, rules, rgb=frame.rgb,
                                           equations=[a["plane"] for a in rec["annotations"]],
                                           intrinsics=frame.intrinsics)
        except InputError as e:  # e.g. --grow-no-depth on a frame without RGB: name the frame
            raise InputError(f"frame {name}: {e}") from None
        image_id = i + 1  # as the labeller's annotations.json: dataset index + 1
        image = {"id": image_id, "file_name": rec["file_name"], "width": rec["width"], "height": rec["height"],
                 "frame": name}
        if times[i] is not None:
            image["timestamp"] = float(times[i])
        if frame.pose is not None:
            image["pose"] = np.asarray(frame.pose, float).round(6).tolist()
        if "crop" in rec:
            image["crop"] = rec["crop"]
        images[i] = image
        anns = []
        for k, mask in result.planes:
            src = rec["annotations"][k]
            anns.append({"image_id": image_id, "category_id": 1, "iscrowd": 0, "segmentation": encode(mask),
                         "area": int(mask.sum()), "bbox": _bbox(mask), "plane": src["plane"]})
        for reason, mask in result.ignore.items():
            anns.append({"image_id": image_id, "category_id": 1, "iscrowd": 1, "ignore": reason,
                         "segmentation": encode(mask), "area": int(mask.sum()), "bbox": _bbox(mask)})
            ignored[reason] += int(mask.sum())
        kept_anns[i] = anns
        raw_anns[i] = [{"image_id": image_id, "category_id": 1, "iscrowd": 0, "segmentation": a["segmentation"],
                        "area": a["area"], "bbox": a["bbox"], "plane": a["plane"]} for a in rec["annotations"]]
        pixels += label_map.size
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    info = {"description": "planeseg training labels (NDT-RANSAC planes >= min_area, ignore regions as iscrowd)",
            "rules": asdict(rules), "source": str(out)}
    files = {}

    def dump(filename, idx, anns_of, extra=None):
        path = out / filename
        anns = [a for i in idx for a in anns_of[i]]
        write_json_atomic(path, _coco([images[i] for i in idx], anns, dict(info, **(extra or {}))))
        files[filename] = path

    if holdout is None:
        dump("training_labels.json", done, kept_anns)
    else:
        if any(times[i] is None for i in done):
            raise InputError("--holdout needs time stamps; this dataset's reader has none")
        train, hold = holdout_split([times[i] for i in done], holdout, holdout_gap_s)
        train, hold = [done[j] for j in train], [done[j] for j in hold]
        split = {"holdout_fraction": holdout, "holdout_gap_s": holdout_gap_s,
                 "train_last_timestamp": max(times[i] for i in train),
                 "holdout_first_timestamp": min(times[i] for i in hold)}
        dump("training_labels_train.json", train, kept_anns, {"split": dict(split, part="train")})
        dump("training_labels_holdout.json", hold, kept_anns, {"split": dict(split, part="holdout")})
        dump("annotations_holdout.json", hold, raw_anns, {"split": dict(split, part="holdout, all labelled planes"),
                                                         "description": "planeseg label output, hold-out frames"})
    return {"files": {k: str(v) for k, v in files.items()}, "frames": len(done),
            "planes": sum(1 for i in done for a in kept_anns[i] if not a["iscrowd"]),
            "ignored_pct": {r: round(100.0 * v / max(pixels, 1), 2) for r, v in ignored.items()}}


__all__ = ["TrainingLabelRules", "FrameLabels", "frame_training_labels", "write_training_labels", "holdout_split",
           "IGNORE_REASONS"]
