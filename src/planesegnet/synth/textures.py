"""Procedural, vectorised surface textures for the synthetic scene generator.

Every material maps surface coordinates ``(u, v)`` in metres (the surface's own in-plane frame, see
``scene.Surface``) to an sRGB albedo in [0, 1]. Textures are deliberately full of edges that are *not*
plane boundaries (tiles, planks, stripes, posters) and palettes often give neighbouring planes similar
colours, so that a network trained on the frames has to use geometry cues, not colour changes alone.

Noise comes from a per-scene :class:`NoiseBank` of tileable fBm tables sampled with ``cv2.remap``
(bilinear, wrap-around), which is an order of magnitude faster than hashing lattice noise per pixel.
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import cv2
import numpy as np

_REMAP_COLS = 1024  # cv2.remap wants 2-D maps with sides < 32767: flat inputs are folded into rows of this width


class NoiseBank:
    """A few tileable fractal-noise tables, zero mean and unit standard deviation.

    Table ``k`` has a power spectrum ∝ 1/f^slope_k: small slopes give rough grain, large ones smooth blotches.
    """

    def __init__(self, rng: np.random.Generator, *, size: int = 256, slopes=(1.6, 2.4, 3.2)):
        self.size = size
        fy = np.fft.fftfreq(size)[:, None]
        fx = np.fft.rfftfreq(size)[None, :]
        freq = np.sqrt(fx * fx + fy * fy)
        freq[0, 0] = 1.0
        self.tables = []
        for slope in slopes:
            amplitude = freq ** (-slope / 2.0)
            amplitude[0, 0] = 0.0  # zero mean
            spectrum = amplitude * (rng.standard_normal(freq.shape) + 1j * rng.standard_normal(freq.shape))
            table = np.fft.irfft2(spectrum, s=(size, size))
            table = (table - table.mean()) / (table.std() + 1e-12)
            self.tables.append(np.ascontiguousarray(table, dtype=np.float32))

    def sample(self, k: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Noise table ``k`` at texel coordinates (x, y) (any equal shapes, float) -> same shape, float32."""
        shape = np.shape(x)
        x = np.ravel(x)
        y = np.ravel(y)
        n = x.size
        if n == 0:
            return np.zeros(shape, np.float32)
        rows = -(-n // _REMAP_COLS)
        map_x = np.zeros(rows * _REMAP_COLS, np.float32)
        map_y = np.zeros(rows * _REMAP_COLS, np.float32)
        # wrap first: remap converts coordinates to fixed point and misbehaves far outside the table
        np.mod(x, self.size, out=map_x[:n], casting="unsafe")
        np.mod(y, self.size, out=map_y[:n], casting="unsafe")
        out = cv2.remap(self.tables[k], map_x.reshape(rows, _REMAP_COLS), map_y.reshape(rows, _REMAP_COLS),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out.ravel()[:n].reshape(shape)

    def sample_metric(self, k: int, u, v, *, scale_m: float, offset=(0.0, 0.0)) -> np.ndarray:
        """Noise at surface coordinates in metres; ``scale_m`` = metres per texel (feature size)."""
        inv = 1.0 / scale_m
        return self.sample(k, u * inv + offset[0], v * inv + offset[1])


def hash_uniform(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) for integer lattice cells (i, j): per-tile/plank variation."""
    h = (np.asarray(i, np.int64) * 73856093) ^ (np.asarray(j, np.int64) * 19349663) ^ (int(salt) * 83492791)
    h &= 0xFFFFFFFF
    h ^= h >> 13
    h = (h * 1274126177) & 0xFFFFFFFF
    h ^= h >> 16
    return (h & 0xFFFF).astype(np.float32) / 65536.0


# ---------------------------------------------------------------------------------------------- colours
def hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0)), np.float32)


def random_color(rng: np.random.Generator, kind: str = "any") -> np.ndarray:
    """An sRGB colour (3,) float32 typical for ``kind``: wall, wood, neutral, fabric, accent, dark, any."""
    if kind == "wall":
        if rng.random() < 0.7:
            return hsv(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.15), rng.uniform(0.7, 0.95))
        return hsv(rng.uniform(0.0, 1.0), rng.uniform(0.15, 0.45), rng.uniform(0.55, 0.9))
    if kind == "wood":
        return hsv(rng.uniform(0.04, 0.11), rng.uniform(0.35, 0.75), rng.uniform(0.3, 0.85))
    if kind == "neutral":
        g = rng.uniform(0.08, 0.95)
        return hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.08), g)
    if kind == "fabric":
        return hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.7), rng.uniform(0.2, 0.85))
    if kind == "accent":
        return hsv(rng.uniform(0, 1), rng.uniform(0.5, 0.95), rng.uniform(0.45, 0.95))
    if kind == "dark":
        return hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.3), rng.uniform(0.03, 0.2))
    return hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.8), rng.uniform(0.15, 0.95))


def jitter_color(rng: np.random.Generator, color: np.ndarray, amount: float = 0.06) -> np.ndarray:
    """A colour close to ``color``: used to give neighbouring planes deceptively similar colours."""
    return np.clip(color * (1.0 + rng.uniform(-amount, amount, 3)), 0.0, 1.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------- filtering
# A pixel sees a patch of surface ``footprint`` metres wide (growing with distance and slant). Detail
# finer than that must fade to its average, or distant and grazing surfaces shimmer with moiré that no
# real (optically low-passed) camera shows. ``fade`` keeps detail of size ``feature_m`` while the
# footprint is below half of it and removes it beyond 1.5 times it; ``pulse_coverage`` box-filters thin
# periodic lines (grout, plank gaps) analytically.
def fade(footprint: np.ndarray, feature_m: float) -> np.ndarray:
    return np.clip(1.5 - footprint / feature_m, 0.0, 1.0).astype(np.float32)


def pulse_coverage(x: np.ndarray, period: float, width: float, footprint: np.ndarray) -> np.ndarray:
    """Fraction of [x - fp/2, x + fp/2] covered by the pulses [k·period, k·period + width)."""
    fp = np.maximum(footprint, 1e-4 * width)

    def integral(t):
        return np.floor(t / period) * width + np.minimum(np.mod(t, period), width)

    return np.clip((integral(x + fp / 2) - integral(x - fp / 2)) / fp, 0.0, 1.0).astype(np.float32)


def _footprint(footprint, n: int) -> np.ndarray:
    return np.zeros(n, np.float32) if footprint is None else np.asarray(footprint, np.float32)


# ---------------------------------------------------------------------------------------------- materials
@dataclass
class Material:
    """Base material: a flat colour. Subclasses override :meth:`albedo`.

    specular:    Blinn-Phong weight (0 = matte)
    shininess:   Blinn-Phong exponent
    ir_dropout:  fraction of this material's pixels whose depth the simulated sensor loses (black, glossy)
    emissive:    light source (lamp shade): drawn at full brightness, unshaded
    """

    color: np.ndarray = field(default_factory=lambda: np.full(3, 0.7, np.float32))
    specular: float = 0.0
    shininess: float = 20.0
    ir_dropout: float = 0.0
    emissive: bool = False

    def albedo(self, u: np.ndarray, v: np.ndarray, bank: NoiseBank, footprint: np.ndarray | None = None) -> np.ndarray:
        """(n,) u, (n,) v in metres, (n,) pixel footprint in metres -> (n, 3) float32 sRGB albedo in [0, 1]."""
        return np.broadcast_to(self.color, (u.shape[0], 3)).astype(np.float32)


@dataclass
class Paint(Material):
    """Painted or plastered surface: a colour with faint low-frequency blotches and grain."""

    blotch: float = 0.04
    blotch_scale_m: float = 0.05
    grain: float = 0.015
    offset: tuple = (0.0, 0.0)

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        shade = 1.0 + self.blotch * bank.sample_metric(2, u, v, scale_m=self.blotch_scale_m, offset=self.offset)
        if self.grain > 0:
            shade += self.grain * fade(fp, 0.004) * bank.sample_metric(0, u, v, scale_m=0.002, offset=self.offset)
        return np.clip(self.color[None, :] * shade[:, None], 0.0, 1.0).astype(np.float32)


@dataclass
class Wood(Material):
    """Wood grain along u; optionally floor planks of ``plank_width_m`` × ``plank_length_m`` with dark gaps."""

    dark: np.ndarray = field(default_factory=lambda: np.array([0.35, 0.2, 0.1], np.float32))
    rings_per_m: float = 40.0
    warp: float = 0.6
    plank_width_m: float = 0.0
    plank_length_m: float = 1.2
    gap_m: float = 0.003
    tint: float = 0.12
    salt: int = 0

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        plank_row = np.zeros(u.shape, np.int64)
        plank_col = np.zeros(u.shape, np.int64)
        gap = None
        uu = u
        if self.plank_width_m > 0:
            plank_row = np.floor(v / self.plank_width_m).astype(np.int64)
            shift = hash_uniform(plank_row, 0, self.salt) * self.plank_length_m  # staggered butt joints
            uu = u + shift
            plank_col = np.floor(uu / self.plank_length_m).astype(np.int64)
            gap_v = pulse_coverage(v, self.plank_width_m, self.gap_m, fp)
            gap_u = pulse_coverage(uu, self.plank_length_m, self.gap_m, fp)
            gap = 1.0 - (1.0 - gap_v) * (1.0 - gap_u)
        phase = hash_uniform(plank_row, plank_col, self.salt + 1) * 50.0
        warp = bank.sample_metric(1, uu * 0.25, v * 4.0, scale_m=0.01, offset=(phase, phase * 0.7))
        rings = (0.5 + 0.5 * np.sin((v * self.rings_per_m + self.warp * warp + phase) * (2 * np.pi))) ** 3
        keep = fade(fp, 0.5 / self.rings_per_m)
        rings = rings * keep + 0.3125 * (1.0 - keep)  # 0.3125 = mean of ((1 + sin) / 2)^3
        fine = bank.sample_metric(0, uu * 0.05, v, scale_m=0.002, offset=(phase, 0.0)) * fade(fp, 0.004)
        mix = np.clip(0.55 * rings + 0.12 * fine + 0.2, 0.0, 1.0)[:, None]
        out = self.color[None, :] * (1.0 - mix) + self.dark[None, :] * mix
        tint = 1.0 + self.tint * (hash_uniform(plank_row, plank_col, self.salt + 2) - 0.5) * 2.0
        out = out * tint[:, None]
        if gap is not None:
            out *= (1.0 - 0.65 * gap)[:, None]
        return np.clip(out, 0.0, 1.0).astype(np.float32)


@dataclass
class Tiles(Material):
    """Ceramic tiles, bricks or carpet squares: a grid with grout lines and per-tile colour variation.

    pattern: "uniform" (one colour ± variation), "checker" (alternate colour 0/1), "random" (any of ``colors``).
    stagger: row offset as a fraction of the tile width (0.5 = brick bond).
    """

    colors: np.ndarray = field(default_factory=lambda: np.array([[0.8, 0.8, 0.8], [0.3, 0.3, 0.3]], np.float32))
    tile_u_m: float = 0.3
    tile_v_m: float = 0.3
    grout_m: float = 0.004
    grout_color: np.ndarray = field(default_factory=lambda: np.array([0.55, 0.55, 0.52], np.float32))
    pattern: str = "uniform"
    stagger: float = 0.0
    variation: float = 0.08
    salt: int = 0

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        row = np.floor(v / self.tile_v_m).astype(np.int64)
        us = u + row * (self.stagger * self.tile_u_m)
        col = np.floor(us / self.tile_u_m).astype(np.int64)
        if self.pattern == "checker":
            idx = (row + col) & 1
        elif self.pattern == "random":
            idx = np.minimum((hash_uniform(row, col, self.salt) * len(self.colors)).astype(np.int64),
                             len(self.colors) - 1)
        else:
            idx = np.zeros(u.shape, np.int64)
        out = self.colors[idx]
        var = 1.0 + self.variation * (hash_uniform(row, col, self.salt + 7) - 0.5) * 2.0
        speck = 1.0 + 0.03 * fade(fp, 0.006) * bank.sample_metric(0, u, v, scale_m=0.003)
        out = out * (var * speck)[:, None]
        if self.grout_m > 0:
            g = 1.0 - (1.0 - pulse_coverage(us, self.tile_u_m, self.grout_m, fp)) * \
                (1.0 - pulse_coverage(v, self.tile_v_m, self.grout_m, fp))
            out = out * (1.0 - g)[:, None] + self.grout_color[None, :] * g[:, None]
        return np.clip(out, 0.0, 1.0).astype(np.float32)


@dataclass
class Stripes(Material):
    """Wallpaper / fabric stripes across u (vertical on walls), widths in metres."""

    colors: np.ndarray = field(default_factory=lambda: np.array([[0.9, 0.9, 0.85], [0.7, 0.75, 0.8]], np.float32))
    widths_m: np.ndarray = field(default_factory=lambda: np.array([0.05, 0.05]))
    across_v: bool = False

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        coord = v if self.across_v else u
        edges = np.cumsum(self.widths_m)
        period = edges[-1]
        pos = np.mod(coord, period)
        idx = np.minimum(np.searchsorted(edges, pos, side="right"), len(self.colors) - 1)
        keep = fade(fp, float(np.min(self.widths_m)))[:, None]
        mean = (self.colors * (self.widths_m / period)[:, None]).sum(0)
        out = self.colors[idx] * keep + mean[None, :] * (1.0 - keep)
        out = out * (1.0 + 0.03 * bank.sample_metric(1, u, v, scale_m=0.02))[:, None]
        return np.clip(out, 0.0, 1.0).astype(np.float32)


@dataclass
class Dots(Material):
    """Polka-dot or motif wallpaper: discs on a lattice."""

    dot_color: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.3, 0.3], np.float32))
    spacing_m: float = 0.12
    radius_m: float = 0.02

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        s = self.spacing_m
        row = np.floor(v / s)
        uu = u + 0.5 * s * (row.astype(np.int64) & 1)
        du = np.mod(uu, s) - 0.5 * s
        dv = np.mod(v, s) - 0.5 * s
        inside = (du * du + dv * dv < self.radius_m ** 2).astype(np.float32)
        share = np.pi * self.radius_m ** 2 / s ** 2
        keep = fade(fp, 2 * self.radius_m)
        w = (inside * keep + share * (1.0 - keep))[:, None]
        return (self.color[None, :] * (1.0 - w) + self.dot_color[None, :] * w).astype(np.float32)


@dataclass
class Fabric(Material):
    """Carpet, upholstery, bedding: woven high-frequency texture over soft blotches, optional second colour."""

    color2: np.ndarray = field(default_factory=lambda: np.array([0.4, 0.4, 0.45], np.float32))
    weave_per_m: float = 300.0
    mottle: float = 0.35

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        blotch = bank.sample_metric(2, u, v, scale_m=0.02)
        mix = np.clip(0.5 + self.mottle * blotch, 0.0, 1.0)[:, None]
        out = self.color[None, :] * (1 - mix) + self.color2[None, :] * mix
        weave = 1.0 + 0.06 * fade(fp, np.pi / self.weave_per_m) * np.sin(u * self.weave_per_m) * \
            np.sin(v * self.weave_per_m)
        grain = 1.0 + 0.08 * fade(fp, 0.003) * bank.sample_metric(0, u, v, scale_m=0.0015)
        return np.clip(out * (weave * grain)[:, None], 0.0, 1.0).astype(np.float32)


@dataclass
class Marble(Material):
    """Stone / marble: turbulent veins."""

    vein: np.ndarray = field(default_factory=lambda: np.array([0.35, 0.35, 0.38], np.float32))
    frequency_per_m: float = 6.0
    turbulence: float = 2.5

    def albedo(self, u, v, bank, footprint=None):
        fp = _footprint(footprint, len(u))
        turb = bank.sample_metric(1, u, v, scale_m=0.015)
        vein = np.abs(np.sin((u + 0.6 * v) * self.frequency_per_m + self.turbulence * turb)) ** 0.25
        keep = fade(fp, 0.1 / self.frequency_per_m)
        mix = ((1.0 - vein) * keep + 0.2 * (1.0 - keep))[:, None]
        out = self.color[None, :] * (1 - mix) + self.vein[None, :] * mix
        return np.clip(out, 0.0, 1.0).astype(np.float32)


@dataclass
class Screen(Material):
    """Monitor / TV screen: near black with a faint reflection gradient; often loses depth (glossy)."""

    def albedo(self, u, v, bank, footprint=None):
        shade = 1.0 + 0.5 * np.clip(0.6 * u - 0.4 * v, -1.0, 1.0)
        return np.clip(self.color[None, :] * shade[:, None], 0.0, 1.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------- decals
@dataclass
class Picture:
    """Procedural picture content (poster, painting, photo, book cover) in normalised coordinates [0, 1]².

    shapes: rows (kind, x, y, sx, sy, r, g, b): kind 0 = ellipse, 1 = rectangle, 2 = horizontal band,
    3 = text line (a thin dark bar). ``background`` = (2, 3) colours of a vertical gradient.
    """

    background: np.ndarray
    shapes: np.ndarray
    border: float = 0.0
    border_color: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))

    @classmethod
    def random(cls, rng: np.random.Generator) -> "Picture":
        style = rng.integers(3)
        if style == 0:  # landscape-like: sky gradient and horizon bands
            bg = np.stack([random_color(rng, "accent") * 0.6 + 0.4, random_color(rng, "any")])
        else:
            bg = np.stack([random_color(rng, "any"), random_color(rng, "any")])
        n = int(rng.integers(2, 8))
        shapes = []
        for _ in range(n):
            kind = int(rng.choice(4, p=[0.35, 0.3, 0.15, 0.2]))
            c = random_color(rng, "accent" if rng.random() < 0.6 else "any")
            if kind == 3:
                c = random_color(rng, "dark")
                shapes.append([kind, rng.uniform(0.1, 0.5), rng.uniform(0.1, 0.9), rng.uniform(0.2, 0.8),
                               rng.uniform(0.02, 0.05), *c])
            else:
                shapes.append([kind, rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.05, 0.4),
                               rng.uniform(0.05, 0.4), *c])
        border = rng.uniform(0.03, 0.12) if rng.random() < 0.4 else 0.0
        return cls(background=bg.astype(np.float32), shapes=np.array(shapes, np.float32), border=border,
                   border_color=random_color(rng, "neutral"))

    def albedo(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(n,) s, (n,) t in [0, 1] (t = 0 at the bottom) -> (n, 3) float32."""
        g = np.clip(t, 0, 1)[:, None]
        out = self.background[0][None, :] * g + self.background[1][None, :] * (1 - g)
        for kind, x, y, sx, sy, r, gg, b in self.shapes:
            if kind == 0:
                m = ((s - x) / sx) ** 2 + ((t - y) / sy) ** 2 < 1.0
            elif kind == 1:
                m = (np.abs(s - x) < sx * 0.5) & (np.abs(t - y) < sy * 0.5)
            elif kind == 2:
                m = np.abs(t - y) < sy * 0.3
            else:
                m = (s > x) & (s < x + sx) & (np.abs(t - y) < sy * 0.5)
            out[m] = (r, gg, b)
        if self.border > 0:
            edge = (s < self.border) | (s > 1 - self.border) | (t < self.border) | (t > 1 - self.border)
            out[edge] = self.border_color
        return out.astype(np.float32)


@dataclass
class Decal:
    """A flat overlay on a surface (poster, rug, picture), axis-aligned in the surface's (u, v) frame.

    It changes colour only: a decal is coplanar with its surface and belongs to the same plane instance.
    """

    u0: float
    v0: float
    u1: float
    v1: float
    picture: Picture | None = None
    material: Material | None = None

    def apply(self, u: np.ndarray, v: np.ndarray, albedo: np.ndarray, bank: NoiseBank,
              footprint: np.ndarray | None = None) -> None:
        """Overwrite ``albedo`` (n, 3) in place where (u, v) falls inside the decal."""
        m = (u >= self.u0) & (u <= self.u1) & (v >= self.v0) & (v <= self.v1)
        if not m.any():
            return
        if self.picture is not None:
            s = (u[m] - self.u0) / (self.u1 - self.u0)
            t = (v[m] - self.v0) / (self.v1 - self.v0)
            albedo[m] = self.picture.albedo(s, t)
        elif self.material is not None:
            albedo[m] = self.material.albedo(u[m] - self.u0, v[m] - self.v0, bank,
                                             None if footprint is None else footprint[m])


# ---------------------------------------------------------------------------------------------- samplers
def representative_color(material: Material) -> np.ndarray:
    """The dominant colour of a material (first palette colour for patterned ones)."""
    colors = getattr(material, "colors", None)
    return np.asarray(colors[0] if colors is not None else material.color, np.float32)


def random_wall_material(rng: np.random.Generator) -> Material:
    r = rng.random()
    base = random_color(rng, "wall")
    if r < 0.55:
        return Paint(color=base, blotch=rng.uniform(0.01, 0.06), blotch_scale_m=rng.uniform(0.01, 0.08),
                     grain=rng.uniform(0.0, 0.03), offset=tuple(rng.uniform(0, 256, 2)))
    if r < 0.72:
        k = int(rng.integers(2, 4))
        colors = np.stack([jitter_color(rng, base, 0.15) if i else base for i in range(k)])
        widths = rng.uniform(0.01, 0.12, k)
        return Stripes(colors=colors, widths_m=widths)
    if r < 0.8:
        return Dots(color=base, dot_color=random_color(rng, "any"), spacing_m=rng.uniform(0.05, 0.2),
                    radius_m=rng.uniform(0.005, 0.03))
    if r < 0.9:  # tiled wall (bathroom, kitchen) or brick
        if rng.random() < 0.5:
            return Tiles(colors=np.stack([base, jitter_color(rng, base, 0.1)]), tile_u_m=rng.uniform(0.1, 0.4),
                         tile_v_m=rng.uniform(0.1, 0.4), grout_m=rng.uniform(0.002, 0.006),
                         grout_color=random_color(rng, "neutral"), pattern=str(rng.choice(["uniform", "random"])),
                         salt=int(rng.integers(1 << 30)))
        brick = hsv(rng.uniform(0.0, 0.07), rng.uniform(0.4, 0.7), rng.uniform(0.35, 0.7))
        return Tiles(colors=np.stack([brick, jitter_color(rng, brick, 0.2)]), tile_u_m=rng.uniform(0.2, 0.25),
                     tile_v_m=rng.uniform(0.06, 0.08), grout_m=0.01, grout_color=random_color(rng, "neutral"),
                     pattern="random", stagger=0.5, variation=0.15, salt=int(rng.integers(1 << 30)))
    return Wood(color=random_color(rng, "wood"), dark=random_color(rng, "wood") * 0.6,
                rings_per_m=rng.uniform(10, 50), plank_width_m=rng.uniform(0.08, 0.2), plank_length_m=10.0,
                salt=int(rng.integers(1 << 30)))


def random_floor_material(rng: np.random.Generator) -> Material:
    r = rng.random()
    if r < 0.4:
        light = random_color(rng, "wood")
        return Wood(color=light, dark=light * rng.uniform(0.45, 0.8), rings_per_m=rng.uniform(15, 60),
                    warp=rng.uniform(0.2, 1.0), plank_width_m=rng.uniform(0.08, 0.25),
                    plank_length_m=rng.uniform(0.6, 2.2), gap_m=rng.uniform(0.001, 0.004),
                    tint=rng.uniform(0.05, 0.25), salt=int(rng.integers(1 << 30)))
    if r < 0.7:
        c0 = random_color(rng, "neutral" if rng.random() < 0.6 else "any")
        c1 = jitter_color(rng, c0, 0.2) if rng.random() < 0.6 else random_color(rng, "neutral")
        size = rng.uniform(0.2, 0.8)
        return Tiles(colors=np.stack([c0, c1]), tile_u_m=size, tile_v_m=size * rng.choice([1.0, 1.0, 0.5]),
                     grout_m=rng.uniform(0.002, 0.008), grout_color=random_color(rng, "neutral"),
                     pattern=str(rng.choice(["uniform", "checker", "random"])), stagger=float(rng.choice([0, 0, 0.5])),
                     variation=rng.uniform(0.02, 0.15), salt=int(rng.integers(1 << 30)))
    if r < 0.85:
        c = random_color(rng, "fabric")
        return Fabric(color=c, color2=jitter_color(rng, c, 0.3), weave_per_m=rng.uniform(150, 600),
                      mottle=rng.uniform(0.1, 0.5))
    if r < 0.93:
        return Marble(color=random_color(rng, "neutral"), vein=random_color(rng, "neutral"),
                      frequency_per_m=rng.uniform(2, 10), turbulence=rng.uniform(1, 4), specular=0.3, shininess=40)
    return Paint(color=random_color(rng, "neutral"), blotch=rng.uniform(0.03, 0.12),
                 blotch_scale_m=rng.uniform(0.02, 0.1), grain=rng.uniform(0.01, 0.05))


def random_furniture_material(rng: np.random.Generator) -> Material:
    r = rng.random()
    if r < 0.4:
        c = random_color(rng, "wood")
        return Wood(color=c, dark=c * rng.uniform(0.5, 0.85), rings_per_m=rng.uniform(20, 80),
                    warp=rng.uniform(0.3, 1.2), tint=0.0, salt=int(rng.integers(1 << 30)),
                    specular=rng.uniform(0.0, 0.2), shininess=30)
    if r < 0.75:
        return Paint(color=random_color(rng, "neutral" if rng.random() < 0.6 else "any"),
                     blotch=rng.uniform(0.0, 0.03), blotch_scale_m=0.05, grain=rng.uniform(0.0, 0.02),
                     specular=rng.uniform(0.0, 0.35), shininess=rng.uniform(10, 60))
    if r < 0.9:
        c = random_color(rng, "fabric")
        return Fabric(color=c, color2=jitter_color(rng, c, 0.25), weave_per_m=rng.uniform(200, 700),
                      mottle=rng.uniform(0.05, 0.3))
    return Marble(color=random_color(rng, "neutral"), vein=random_color(rng, "neutral"),
                  frequency_per_m=rng.uniform(4, 15), turbulence=rng.uniform(1, 4), specular=0.3, shininess=50)


def random_object_material(rng: np.random.Generator) -> Material:
    """Small objects (balls, bins, vases): plain plastic/metal/ceramic, often saturated."""
    if rng.random() < 0.2:
        c = random_color(rng, "fabric")
        return Fabric(color=c, color2=jitter_color(rng, c, 0.3))
    color = random_color(rng, "accent" if rng.random() < 0.6 else "any")
    dark = color.max() < 0.15
    return Paint(color=color, blotch=0.02, grain=0.0, specular=rng.uniform(0.0, 0.6), shininess=rng.uniform(10, 80),
                 ir_dropout=0.6 if dark else 0.0)
