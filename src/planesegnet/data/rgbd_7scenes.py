"""Microsoft RGB-D 7-Scenes sequences (Shotton et al., CVPR 2013).

Layout of one sequence folder (``seq-01`` of a scene, or a copy of it)::

    frame-000000.color.png   colour 640×480 (``.jpg`` also accepted)
    frame-000000.depth.png   uint16 millimetres, 65535 = invalid (0 is treated as invalid too)
    frame-000000.pose.txt    4×4 camera-to-world (KinectFusion), optional
    camera-intrinsics.txt    3×3 K of the depth camera, optional (default: the nominal 585, 585, 320, 240)

Frame names are the stems (``frame-000042``), ``timestamp`` is the frame number (42.0: the dataset has no clock),
``pose`` is the 4×4 camera-to-world matrix of ``pose.txt`` with its rotation made exactly orthonormal (the
nearest rotation; the files are up to 4e-4 off), None where the file is missing or holds non-finite values.

**Registration.** 7-Scenes' depth is not registered to its colour: the colour camera sees a wider field (focal
~527 px against the depth camera's 585) and sits ~3 cm to the side. With ``register=True`` (default) the depth map
is re-projected into the colour camera (``register_depth``: z-buffered, then interpolated) with the calibration
measured on this dataset by edge alignment (``COLOUR_INTRINSICS``, ``DEPTH_TO_COLOUR_T``; see docs/DATA.md: the
mean colour gradient at depth edges goes from 0.17 unregistered to 0.34), and the frame's intrinsics are the
colour camera's, so labels made from the depth fall on the colour image. The colour border that the depth camera does not see
(~30 px left and right, ~25 px top and bottom) has depth 0. ``register=False`` gives the raw depth with the depth
camera's intrinsics (the colour is then misaligned with it by up to ~30 px at the image border).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.io import read_rgb
from .rgbd import Intrinsics, RGBDFrame, RGBDReader, reproject_depth

SEVENSCENES_DEPTH_SCALE = 1000.0
SEVENSCENES_INVALID = 65535
#: the nominal depth intrinsics that everyone uses (and camera-intrinsics.txt holds)
NOMINAL_DEPTH_INTRINSICS = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480)
#: colour camera and depth -> colour translation (metres, X_colour = X_depth + t), measured on redkitchen seq-01
#: by a grid search maximising the colour gradient at re-projected depth edges (bench/sevenscenes_registration.py)
COLOUR_INTRINSICS = Intrinsics(527.0, 527.0, 322.0, 238.0, 640, 480)
DEPTH_TO_COLOUR_T = (-0.03, 0.0, 0.0)

_FRAME_RE = re.compile(r"^(frame-(\d+))\.depth\.png$")


def read_7scenes_depth(path: Path) -> np.ndarray:
    """A 7-Scenes depth PNG -> (H, W) float32 metres, 0 where the raw value is 0 or 65535."""
    from PIL import Image

    try:
        raw = np.asarray(Image.open(path))
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read depth ({e})") from None
    if raw.ndim != 2 or raw.dtype not in (np.uint16, np.int32, np.uint32):
        raise InputError(f"{path}: depth must be a single-channel 16-bit PNG, got {raw.dtype} {raw.shape}")
    depth = raw.astype(np.float32) / SEVENSCENES_DEPTH_SCALE
    depth[(raw == 0) | (raw == SEVENSCENES_INVALID)] = 0.0
    return depth


def register_depth(depth: np.ndarray, k_depth: Intrinsics, k_colour: Intrinsics, t) -> np.ndarray:
    """Depth (H, W) metres of the depth camera -> the same surfaces seen by the colour camera (X_c = X_d + t).

    A z-buffered forward warp (``reproject_depth``) finds which surface each colour pixel sees; the depth is then
    sampled at the exact source position, bilinearly where the four depth pixels around it lie on one surface
    (within 2 % of each other), else from the forward warp. Nearest-pixel resampling alone (a 0.9x scale) leaves
    a periodic saw-tooth of up to half a pixel's depth change on slanted surfaces, along straight lines, which
    the labeller's seam stage takes for grooves (measured: false cuts across table tops)."""
    forward = reproject_depth(depth, k_depth, k_colour, np.eye(3), np.asarray(t, np.float64))
    h, w = forward.shape
    vc, uc = np.nonzero(forward > 0)
    z = forward[vc, uc].astype(np.float64)
    # X_c = X_d + t (no rotation): u_c = fx_c (X_d + tx) / Z + cx_c with X_d = (u_d - cx_d) Z / fx_d
    ud = (uc - k_colour.cx - k_colour.fx * t[0] / z) * (k_depth.fx / k_colour.fx) + k_depth.cx
    vd = (vc - k_colour.cy - k_colour.fy * t[1] / z) * (k_depth.fy / k_colour.fy) + k_depth.cy
    hd, wd = depth.shape
    x0, y0 = np.floor(ud).astype(np.int64), np.floor(vd).astype(np.int64)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < wd) & (y0 + 1 < hd)
    out = forward.copy()
    vc, uc, ud, vd, x0, y0, z = vc[inside], uc[inside], ud[inside], vd[inside], x0[inside], y0[inside], z[inside]
    q = np.stack([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]], 1).astype(np.float64)
    lo, hi = q.min(1), q.max(1)
    smooth = (lo > 0) & (hi - lo <= 0.02 * lo)
    fx, fy = ud - x0, vd - y0
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    # the depth along the colour ray is the depth camera's z plus t_z (0 here), so z values carry over
    out[vc[smooth], uc[smooth]] = ((q * wts).sum(1) + t[2])[smooth]
    return out


def read_pose_txt(path: Path):
    """A 4×4 text matrix -> (4, 4) float64, or None if it has non-finite values. InputError if malformed."""
    try:
        a = np.array([float(x) for x in path.read_text().split()], dtype=np.float64)
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: expected 16 numbers (a 4x4 camera-to-world matrix) ({e})") from None
    if a.size != 16:
        raise InputError(f"{path}: expected 16 numbers (a 4x4 camera-to-world matrix), got {a.size}")
    a = a.reshape(4, 4)
    if not np.isfinite(a).all():
        return None
    # KinectFusion's rotations are up to ~4e-4 off orthonormal (redkitchen): return the nearest rotation
    u, _, vt = np.linalg.svd(a[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        raise InputError(f"{path}: the rotation part is a reflection (determinant < 0)")
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, a[:3, 3]
    return out


class SevenScenesReader(RGBDReader):
    """A 7-Scenes sequence folder (module docstring). ``register``: re-project depth into the colour camera."""

    format = "7scenes"

    def __init__(self, root, *, register: bool = True, intrinsics=None):
        super().__init__(root)
        root = self.root
        if not root.is_dir():
            raise InputError(f"{root}: not a folder")
        found = []
        for p in root.iterdir():
            m = _FRAME_RE.match(p.name)
            if m:
                found.append((int(m.group(2)), m.group(1)))
        if not found:
            raise InputError(f"{root}: not a 7-Scenes sequence (no frame-NNNNNN.depth.png files)")
        found.sort()
        self.names = [stem for _, stem in found]
        self.frame_numbers = [n for n, _ in found]
        kpath = root / "camera-intrinsics.txt"
        if intrinsics is not None:
            self.depth_intrinsics = Intrinsics.from_any(intrinsics, width=640, height=480)
        elif kpath.is_file():
            try:
                K = np.array([float(x) for x in kpath.read_text().split()], dtype=np.float64)
            except ValueError:
                raise InputError(f"{kpath}: expected a 3x3 matrix of numbers") from None
            if K.size != 9:
                raise InputError(f"{kpath}: expected a 3x3 matrix (9 numbers), got {K.size}")
            self.depth_intrinsics = Intrinsics.from_any(K.reshape(3, 3), width=640, height=480)
        else:
            self.depth_intrinsics = NOMINAL_DEPTH_INTRINSICS
        self.register = bool(register)

    @property
    def timestamps(self) -> list[float]:
        return [float(n) for n in self.frame_numbers]

    @classmethod
    def detect(cls, root: Path) -> bool:
        return root.is_dir() and (next(root.glob("frame-*.depth.png"), None) is not None)

    def _colour_path(self, stem: str):
        for suffix in (".color.png", ".color.jpg", ".color.jpeg"):
            p = self.root / (stem + suffix)
            if p.is_file():
                return p
        return None

    def load(self, i: int) -> RGBDFrame:
        stem = self.names[i]
        dpath = self.root / f"{stem}.depth.png"
        depth = read_7scenes_depth(dpath)
        h, w = depth.shape
        cpath = self._colour_path(stem)
        rgb = read_rgb(cpath) if cpath is not None else None
        if rgb is not None and rgb.shape[:2] != (h, w):
            raise InputError(f"{cpath}: colour is {rgb.shape[1]}x{rgb.shape[0]} but {dpath.name} is {w}x{h}")
        k = self.depth_intrinsics
        if (k.width, k.height) != (w, h):
            raise InputError(f"{dpath}: depth is {w}x{h}, 7-Scenes frames are {k.width}x{k.height}")
        if self.register:
            depth = register_depth(depth, k, COLOUR_INTRINSICS, DEPTH_TO_COLOUR_T)
            k = COLOUR_INTRINSICS
        ppath = self.root / f"{stem}.pose.txt"
        pose = read_pose_txt(ppath) if ppath.is_file() else None
        return RGBDFrame(name=stem, depth=depth, intrinsics=k, rgb=rgb, pose=pose,
                         timestamp=float(self.frame_numbers[i]), rgb_path=cpath, source=str(dpath))
