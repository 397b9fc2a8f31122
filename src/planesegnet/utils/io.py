"""Robust file I/O shared by every command: image reading, atomic writes, JSON."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import InputError

_UMASK = os.umask(0)
os.umask(_UMASK)

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp"}


def _open_image(path: Path) -> Image.Image:
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not an image")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file (0 bytes)")
    try:
        img = Image.open(path)
        img.load()  # force decoding now: truncated files fail here, not later
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise InputError(f"{path}: not a readable image ({e.__class__.__name__}: {e})") from None
    return img


def read_rgb(path) -> np.ndarray:
    """Any image (RGB, RGBA, grayscale, palette, 16-bit) -> (H, W, 3) uint8 RGB."""
    path = Path(path)
    img = _open_image(path)
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        a = np.asarray(img).astype(np.float64)
        hi = a.max() if a.size else 1.0
        scale = 65535.0 if hi > 255 else 255.0  # 16-bit stored images use the full range
        a = np.clip(a / scale * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return np.repeat(a[..., None], 3, axis=2)
    if img.mode == "RGBA" or img.mode == "LA" or (img.mode == "P" and "transparency" in img.info):
        img = img.convert("RGBA")
        # composite on black: transparent pixels carry no scene content
        a = np.asarray(img).astype(np.float32)
        rgb = a[..., :3] * (a[..., 3:4] / 255.0)
        return np.clip(rgb + 0.5, 0, 255).astype(np.uint8)
    if img.mode != "RGB":
        img = img.convert("RGB")
    arr = np.asarray(img)
    if arr.dtype != np.uint8:  # e.g. 48-bit PNGs
        arr = (arr.astype(np.float64) / 257.0 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(arr)


def read_depth_png(path, depth_scale: float) -> np.ndarray:
    """uint16 depth PNG -> (H, W) float32 metres, 0 where missing."""
    path = Path(path)
    img = _open_image(path)
    a = np.asarray(img)
    if a.ndim != 2:
        raise InputError(f"{path}: depth must be a single-channel 16-bit image, got mode {img.mode}")
    return (a.astype(np.float32) / float(depth_scale)).astype(np.float32)


def list_images(folder) -> list[Path]:
    folder = Path(folder)
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give the result the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_json_atomic(path, obj, indent=None) -> None:
    write_bytes_atomic(path, json.dumps(obj, indent=indent).encode())


def write_image_atomic(path, array: np.ndarray, **save_kwargs) -> None:
    """Write a uint8 (H,W[,3]) or uint16 (H,W) array as an image, atomically. Format from the suffix."""
    path = Path(path)
    fmt = {".jpg": "JPEG", ".jpeg": "JPEG", ".png": "PNG"}.get(path.suffix.lower(), None)
    with atomic_path(path) as tmp:
        if array.dtype == np.uint16:
            Image.fromarray(array).save(tmp, format=fmt or "PNG", **save_kwargs)
        else:
            Image.fromarray(array).save(tmp, format=fmt, **save_kwargs)


def read_json(path):
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
