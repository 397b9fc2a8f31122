"""Cut RGB-D frames to a pixel box, and find the box that a depth camera sees.

    box = depth_field_of_view(reader)             # (x0, y0, x1, y1): where the depth camera sees
    reader = CroppedReader(reader, box)           # every frame cut to it: rgb, depth, ground truth, intrinsics

Why: a registered depth map rarely covers the whole colour image. The Kinect of TUM RGB-D leaves ~40 rows at the
top and ~45 columns at the right without depth, 7-Scenes' wider colour camera ~25 px on every side (together
17-19 % of the image). Labels made from depth know nothing there, yet a plane goes on into that border in the
colour image, so a correct mask is scored as wrong on those pixels: on 7-Scenes redkitchen this border alone
halved the bundled model's mask AP50 (docs/BENCHMARKS.md, "Real rooms: the depth field of view"). Cutting the
frames to the field of view both cameras share, as NYU Depth v2's standard crop does, keeps labels and images
where the sensor can say something. ``planeseg label --crop auto`` does it.

Box convention: x0, y0 inclusive, x1, y1 exclusive pixel indices of the source frame, so the cut frame is
``image[y0:y1, x0:x1]``, ``(x1 - x0) × (y1 - y0)`` pixels, and the principal point moves by (-x0, -y0).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional, Sequence

import numpy as np

from ..errors import InputError
from .rgbd import Intrinsics, RGBDFrame, RGBDReader

#: frames whose depth decides the automatic box (evenly spaced over the whole dataset)
AUTO_SAMPLES = 40
#: a column (row) is inside the field of view if its pixels have depth at least this share as often as the
#: central columns' (rows') median: the border has none at all, the ramp between is the parallax of near surfaces
AUTO_SHARE = 0.5


def parse_box(value) -> Optional[tuple[int, int, int, int]]:
    """None, "auto", "x0,y0,x1,y1" or a 4-sequence -> None, "auto" or a tuple of ints (x1 > x0, y1 > y0)."""
    if value is None or value == "auto":
        return value
    if isinstance(value, str):
        parts = value.replace(" ", "").split(",")
    else:
        parts = list(value)
    try:
        box = tuple(int(p) for p in parts)
    except (TypeError, ValueError):
        raise InputError(f"crop box must be 'auto' or x0,y0,x1,y1 in pixels, got {value!r}") from None
    if len(box) != 4:
        raise InputError(f"crop box must be 'auto' or x0,y0,x1,y1 in pixels, got {value!r}")
    x0, y0, x1, y1 = box
    if x0 < 0 or y0 < 0 or x1 <= x0 or y1 <= y0:
        raise InputError(f"crop box {x0},{y0},{x1},{y1}: need 0 <= x0 < x1 and 0 <= y0 < y1")
    return box


def crop_frame(frame: RGBDFrame, box: Sequence[int]) -> RGBDFrame:
    """``frame`` cut to ``box`` (x0, y0, x1, y1): colour, depth, ground truth and intrinsics; poses unchanged."""
    x0, y0, x1, y1 = (int(v) for v in box)
    h, w = frame.depth.shape
    if x1 > w or y1 > h:
        raise InputError(f"{frame.source or frame.name}: crop box {x0},{y0},{x1},{y1} does not fit a {w}x{h} frame")
    k = frame.intrinsics
    intr = Intrinsics(k.fx, k.fy, k.cx - x0, k.cy - y0, x1 - x0, y1 - y0)
    cut = (slice(y0, y1), slice(x0, x1))
    return replace(frame, depth=frame.depth[cut].copy(), intrinsics=intr,
                   rgb=None if frame.rgb is None else np.ascontiguousarray(frame.rgb[cut]),
                   gt_labels=None if frame.gt_labels is None else frame.gt_labels[cut].copy(),
                   rgb_path=None)  # the cut colour is not a file on disk: writers must save it


def _inside_run(share: np.ndarray, threshold: float) -> tuple[int, int]:
    """The run of indices around the middle where ``share`` >= threshold: (first, last + 1)."""
    n = len(share)
    mid = n // 2
    if threshold <= 0 or share[mid] < threshold:
        raise InputError("the depth maps have no depth in the middle of the image: cannot find the field of view")
    lo = mid
    while lo > 0 and share[lo - 1] >= threshold:
        lo -= 1
    hi = mid + 1
    while hi < n and share[hi] >= threshold:
        hi += 1
    return lo, hi


def depth_field_of_view(reader, *, samples: int = AUTO_SAMPLES, share: float = AUTO_SHARE
                        ) -> tuple[int, int, int, int]:
    """The box (x0, y0, x1, y1) of the columns and rows where ``reader``'s depth maps have depth, judged on up to
    ``samples`` frames spread over the dataset. A column is in if its pixels (in the middle half of the rows)
    have depth at least ``share`` times as often as the median of the middle half of the columns; rows alike.
    The answer depends only on the frames, so every shard of a labelling job gets the same box."""
    n = len(reader)
    if n == 0:
        raise InputError("no frames to find the depth field of view from")
    idx = np.unique(np.linspace(0, n - 1, min(samples, n)).round().astype(int))
    valid = None
    for i in idx:
        d = reader[int(i)].depth > 0
        if valid is None:
            valid = np.zeros(d.shape, np.float64)
        elif d.shape != valid.shape:
            raise InputError(f"frame {reader.names[int(i)]}: {d.shape[1]}x{d.shape[0]}, not "
                             f"{valid.shape[1]}x{valid.shape[0]} like the others; cannot share one crop box")
        valid += d
    h, w = valid.shape
    cols = valid[h // 4: h - h // 4].mean(0)
    rows = valid[:, w // 4: w - w // 4].mean(1)
    x0, x1 = _inside_run(cols, share * float(np.median(cols[w // 4: w - w // 4])))
    y0, y1 = _inside_run(rows, share * float(np.median(rows[h // 4: h - h // 4])))
    return int(x0), int(y0), int(x1), int(y1)


class CroppedReader(RGBDReader):
    """Every frame of ``reader`` cut to ``box`` (see ``crop_frame``); names, timestamps and format unchanged."""

    #: written colour images of cut frames are lossless (a second JPEG generation would alter the evaluation images)
    rgb_extension = ".png"

    def __init__(self, reader: RGBDReader, box: Sequence[int]):
        super().__init__(reader.root)
        self.reader = reader
        self.box = tuple(int(v) for v in box)
        self.names = list(reader.names)
        self.format = reader.format

    @property
    def timestamps(self):
        return getattr(self.reader, "timestamps", None)

    def load(self, i: int) -> RGBDFrame:
        return crop_frame(self.reader[i], self.box)

    def __repr__(self) -> str:
        return f"CroppedReader({self.reader!r}, box={self.box})"


__all__ = ["CroppedReader", "crop_frame", "depth_field_of_view", "parse_box"]
