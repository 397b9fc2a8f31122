"""RGB-D frames and dataset readers that all yield one frame type, :class:`RGBDFrame`.

Every reader is a lazy, picklable sequence: building it only lists files (cheap, so a 70,000-frame dataset
opens instantly and can be sharded), ``reader[i]`` loads frame ``i``. ``reader.names`` are unique,
file-system-safe stems, used for ``labels/<stem>.png``.

    reader = open_rgbd("recordings/rgbd_dataset_freiburg1_xyz")      # format detected
    frame = reader[0]            # RGBDFrame(rgb (H,W,3) uint8, depth (H,W) float32 m, intrinsics, name,
                                 #           pose (4,4) camera-to-world or None, timestamp float or None)

Formats (``FORMATS``): ``generic`` (DESIGN.md: rgb/, depth/, intrinsics.json), ``tum`` (rgb.txt/depth.txt),
``nyu`` (the labelled ``.mat`` file, or raw PGM/PPM frames), ``scannet`` (SensReader export: color/, depth/,
intrinsic/), ``2d3ds`` (Stanford 2D-3D-S rgb/, depth/, pose/), ``planenet`` (PlaneNet/PlaneAE ``.npz`` samples,
with plane ground truth), ``7scenes`` (Microsoft 7-Scenes frame-NNNNNN.{color.png|jpg,depth.png,pose.txt}; depth
re-projected into the colour camera). The dataset-specific readers live in ``rgbd_<format>.py`` next to this file.

Conventions: depth in metres, 0 = missing (never NaN); camera axes OpenCV (x right, y down, z forward).

Poses and time (what SLAM and sequence tools read; every reader fills them where its dataset has them):

- ``frame.pose``: (4, 4) float64 camera-to-world T_world_camera (X_world = R X_cam + t), or None where the
  dataset has no pose for that frame. TUM: the ``groundtruth.txt`` row nearest the colour frame's time within
  20 ms; 7-Scenes: ``frame-NNNNNN.pose.txt``; ScanNet: ``pose/<i>.txt``; 2D-3D-S: ``pose/*.json``.
- ``frame.timestamp``: float seconds where the dataset has a clock (TUM: the colour image's own timestamp),
  else the frame number of the file name (7-Scenes ``frame-000042`` -> 42.0), or None.
- Frames come in time order for sequences (TUM, 7-Scenes), so ``reader[i]`` and ``reader[i + 1]`` are neighbours.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Optional, Sequence

import numpy as np

from ..errors import InputError
from ..utils.io import read_depth_png, read_rgb

RGB_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp")


# ---------------------------------------------------------------------------------------------- intrinsics
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` × ``height`` (pixel centres at integer coordinates,
    so u = fx·X/Z + cx). ``fy`` may be negative (ICL-NUIM's convention); ``fx`` and ``fy`` must be non-zero."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 0   # 0 = unknown (not checked against the depth map)
    height: int = 0

    def __post_init__(self):
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
                raise InputError(f"intrinsics: {name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.fx == 0 or self.fy == 0:
            raise InputError(f"intrinsics: fx and fy must be non-zero, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_any(cls, value, *, width: int = 0, height: int = 0) -> "Intrinsics":
        """Accept an Intrinsics, a dict with fx fy cx cy [width height], a 3×3 (or 4×4) K matrix,
        or a sequence (fx, fy, cx, cy). ``None`` raises an InputError."""
        if value is None:
            raise InputError("intrinsics are missing: give fx, fy, cx, cy (e.g. an intrinsics.json)")
        if isinstance(value, Intrinsics):
            return value
        if isinstance(value, dict):
            missing = [k for k in ("fx", "fy", "cx", "cy") if k not in value]
            if missing:
                raise InputError(f"intrinsics: missing {', '.join(missing)} (have {sorted(value)})")
            try:
                return cls(float(value["fx"]), float(value["fy"]), float(value["cx"]), float(value["cy"]),
                           int(value.get("width", width) or 0), int(value.get("height", height) or 0))
            except (TypeError, ValueError) as e:
                raise InputError(f"intrinsics: not numbers ({e})") from None
        a = np.asarray(value, dtype=np.float64)
        if a.shape in ((3, 3), (4, 4)):
            return cls(float(a[0, 0]), float(a[1, 1]), float(a[0, 2]), float(a[1, 2]), width, height)
        if a.shape == (4,):
            return cls(*(float(x) for x in a), width, height)
        raise InputError(f"intrinsics: expected a dict, a 3x3 matrix or (fx, fy, cx, cy), got shape {a.shape}")

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera for an image resized to ``width`` × ``height``."""
        if not (self.width and self.height):
            raise InputError("intrinsics: cannot rescale without the original width and height")
        sx, sy = width / self.width, height / self.height
        # pixel centres at integers: a pixel edge at -0.5 stays at -0.5
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
                          width, height)

    def with_size(self, width: int, height: int) -> "Intrinsics":
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, width, height)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def as_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height}


# ---------------------------------------------------------------------------------------------- the frame
@dataclass
class RGBDFrame:
    """One RGB-D frame.

    name:       unique, file-system-safe stem within its dataset
    depth:      (H, W) float32 metres, 0 = missing
    intrinsics: pinhole intrinsics of the depth map (= of ``rgb``: they are registered)
    rgb:        optional (H, W, 3) uint8 RGB, same size as depth
    pose:       optional (4, 4) float64 camera-to-world T_world_camera
    timestamp:  optional seconds
    gt_labels:  optional (H, W) uint16 plane instance ground truth (0 = non-planar), where the dataset has it
    gt_planes:  optional (K, 4) float32 [nx, ny, nz, d] (n·X + d = 0, d ≥ 0) for gt_labels 1..K
    rgb_path:   the file ``rgb`` was read from unchanged, if any (labellers reference it instead of copying)
    source:     a path or description for messages
    """

    name: str
    depth: np.ndarray
    intrinsics: Intrinsics
    rgb: Optional[np.ndarray] = None
    pose: Optional[np.ndarray] = None
    timestamp: Optional[float] = None
    gt_labels: Optional[np.ndarray] = None
    gt_planes: Optional[np.ndarray] = None
    rgb_path: Optional[Path] = None
    source: str = ""

    def __post_init__(self):
        where = self.source or self.name
        depth = np.asarray(self.depth)
        if depth.ndim != 2:
            raise InputError(f"{where}: depth must be (H, W), got shape {depth.shape}")
        self.depth = sanitize_depth(depth)
        h, w = self.depth.shape
        if self.rgb is not None:
            rgb = np.asarray(self.rgb)
            if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
                raise InputError(f"{where}: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
            if rgb.shape[:2] != (h, w):
                raise InputError(f"{where}: RGB is {rgb.shape[1]}x{rgb.shape[0]} but depth is {w}x{h}; "
                                 "they must be registered and the same size")
        if not isinstance(self.intrinsics, Intrinsics):
            self.intrinsics = Intrinsics.from_any(self.intrinsics, width=w, height=h)
        k = self.intrinsics
        if k.width and k.height and (k.width, k.height) != (w, h):
            raise InputError(f"{where}: intrinsics are for {k.width}x{k.height} but depth is {w}x{h}")
        if not (k.width and k.height):
            self.intrinsics = k.with_size(w, h)

    @property
    def size(self) -> tuple[int, int]:
        """(H, W)"""
        return self.depth.shape

    def __repr__(self) -> str:
        h, w = self.depth.shape
        extra = "".join([", rgb" if self.rgb is not None else "", ", pose" if self.pose is not None else "",
                         ", gt" if self.gt_labels is not None else ""])
        return f"RGBDFrame({self.name!r}, {w}x{h}{extra})"


def sanitize_depth(depth: np.ndarray, *, max_depth_m: float = 1e4) -> np.ndarray:
    """(H, W) any numeric -> (H, W) float32 metres with NaN, ±inf, negatives and absurd values set to 0 (missing)."""
    d = np.asarray(depth, dtype=np.float32)
    bad = ~np.isfinite(d) | (d < 0) | (d > max_depth_m)
    if bad.any():
        d = d.copy()
        d[bad] = 0.0
    return d


# ---------------------------------------------------------------------------------------------- readers
class RGBDReader(Sequence):
    """Base class: a lazy sequence of frames. Subclasses fill ``self.names`` (and whatever they need to load
    a frame) in ``__init__`` and implement ``load(i)``; everything stored must be picklable."""

    format: str = ""

    def __init__(self, root):
        self.root = Path(root)
        self.names: list[str] = []

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range (0..{n - 1})")
        return self.load(i % n)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for i in range(len(self)):
            yield self.load(i)

    def load(self, i: int) -> RGBDFrame:
        raise NotImplementedError

    @classmethod
    def detect(cls, root: Path) -> bool:
        """True if ``root`` looks like this format."""
        return False

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r}, {len(self)} frames)"


def safe_stem(text: str) -> str:
    """A file-system-safe stem: keeps letters, digits, '.', '-', '_'; other characters become '_'."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._")
    return s or "frame"


def find_rgb(folder: Path, stem: str) -> Optional[Path]:
    for suf in RGB_SUFFIXES:
        for p in (folder / (stem + suf), folder / (stem + suf.upper())):
            if p.is_file():
                return p
    return None


def load_intrinsics_json(path: Path) -> tuple[Intrinsics, Optional[float]]:
    """intrinsics.json -> (Intrinsics, depth_scale or None). Raises InputError naming the file."""
    from ..utils.io import read_json

    d = read_json(path)
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected a JSON object with fx, fy, cx, cy")
    try:
        k = Intrinsics.from_any(d)
    except InputError as e:
        raise InputError(f"{path}: {e}") from None
    scale = d.get("depth_scale")
    if scale is not None:
        try:
            scale = float(scale)
        except (TypeError, ValueError):
            raise InputError(f"{path}: depth_scale must be a number, got {scale!r}") from None
        if not (scale > 0 and math.isfinite(scale)):
            raise InputError(f"{path}: depth_scale must be > 0, got {scale}")
    return k, scale


class GenericReader(RGBDReader):
    """DESIGN.md's generic layout: ``rgb/<stem>.png|jpg``, ``depth/<stem>.png`` (uint16, same size and stem),
    ``intrinsics.json`` = {fx, fy, cx, cy, width, height, depth_scale} with metres = raw / depth_scale.

    Frames are the depth files; a frame without an RGB file has ``rgb=None``. Where the folder also holds
    ``labels/<stem>.png`` (and an ``annotations.json`` with ``plane`` fields, as ``planeseg synth`` writes),
    they become ``gt_labels`` / ``gt_planes``.
    """

    format = "generic"

    def __init__(self, root, *, depth_scale: Optional[float] = None, intrinsics=None):
        super().__init__(root)
        root = self.root
        depth_dir = root / "depth"
        if not depth_dir.is_dir():
            raise InputError(f"{root}: not a generic RGB-D folder (no depth/ sub-folder)")
        if intrinsics is None:
            kpath = root / "intrinsics.json"
            if not kpath.is_file():
                raise InputError(f"{kpath}: missing (the generic layout needs intrinsics.json with "
                                 "fx, fy, cx, cy, width, height, depth_scale)")
            self.intrinsics, file_scale = load_intrinsics_json(kpath)
        else:
            self.intrinsics, file_scale = Intrinsics.from_any(intrinsics), None
        self.depth_scale = float(depth_scale or file_scale or 0)
        if not self.depth_scale:
            raise InputError(f"{root / 'intrinsics.json'}: no depth_scale (metres = raw / depth_scale)")
        self.depth_paths = sorted(p for p in depth_dir.iterdir() if p.suffix.lower() == ".png" and p.is_file()
                                  and not p.name.startswith("."))
        self.names = [p.stem for p in self.depth_paths]
        self._gt_planes: Optional[dict] = None

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "depth").is_dir() and (root / "intrinsics.json").is_file()

    def _planes_for(self, name: str) -> Optional[np.ndarray]:
        if self._gt_planes is None:
            self._gt_planes = {}
            ann = self.root / "annotations.json"
            if ann.is_file():
                try:
                    coco = json.loads(ann.read_text())
                    stem_of = {im["id"]: Path(im["file_name"]).stem for im in coco.get("images", [])}
                    per: dict = {}
                    for a in coco.get("annotations", []):
                        if "plane" in a and a["image_id"] in stem_of:
                            per.setdefault(stem_of[a["image_id"]], []).append(a["plane"])
                    self._gt_planes = {k: np.asarray(v, np.float32).reshape(-1, 4) for k, v in per.items()}
                except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                    self._gt_planes = {}  # ground truth is optional; a bad file only loses it
        return self._gt_planes.get(name)

    def load(self, i: int) -> RGBDFrame:
        dpath = self.depth_paths[i]
        name = self.names[i]
        depth = read_depth_png(dpath, self.depth_scale)
        rgb_path = find_rgb(self.root / "rgb", name)
        rgb = read_rgb(rgb_path) if rgb_path is not None else None
        if rgb is not None and rgb.shape[:2] != depth.shape:
            raise InputError(f"{rgb_path}: RGB is {rgb.shape[1]}x{rgb.shape[0]} but {dpath.name} is "
                             f"{depth.shape[1]}x{depth.shape[0]}")
        labels = planes = None
        lpath = self.root / "labels" / f"{name}.png"
        if lpath.is_file():
            from PIL import Image

            labels = np.asarray(Image.open(lpath)).astype(np.uint16)
            planes = self._planes_for(name)
        return RGBDFrame(name=name, depth=depth, intrinsics=self.intrinsics, rgb=rgb, gt_labels=labels,
                         gt_planes=planes, rgb_path=rgb_path, source=str(dpath))


# ---------------------------------------------------------------------------------------------- helpers
def quaternion_pose(tx, ty, tz, qx, qy, qz, qw) -> np.ndarray:
    """Translation + unit quaternion (x, y, z, w) -> (4, 4) float64 homogeneous transform."""
    q = np.array([qw, qx, qy, qz], dtype=np.float64)
    norm = np.linalg.norm(q)
    if not norm > 0:
        raise InputError("pose: zero quaternion")
    w, x, y, z = q / norm
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = (tx, ty, tz)
    return T


def reproject_depth(depth: np.ndarray, src: Intrinsics, dst: Intrinsics, rotation: np.ndarray,
                    translation: np.ndarray) -> np.ndarray:
    """Warp a depth map into another camera (e.g. IR → RGB) with a z-buffer.

    depth (H, W) float32 m in the source camera; X_dst = rotation @ X_src + translation (metres);
    returns (dst.height, dst.width) float32 m, 0 where nothing projects (nearest surface wins).
    """
    h, w = depth.shape
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - src.cx) / src.fx * z, (v - src.cy) / src.fy * z, z], 1)
    pts = pts @ np.asarray(rotation, np.float64).T + np.asarray(translation, np.float64)
    zd = pts[:, 2]
    front = zd > 1e-6
    pts, zd = pts[front], zd[front]
    ud = np.rint(pts[:, 0] / zd * dst.fx + dst.cx).astype(np.int64)
    vd = np.rint(pts[:, 1] / zd * dst.fy + dst.cy).astype(np.int64)
    inside = (ud >= 0) & (ud < dst.width) & (vd >= 0) & (vd < dst.height)
    ud, vd, zd = ud[inside], vd[inside], zd[inside]
    out = np.zeros((dst.height, dst.width), np.float32)
    lin = vd * dst.width + ud
    order = np.argsort(zd, kind="stable")
    # the first occurrence of each target pixel in depth order is the nearest surface (z-buffer)
    first_lin, first_pos = np.unique(lin[order], return_index=True)
    out.reshape(-1)[first_lin] = zd[order][first_pos]
    return out


# ---------------------------------------------------------------------------------------------- registry
def _registry() -> dict[str, Callable]:
    from .rgbd_2d3ds import Stanford2D3DSReader
    from .rgbd_7scenes import SevenScenesReader
    from .rgbd_nyu import open_nyu
    from .rgbd_planenet import PlaneNetNpzReader
    from .rgbd_scannet import ScanNetReader
    from .rgbd_tum import TUMReader

    return {"generic": GenericReader, "tum": TUMReader, "nyu": open_nyu, "scannet": ScanNetReader,
            "2d3ds": Stanford2D3DSReader, "planenet": PlaneNetNpzReader, "7scenes": SevenScenesReader}


FORMATS = ("generic", "tum", "nyu", "scannet", "2d3ds", "planenet", "7scenes")


def detect_format(root) -> str:
    """Name of the format of ``root`` (a folder, or a .mat / .npz file). Raises InputError if none fits."""
    root = Path(root)
    if not root.exists():
        raise InputError(f"{root}: no such file or folder")
    from .rgbd_2d3ds import Stanford2D3DSReader
    from .rgbd_7scenes import SevenScenesReader
    from .rgbd_nyu import NYUMatReader, NYURawReader
    from .rgbd_planenet import PlaneNetNpzReader
    from .rgbd_scannet import ScanNetReader
    from .rgbd_tum import TUMReader

    # most specific first: generic last because ScanNet/2D-3D-S folders also have depth/ sub-folders
    for name, cls in (("tum", TUMReader), ("7scenes", SevenScenesReader), ("scannet", ScanNetReader),
                      ("2d3ds", Stanford2D3DSReader),
                      ("generic", GenericReader), ("nyu", NYUMatReader), ("planenet", PlaneNetNpzReader),
                      ("nyu", NYURawReader)):
        if cls.detect(root):
            return name
    raise InputError(f"{root}: cannot tell the RGB-D format; pass one of {', '.join(FORMATS)} "
                     "(generic needs rgb/, depth/ and intrinsics.json)")


def open_rgbd(root, format: Optional[str] = None, **options) -> RGBDReader:
    """Open an RGB-D dataset. ``format`` None or "auto" detects it; ``options`` go to the reader."""
    root = Path(root)
    if not root.exists():
        raise InputError(f"{root}: no such file or folder")
    fmt = detect_format(root) if format in (None, "auto") else format
    registry = _registry()
    if fmt not in registry:
        raise InputError(f"unknown RGB-D format {fmt!r}; choose one of {', '.join(FORMATS)}")
    return registry[fmt](root, **options)


__all__ = ["Intrinsics", "RGBDFrame", "RGBDReader", "GenericReader", "open_rgbd", "detect_format", "FORMATS",
           "sanitize_depth", "reproject_depth", "quaternion_pose", "safe_stem"]
