"""PlaneNet / PlaneAE ``.npz`` samples (Liu et al. CVPR 2018; Yu et al. CVPR 2019), with plane ground truth.

Each file: ``image`` (H, W, 3) uint8 **BGR**; ``depth`` (H, W, 1) float32 m; ``segmentation`` (H, W, 1) uint8 plane
id 0..num_planes-1, 20 = non-planar; ``plane`` (20, 3) rows n·d in PlaneNet's axes X' = (x, z, -y) with
n'·X' = d; ``num_planes`` (1,); ``info`` (20,) = a 4×4 K for ``info[16]`` × ``info[17]`` pixels, ...

Frames get ``gt_labels`` (1..K, 0 = non-planar) and ``gt_planes`` converted to this package's convention:
OpenCV axes, n·X + d = 0, d ≥ 0. Intrinsics are scaled to the array size proportionally (as PlaneNet does).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .rgbd import Intrinsics, RGBDFrame, RGBDReader, safe_stem

PLANENET_NON_PLANAR = 20


def planenet_to_opencv_planes(plane_nd: np.ndarray) -> np.ndarray:
    """(K, 3) PlaneNet n·d rows -> (K, 4) float32 [nx, ny, nz, d] with n·X + d = 0, d ≥ 0, OpenCV axes."""
    p = np.asarray(plane_nd, np.float64).reshape(-1, 3)
    offset = np.linalg.norm(p, axis=1)
    n_prime = p / np.maximum(offset, 1e-12)[:, None]
    # X' = (x, z, -y): n'·X' = n'0 x - n'2 y + n'1 z, so n_cv = (n'0, -n'2, n'1) with n_cv·X = offset
    n_cv = np.stack([n_prime[:, 0], -n_prime[:, 2], n_prime[:, 1]], 1)
    return np.concatenate([-n_cv, offset[:, None]], 1).astype(np.float32)


class PlaneNetNpzReader(RGBDReader):
    format = "planenet"

    def __init__(self, root):
        super().__init__(root)
        root = self.root
        self.paths = [root] if root.is_file() else sorted(root.rglob("*.npz"))
        if not self.paths:
            raise InputError(f"{root}: no .npz files")
        stems = [safe_stem(p.stem) for p in self.paths]
        if len(set(stems)) != len(stems):
            stems = [safe_stem(str(p.relative_to(root).with_suffix(""))) for p in self.paths]
        self.names = stems

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root.is_file() and root.suffix == ".npz") or (root.is_dir() and
                                                              next(root.rglob("*.npz"), None) is not None)

    def load(self, i: int) -> RGBDFrame:
        path = self.paths[i]
        try:
            z = np.load(path, allow_pickle=False)
            image, depth, seg = z["image"], z["depth"], z["segmentation"]
            plane, num, info = z["plane"], int(np.asarray(z["num_planes"]).reshape(-1)[0]), z["info"]
        except (OSError, ValueError, KeyError) as e:
            raise InputError(f"{path}: not a PlaneNet sample ({e.__class__.__name__}: {e})") from None
        depth = depth.reshape(depth.shape[:2])
        h, w = depth.shape
        rgb = np.ascontiguousarray(image[..., ::-1]).astype(np.uint8)  # BGR -> RGB
        seg = seg.reshape(h, w).astype(np.int64)
        labels = np.where(seg < num, seg + 1, 0).astype(np.uint16)
        K = np.asarray(info[:16], np.float64).reshape(4, 4)
        w0, h0 = float(info[16]), float(info[17])
        if not (w0 > 0 and h0 > 0):
            raise InputError(f"{path}: info[16:18] must hold the calibration width and height")
        k = Intrinsics(K[0, 0] * w / w0, K[1, 1] * h / h0, K[0, 2] * w / w0, K[1, 2] * h / h0, w, h)
        return RGBDFrame(name=self.names[i], depth=depth, intrinsics=k, rgb=rgb,
                         gt_labels=labels, gt_planes=planenet_to_opencv_planes(plane[:num]), source=str(path))
