"""Stanford 2D-3D-Semantics (Armeni et al., 2017) perspective frames.

Files per frame, named ``camera_<uuid>_<room>_frame_<n>_domain_<kind>``: ``rgb/…_rgb.png``,
``depth/…_depth.png`` (uint16, metres = raw / 512, 65535 = missing) and ``pose/…_pose.json``
(``camera_k_matrix`` 3×3 and ``camera_rt_matrix`` 3×4 world→camera). The folder may be an area (with
``data/``), its ``data/`` folder, or any folder holding such files (searched recursively; panoramas skipped).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError
from ..utils.io import read_rgb
from .rgbd import Intrinsics, RGBDFrame, RGBDReader, safe_stem

S2D3DS_DEPTH_SCALE = 512.0
S2D3DS_MISSING = 65535
_DEPTH_SUFFIX = "_domain_depth.png"


def _sibling(depth_path: Path, kind: str, ext: str) -> Optional[Path]:
    prefix = depth_path.name[: -len(_DEPTH_SUFFIX)]
    name = f"{prefix}_domain_{kind}.{ext}"
    for folder in (depth_path.parent.parent / kind, depth_path.parent):
        if (folder / name).is_file():
            return folder / name
    return None


class Stanford2D3DSReader(RGBDReader):
    format = "2d3ds"

    def __init__(self, root):
        super().__init__(root)
        self.depth_paths = sorted(p for p in self.root.rglob(f"*{_DEPTH_SUFFIX}")
                                  if "pano" not in (x.lower() for x in p.relative_to(self.root).parts[:-1]))
        if not self.depth_paths:
            raise InputError(f"{self.root}: no Stanford 2D-3D-S '*{_DEPTH_SUFFIX}' files")
        self.names = [safe_stem(p.name[: -len(_DEPTH_SUFFIX)]) for p in self.depth_paths]

    @classmethod
    def detect(cls, root: Path) -> bool:
        return root.is_dir() and next(root.rglob(f"*{_DEPTH_SUFFIX}"), None) is not None

    def load(self, i: int) -> RGBDFrame:
        from PIL import Image

        dpath = self.depth_paths[i]
        raw = np.asarray(Image.open(dpath))
        if raw.ndim != 2:
            raise InputError(f"{dpath}: depth must be single-channel 16-bit")
        depth = raw.astype(np.float32) / S2D3DS_DEPTH_SCALE
        depth[raw == S2D3DS_MISSING] = 0
        ppath = _sibling(dpath, "pose", "json")
        if ppath is None:
            raise InputError(f"{dpath}: no matching *_domain_pose.json (it holds the camera intrinsics)")
        try:
            meta = json.loads(ppath.read_text())
            K = np.asarray(meta["camera_k_matrix"], np.float64)
            rt = np.asarray(meta["camera_rt_matrix"], np.float64)
        except (json.JSONDecodeError, KeyError, ValueError, TypeError) as e:
            raise InputError(f"{ppath}: bad pose file ({e.__class__.__name__}: {e})") from None
        if K.shape != (3, 3) or rt.shape != (3, 4):
            raise InputError(f"{ppath}: camera_k_matrix must be 3x3 and camera_rt_matrix 3x4")
        world_to_cam = np.vstack([rt, [0, 0, 0, 1]])
        pose = np.linalg.inv(world_to_cam)
        k = Intrinsics.from_any(K, width=depth.shape[1], height=depth.shape[0])
        rpath = _sibling(dpath, "rgb", "png")
        rgb = read_rgb(rpath) if rpath is not None else None
        return RGBDFrame(name=self.names[i], depth=depth, intrinsics=k, rgb=rgb, pose=pose, rgb_path=rpath,
                         source=str(dpath))
