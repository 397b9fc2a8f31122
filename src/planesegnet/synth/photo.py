"""Real-photo textures for the synthetic generator (``planeseg synth --photo-textures DIR``).

A :class:`PhotoTexture` is a material whose albedo is a crop of a real photo, mapped in the surface's own
(u, v) frame in metres (``scene.Surface``): rotated, scaled to a size in metres and tiled by mirroring, so it
stays attached to the surface under perspective like the procedural materials. Distant and grazing pixels
sample a coarser level of an image pyramid (the pixel footprint in texels picks the level), so the photo does
not shimmer with moiré.

:func:`apply_photo_textures` gives a fraction of the walls, floors, cabinet / drawer / counter fronts and
table / desk / work tops such a texture. It only swaps materials: it keeps the replaced material's
specular, shininess and depth-loss (``ir_dropout``) values and draws from a random generator of its own, so a
frame's geometry, camera, depth, labels and planes are those of the same seed without the option; only the
colour image changes.

Only photos whose licence allows it may feed a bundled model (docs/DATA.md: TUM RGB-D, CC BY 4.0, training
frames only).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .textures import Material, NoiseBank

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
# Surface.name prefixes that may get a photo: walls, floors, cabinet / drawer / counter / wall-unit fronts,
# table / desk / work tops (the large planes of real rooms)
PHOTO_SURFACES = ("wall", "floor", "cabinet", "drawer front", "counter", "table top", "desk", "worktop")
PHOTO_SALT = 0x50484F54  # "PHOT": the photo choices' own stream, SeedSequence([frame seed, PHOTO_SALT])
_MAX_SIDE = 640  # photos are read at most this many pixels on their longer side
_REMAP_COLS = 1024  # cv2.remap wants 2-D maps with sides < 32767: flat inputs are folded into rows of this width


class PhotoBank:
    """The photos of a folder (``.jpg``, ``.jpeg``, ``.png``, ``.bmp``, sorted by name), read on demand.

    Raises :class:`InputError` naming the folder if it does not exist or holds no photo, and naming the file
    if a photo cannot be read.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"{self.folder}: photo texture folder does not exist (or is not a folder)")
        self.files = sorted(p for p in self.folder.iterdir() if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES)
        if not self.files:
            raise InputError(f"{self.folder}: no photos ({', '.join(PHOTO_SUFFIXES)}) in the photo texture folder")

    def __len__(self) -> int:
        return len(self.files)

    def image(self, index: int) -> np.ndarray:
        """Photo ``index`` as (h, w, 3) uint8 RGB, its longer side at most 640 pixels."""
        return _read_photo(str(self.files[index]))


@functools.lru_cache(maxsize=16)
def _read_photo(path: str) -> np.ndarray:
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None or bgr.size == 0:
        raise InputError(f"{path}: cannot read this photo texture (not an image?)")
    h, w = bgr.shape[:2]
    if min(h, w) < 8:
        raise InputError(f"{path}: photo texture is only {w}x{h} pixels (need at least 8x8)")
    scale = _MAX_SIDE / max(h, w)
    if scale < 1.0:
        bgr = cv2.resize(bgr, (max(8, round(w * scale)), max(8, round(h * scale))), interpolation=cv2.INTER_AREA)
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    rgb.setflags(write=False)
    return rgb


@functools.lru_cache(maxsize=4)
def photo_bank(folder: str) -> PhotoBank:
    """One :class:`PhotoBank` per folder and process (generator workers reuse it from frame to frame)."""
    return PhotoBank(folder)


def _pyramid(image: np.ndarray) -> list:
    levels = [np.ascontiguousarray(image, np.float32)]
    while min(levels[-1].shape[:2]) >= 16:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _mirror(x: np.ndarray, n: int) -> np.ndarray:
    """Fold texel coordinates into [0, n - 1] by mirrored tiling (seamless at every tile edge)."""
    period = 2.0 * (n - 1)
    t = np.mod(x, period)
    return np.where(t > n - 1, period - t, t).astype(np.float32)


def _remap(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    n = x.size
    rows = -(-n // _REMAP_COLS)
    map_x = np.zeros(rows * _REMAP_COLS, np.float32)
    map_y = np.zeros(rows * _REMAP_COLS, np.float32)
    map_x[:n], map_y[:n] = x, y
    out = cv2.remap(image, map_x.reshape(rows, _REMAP_COLS), map_y.reshape(rows, _REMAP_COLS), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REFLECT_101)
    return out.reshape(-1, 3)[:n]


@dataclass(eq=False)
class PhotoTexture(Material):
    """A crop of a real photo as albedo, in the surface's (u, v) frame (metres; v up, the photo's rows down).

    image:         (h, w, 3) float32 sRGB in [0, 1]: the crop after colour jitter
    metres_per_px: size of one texel on the surface
    angle:         rotation of the photo in the (u, v) plane, radians
    offset:        texel position of (u, v) = (0, 0)
    source:        the photo file the crop comes from; crop = (x, y, w, h) in that photo's pixels (as read)
    """

    image: np.ndarray = field(default_factory=lambda: np.full((8, 8, 3), 0.5, np.float32))
    metres_per_px: float = 0.005
    angle: float = 0.0
    offset: tuple = (0.0, 0.0)
    source: str = ""
    crop: tuple = (0, 0, 8, 8)
    _levels: list | None = field(default=None, repr=False)

    def albedo(self, u, v, bank: NoiseBank, footprint=None):
        n = len(u)
        if n == 0:
            return np.zeros((0, 3), np.float32)
        if self._levels is None:
            self._levels = _pyramid(self.image)
        c, s = np.cos(self.angle), np.sin(self.angle)
        inv = 1.0 / self.metres_per_px
        x = (c * u + s * v) * inv + self.offset[0]
        y = -(-s * u + c * v) * inv + self.offset[1]
        if footprint is None:
            level = np.zeros(n, np.int64)
        else:  # pyramid level: log2 of the pixel footprint in texels (0 while a texel is larger than a pixel)
            texels = np.maximum(np.asarray(footprint, np.float64) * inv, 1.0)
            level = np.minimum(np.floor(np.log2(texels)).astype(np.int64), len(self._levels) - 1)
        out = np.empty((n, 3), np.float32)
        for k in np.unique(level):
            m = level == k
            img = self._levels[k]
            h, w = img.shape[:2]
            f = 0.5 ** k  # pyrDown: texel i of level k covers texels 2^k i .. of level 0
            out[m] = _remap(img, _mirror((x[m] + 0.5) * f - 0.5, w), _mirror((y[m] + 0.5) * f - 0.5, h))
        return np.clip(out, 0.0, 1.0)


def jitter_colours(rng: np.random.Generator, rgb: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 photo -> float32 sRGB: mean brightness U(0.3, 0.85), saturation ×U(0.5, 1.3),
    per-channel gains U(0.85, 1.15), a hue rotation of up to ±25°."""
    img = rgb.astype(np.float32) / 255.0
    grey = img @ np.array([0.299, 0.587, 0.114], np.float32)
    img = grey[..., None] + rng.uniform(0.5, 1.3) * (img - grey[..., None])
    a = np.deg2rad(rng.uniform(-25.0, 25.0))  # hue rotation about the grey axis (Rodrigues)
    k = np.full(3, 1.0 / np.sqrt(3.0))
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * (kx @ kx)
    img = img @ rot.T.astype(np.float32) * rng.uniform(0.85, 1.15, 3).astype(np.float32)
    img *= rng.uniform(0.3, 0.85) / max(float(img.mean()), 1e-3)
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def random_photo_texture(rng: np.random.Generator, photos: PhotoBank, base: Material, size_m: float) -> PhotoTexture:
    """A random crop (1/4 to all of the photo's shorter side, aspect 3:4 to 4:3) of a random photo, colour
    jittered, spanning U(0.5, 1.5) × ``size_m`` metres (clamped to 0.3-4 m) at a random rotation; specular,
    shininess and depth loss are ``base``'s."""
    index = int(rng.integers(len(photos)))
    rgb = photos.image(index)
    h, w = rgb.shape[:2]
    side = rng.uniform(0.25, 1.0) * min(h, w)
    aspect = np.exp(rng.uniform(np.log(0.75), np.log(4 / 3)))
    cw = int(np.clip(round(side * np.sqrt(aspect)), 8, w))
    ch = int(np.clip(round(side / np.sqrt(aspect)), 8, h))
    x0 = int(rng.integers(w - cw + 1))
    y0 = int(rng.integers(h - ch + 1))
    image = jitter_colours(rng, rgb[y0:y0 + ch, x0:x0 + cw])
    span_m = float(np.clip(size_m * rng.uniform(0.5, 1.5), 0.3, 4.0))
    return PhotoTexture(image=image, metres_per_px=span_m / max(cw, ch), angle=float(rng.uniform(0, 2 * np.pi)),
                        offset=(float(rng.uniform(0, cw)), float(rng.uniform(0, ch))),
                        source=str(photos.files[index]), crop=(x0, y0, cw, ch), specular=base.specular,
                        shininess=base.shininess, ir_dropout=base.ir_dropout, emissive=base.emissive)


def photo_rng(seed: int) -> np.random.Generator:
    """The photo choices' random generator for frame ``seed`` (independent of the frame's own stream)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), PHOTO_SALT]))


def eligible(name: str) -> bool:
    return name.startswith(PHOTO_SURFACES)


def apply_photo_textures(scene, photos: PhotoBank, rng: np.random.Generator, fraction: float) -> list:
    """Give each material of the eligible surfaces (``PHOTO_SURFACES``) a photo with probability ``fraction``.

    Surfaces that shared a material share its photo texture (all walls of a room painted alike stay alike);
    each material's texture spans about its largest surface. Decals (posters, rugs) stay on top. Returns the
    new materials, in the order of their first surface.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"photo texture fraction must be in [0, 1], got {fraction}")
    groups: dict[int, list] = {}
    for s in scene.surfaces:
        if eligible(s.name):
            groups.setdefault(id(s.material), []).append(s)
    made = []
    for surfaces in groups.values():
        if rng.random() >= fraction:
            continue
        extents = [s.uv_extent() for s in surfaces]
        size = max(max(u1 - u0, v1 - v0) for u0, v0, u1, v1 in extents)
        texture = random_photo_texture(rng, photos, surfaces[0].material, size)
        for s in surfaces:
            s.material = texture
        made.append(texture)
    return made

