"""ScanNet scenes as exported by its SensReader (``reader.py --export_depth_images --export_color_images
--export_poses --export_intrinsics``): ``color/<i>.jpg`` (1296×968), ``depth/<i>.png`` (640×480 uint16 mm,
0 = missing), ``intrinsic/intrinsic_color.txt`` / ``intrinsic_depth.txt`` (4×4), ``pose/<i>.txt`` (4×4
camera-to-world; rows of -inf mark a lost track).

Frames come at the depth resolution: colour is resized to it. ``intrinsics_from="color"`` (default) uses the
colour calibration scaled to the depth size, as PlaneNet / PlaneRCNN do (ScanNet's depth is aligned to the
colour view); ``"depth"`` uses intrinsic_depth.txt as is.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.io import read_depth_png, read_rgb
from .rgbd import Intrinsics, RGBDFrame, RGBDReader, find_rgb

SCANNET_DEPTH_SCALE = 1000.0


def read_matrix_txt(path: Path, shape=(4, 4)) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        a = np.array([float(x) for x in path.read_text().split()], dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: expected {shape[0]}x{shape[1]} numbers") from None
    if a.size != shape[0] * shape[1]:
        raise InputError(f"{path}: expected {shape[0] * shape[1]} numbers, got {a.size}")
    return a.reshape(shape)


def _numeric_key(p: Path):
    return (0, int(p.stem), "") if p.stem.isdigit() else (1, 0, p.stem)


class ScanNetReader(RGBDReader):
    format = "scannet"

    def __init__(self, root, *, intrinsics_from: str = "color", depth_scale: float = SCANNET_DEPTH_SCALE):
        super().__init__(root)
        root = self.root
        for sub in ("depth", "intrinsic"):
            if not (root / sub).is_dir():
                raise InputError(f"{root}: not a ScanNet export (no {sub}/ folder)")
        self.depth_paths = sorted((p for p in (root / "depth").glob("*.png") if not p.name.startswith(".")),
                                  key=_numeric_key)
        self.names = [p.stem for p in self.depth_paths]
        self.depth_scale = float(depth_scale)
        if intrinsics_from not in ("color", "depth"):
            raise InputError(f"intrinsics_from must be 'color' or 'depth', got {intrinsics_from!r}")
        self.intrinsics_from = intrinsics_from
        self._k_color = None
        if intrinsics_from == "color" and (root / "intrinsic" / "intrinsic_color.txt").is_file():
            self._k_color = read_matrix_txt(root / "intrinsic" / "intrinsic_color.txt")
        self._k_depth = read_matrix_txt(root / "intrinsic" / "intrinsic_depth.txt") \
            if (root / "intrinsic" / "intrinsic_depth.txt").is_file() else None
        if self._k_color is None and self._k_depth is None:
            raise InputError(f"{root / 'intrinsic'}: neither intrinsic_color.txt nor intrinsic_depth.txt")

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "depth").is_dir() and (root / "intrinsic").is_dir()

    def load(self, i: int) -> RGBDFrame:
        import cv2

        dpath = self.depth_paths[i]
        depth = read_depth_png(dpath, self.depth_scale)
        h, w = depth.shape
        cpath = find_rgb(self.root / "color", dpath.stem)
        rgb = read_rgb(cpath) if cpath is not None else None
        if self._k_color is not None and rgb is not None:
            ch, cw = rgb.shape[:2]
            k = Intrinsics.from_any(self._k_color, width=cw, height=ch).scaled(w, h)
        elif self._k_depth is not None:
            k = Intrinsics.from_any(self._k_depth, width=w, height=h)
        else:
            raise InputError(f"{dpath}: no colour image to scale intrinsic_color.txt from and no "
                             "intrinsic_depth.txt")
        resized = rgb is not None and rgb.shape[:2] != (h, w)
        if resized:
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        pose = None
        ppath = self.root / "pose" / f"{dpath.stem}.txt"
        if ppath.is_file():
            pose = read_matrix_txt(ppath)
            if not np.isfinite(pose).all():
                pose = None
        return RGBDFrame(name=self.names[i], depth=depth, intrinsics=k, rgb=rgb, pose=pose,
                         rgb_path=None if resized else cpath, source=str(dpath))
