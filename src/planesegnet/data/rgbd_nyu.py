"""NYU Depth v2 (Silberman et al., ECCV 2012): the labelled ``.mat`` file and raw PGM/PPM frames.

* :class:`NYUMatReader` reads ``nyu_depth_v2_labeled.mat`` (MATLAB v7.3 = HDF5, via h5py): ``images``,
  ``depths`` (in-painted) or ``rawDepths`` (with holes), already registered to the RGB camera, in metres.
* :class:`NYURawReader` reads raw frames, in any of these layouts:
  - the raw dump: ``r-<time>-<n>.ppm`` and ``d-<time>-<n>.pgm``, synchronised by nearest timestamp;
  - ``color/<stem>.{png,ppm,jpg}`` + ``depth/<stem>.pgm`` (e.g. already registered millimetre PGMs);
  - pairs named ``<x>color<y>.ppm`` / ``<x>depth<y>.pgm`` in one folder.

The PGM trap: raw Kinect depth PGMs from the NYU dump are *little-endian* 11-bit disparity counts although the
PGM spec says big-endian, while other tools write standard big-endian millimetre PGMs. ``byte_order="auto"``
tells them apart: disparity counts never exceed 2047 in the right byte order. Disparity becomes metres by the
NYU toolbox formula 351.3 / (1092.5 - raw), and is then reprojected from the IR camera into the RGB camera with
the toolbox calibration (lens distortion is not modelled: under 1-2 px in the image centre).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError
from ..utils.io import read_rgb
from .rgbd import (Intrinsics, RGBDFrame, RGBDReader, find_rgb, load_intrinsics_json, reproject_depth,
                   safe_stem, sanitize_depth)

# NYU toolbox (camera_params.m) calibration at 640×480
NYU_RGB_INTRINSICS = Intrinsics(5.1885790117450188e02, 5.1946961112127485e02, 3.2558244941119034e02,
                                2.5373616633400465e02, 640, 480)
NYU_DEPTH_INTRINSICS = Intrinsics(5.8262448167737955e02, 5.8269103270988637e02, 3.1304475870804731e02,
                                  2.3844389626620386e02, 640, 480)
# the toolbox's 3×3 (row-major) and translation (t_x, t_y, t_z) in metres. The toolbox writes
# X_rgb = -inv(A) X_d + (t_x, t_z, t_y); since its projection divides by Z, the overall sign is immaterial and
# the proper rigid transform is X_rgb = inv(A) X_d - (t_x, t_z, t_y).
_NYU_A = np.array([[9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03],
                   [-5.0359919480810989e-03, 9.9998051861143999e-01, -3.6879781309514218e-03],
                   [-4.3196624923060242e-03, 3.6662365748484798e-03, 9.9998394948385538e-01]])
_NYU_T = np.array([2.5031875059141302e-02, 6.6238747008330102e-04, -2.9342312935846411e-04])  # t_x, t_y, t_z
NYU_DEPTH_TO_RGB_ROTATION = np.linalg.inv(_NYU_A)
NYU_DEPTH_TO_RGB_TRANSLATION = -np.array([_NYU_T[0], _NYU_T[2], _NYU_T[1]])
NYU_DISPARITY_PARAMS = (351.3, 1092.5)  # metres = p0 / (p1 - raw)
KINECT_DISPARITY_INVALID = 2047
NYU_MAX_DEPTH_M = 10.0


# ---------------------------------------------------------------------------------------------- PGM
def read_pgm(path, byte_order: str = "auto") -> tuple[np.ndarray, str]:
    """A binary (P5) PGM -> ((H, W) uint16 array, byte order used: "big" | "little").

    ``byte_order="auto"``: big-endian (the PGM spec) unless the little-endian reading is a plausible Kinect
    disparity image (all values ≤ 2047) and the big-endian one is not (see the module docstring).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    buf = path.read_bytes()
    # header: magic, width, height, maxval, separated by whitespace, with '#' comments; one whitespace byte follows
    tokens, pos = [], 0
    while len(tokens) < 4:
        m = re.compile(rb"\s*(#[^\n]*\n\s*)*([^\s#]+)").match(buf, pos)
        if not m:
            raise InputError(f"{path}: not a PGM file (truncated header)")
        tokens.append(m.group(2))
        pos = m.end()
    if tokens[0] != b"P5":
        raise InputError(f"{path}: not a binary PGM (magic {tokens[0][:8]!r}, expected P5)")
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise InputError(f"{path}: bad PGM header {b' '.join(tokens)!r}") from None
    pos += 1
    if maxval < 256:
        data = np.frombuffer(buf, np.uint8, count=w * h, offset=pos) if len(buf) >= pos + w * h else None
        if data is None:
            raise InputError(f"{path}: truncated PGM ({len(buf) - pos} bytes of {w * h})")
        return data.reshape(h, w).astype(np.uint16), "big"
    if len(buf) < pos + 2 * w * h:
        raise InputError(f"{path}: truncated PGM ({len(buf) - pos} bytes of {2 * w * h})")
    big = np.frombuffer(buf, ">u2", count=w * h, offset=pos).reshape(h, w)
    if byte_order == "big":
        return big.astype(np.uint16), "big"
    little = np.frombuffer(buf, "<u2", count=w * h, offset=pos).reshape(h, w)
    if byte_order == "little":
        return little.astype(np.uint16), "little"
    if byte_order != "auto":
        raise InputError(f"byte_order must be auto, big or little, got {byte_order!r}")
    if little.max(initial=0) <= KINECT_DISPARITY_INVALID < big.max(initial=0):
        return little.astype(np.uint16), "little"
    return big.astype(np.uint16), "big"


def disparity_to_metres(raw: np.ndarray) -> np.ndarray:
    """(H, W) raw Kinect disparity counts -> (H, W) float32 metres (NYU toolbox formula), 0 = invalid."""
    p0, p1 = NYU_DISPARITY_PARAMS
    raw = raw.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = p0 / (p1 - raw)
    z[(raw >= KINECT_DISPARITY_INVALID) | ~(z > 0) | (z > NYU_MAX_DEPTH_M)] = 0
    return z.astype(np.float32)


def decode_nyu_pgm(path, *, encoding: str = "auto", byte_order: str = "auto") -> tuple[np.ndarray, bool]:
    """Depth PGM -> ((H, W) float32 metres, is_disparity). ``encoding``: auto | disparity | millimetres."""
    raw, _ = read_pgm(path, byte_order)
    if encoding == "auto":
        encoding = "disparity" if raw.max(initial=0) <= KINECT_DISPARITY_INVALID else "millimetres"
    if encoding == "disparity":
        return disparity_to_metres(raw), True
    if encoding == "millimetres":
        return (raw.astype(np.float32) / 1000.0), False
    raise InputError(f"NYU depth encoding must be auto, disparity or millimetres, got {encoding!r}")


# ---------------------------------------------------------------------------------------------- raw frames
_RAW_NAME = re.compile(r"^([dr])-(\d+(?:\.\d+)?)-(\d+)$")


class NYURawReader(RGBDReader):
    """Raw NYU-style PGM depth + PPM/PNG colour frames (layouts in the module docstring).

    Intrinsics: ``intrinsics=`` or an ``intrinsics.json`` in the folder, else the NYU toolbox RGB camera.
    ``register``: reproject disparity depth (IR camera) into the RGB camera (default True); millimetre PGMs
    are taken as already registered.
    """

    format = "nyu"

    def __init__(self, root, *, intrinsics=None, encoding: str = "auto", byte_order: str = "auto",
                 register: bool = True, max_time_difference_s: float = 0.05):
        super().__init__(root)
        root = self.root
        if intrinsics is not None:
            self.intrinsics = Intrinsics.from_any(intrinsics)
        elif (root / "intrinsics.json").is_file():
            self.intrinsics, _ = load_intrinsics_json(root / "intrinsics.json")
        else:
            self.intrinsics = NYU_RGB_INTRINSICS
        self.encoding, self.byte_order, self.register = encoding, byte_order, register
        pairs = self._pair(root, max_time_difference_s)
        if not pairs:
            raise InputError(f"{root}: no NYU depth PGM frames with matching colour images found")
        self.depth_paths = [d for _, d, _ in pairs]
        self.rgb_paths = [r for _, _, r in pairs]
        self.names = [n for n, _, _ in pairs]

    @staticmethod
    def _pair(root: Path, max_dt: float) -> list[tuple[str, Path, Optional[Path]]]:
        pgms = sorted(root.rglob("*.pgm"))
        raw_d = [(p, _RAW_NAME.match(p.stem)) for p in pgms]
        raw_d = [(p, m) for p, m in raw_d if m and m.group(1) == "d"]
        if raw_d:  # the NYU raw dump: sync each depth frame with the colour frame nearest in time
            from .rgbd_tum import associate

            rgbs = [(p, _RAW_NAME.match(p.stem)) for p in sorted(root.rglob("r-*.ppm"))]
            rgbs = [(p, m) for p, m in rgbs if m]
            pairs = associate([float(m.group(2)) for _, m in raw_d], [float(m.group(2)) for _, m in rgbs],
                              max_dt)
            return [(safe_stem(str(raw_d[i][0].relative_to(root).with_suffix(""))), raw_d[i][0], rgbs[j][0])
                    for i, j in pairs]
        out = []
        for p in pgms:
            rgb = None
            if p.parent.name.lower() == "depth":
                for cdir in ("color", "colour", "rgb", "image"):
                    rgb = find_rgb(p.parent.parent / cdir, p.stem)
                    if rgb:
                        break
            if rgb is None and "depth" in p.stem.lower():
                stem = re.sub("depth", "color", p.stem, flags=re.I)
                rgb = find_rgb(p.parent, stem) or find_rgb(p.parent, re.sub("depth", "rgb", p.stem, flags=re.I))
            if rgb is not None:
                rel = p.relative_to(root).with_suffix("")
                parts = [x for x in rel.parts if x.lower() != "depth"]
                out.append((safe_stem("_".join(parts)), p, rgb))
        return out

    @classmethod
    def detect(cls, root: Path) -> bool:
        return root.is_dir() and next(root.rglob("*.pgm"), None) is not None

    def load(self, i: int) -> RGBDFrame:
        dpath, rpath = self.depth_paths[i], self.rgb_paths[i]
        depth, is_disparity = decode_nyu_pgm(dpath, encoding=self.encoding, byte_order=self.byte_order)
        rgb = read_rgb(rpath)
        if is_disparity and self.register:
            h, w = rgb.shape[:2]
            src = NYU_DEPTH_INTRINSICS if depth.shape == (480, 640) else NYU_DEPTH_INTRINSICS.scaled(
                depth.shape[1], depth.shape[0])
            dst = self.intrinsics if self.intrinsics.width else self.intrinsics.with_size(w, h)
            depth = reproject_depth(depth, src, dst, NYU_DEPTH_TO_RGB_ROTATION, NYU_DEPTH_TO_RGB_TRANSLATION)
        if rgb.shape[:2] != depth.shape:
            raise InputError(f"{rpath}: RGB is {rgb.shape[1]}x{rgb.shape[0]} but {dpath.name} is "
                             f"{depth.shape[1]}x{depth.shape[0]}")
        return RGBDFrame(name=self.names[i], depth=depth, intrinsics=self.intrinsics, rgb=rgb, rgb_path=rpath,
                         source=str(dpath))


# ---------------------------------------------------------------------------------------------- labelled .mat
class NYUMatReader(RGBDReader):
    """``nyu_depth_v2_labeled.mat``: 1449 registered 640×480 frames. ``depth_field``: "rawDepths" (sensor depth
    with holes, the default: in-painted values are not measurements) or "depths" (in-painted)."""

    format = "nyu"

    def __init__(self, root, *, depth_field: str = "rawDepths", intrinsics=None):
        root = Path(root)
        if root.is_dir():
            mats = sorted(root.glob("*.mat"))
            if not mats:
                raise InputError(f"{root}: no .mat file")
            root = mats[0]
        super().__init__(root)
        self.intrinsics = Intrinsics.from_any(intrinsics) if intrinsics is not None else NYU_RGB_INTRINSICS
        self.depth_field = depth_field
        f = self._open()
        for key in ("images", depth_field):
            if key not in f:
                raise InputError(f"{root}: no '{key}' dataset (have {', '.join(sorted(f.keys()))})")
        n, n_d = f["images"].shape[0], f[depth_field].shape[0]
        if n != n_d:
            raise InputError(f"{root}: {n} images but {n_d} {depth_field}")
        self.names = [f"{i:04d}" for i in range(n)]

    def _open(self):
        h5 = getattr(self, "_h5", None)
        if h5 is None:
            import h5py

            try:
                h5 = h5py.File(self.root, "r")
            except OSError as e:
                raise InputError(f"{self.root}: not a MATLAB v7.3 (HDF5) file ({e})") from None
            self._h5 = h5
        return h5

    def __getstate__(self):  # an open HDF5 handle does not pickle; each process reopens the file
        state = dict(self.__dict__)
        state.pop("_h5", None)
        return state

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root.is_file() and root.suffix == ".mat") or (root.is_dir() and next(root.glob("*.mat"), None)
                                                              is not None)

    def load(self, i: int) -> RGBDFrame:
        f = self._open()
        # MATLAB stores column-major: HDF5 sees (N, 3, W, H) for images and (N, W, H) for depths
        rgb = np.ascontiguousarray(np.asarray(f["images"][i]).transpose(2, 1, 0)).astype(np.uint8)
        depth = sanitize_depth(np.asarray(f[self.depth_field][i]).T)
        return RGBDFrame(name=self.names[i], depth=np.ascontiguousarray(depth), intrinsics=self.intrinsics,
                         rgb=rgb, source=f"{self.root}[{i}]")


def open_nyu(root, **options) -> RGBDReader:
    """The labelled .mat (a .mat file, or a folder holding one) or a folder of raw frames."""
    root = Path(root)
    if NYUMatReader.detect(root):
        return NYUMatReader(root, **{k: v for k, v in options.items() if k in ("depth_field", "intrinsics")})
    return NYURawReader(root, **options)
