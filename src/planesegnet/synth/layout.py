"""Procedural indoor layouts: rooms (rectangular, L-shaped, attic, with alcoves, doors and windows),
furniture made of planar faces, curved objects, a lamp, and hand-held / robot camera poses.

All sampling draws from one ``rng`` so a scene is a pure function of its seed.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from . import textures as tx
from .scene import Light, Scene, SceneBuilder, Surface, UP, rotation_axis, rotation_z

CELL_M = 0.05  # occupancy grid resolution


# ---------------------------------------------------------------------------------------------- occupancy
class Occupancy:
    """Floor occupancy grid: which 5 cm cells are outside the room or under furniture."""

    def __init__(self, outline: np.ndarray):
        self.lo = outline.min(0) - 0.2
        hi = outline.max(0) + 0.2
        self.shape = tuple(np.ceil((hi - self.lo) / CELL_M).astype(int))[::-1]  # (rows = y, cols = x)
        inside = np.zeros(self.shape, np.uint8)
        cv2.fillPoly(inside, [self._to_cells(outline)], 1)
        self.inside = inside.astype(bool)
        self.blocked = ~self.inside

    def _to_cells(self, pts: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(pts) - self.lo) / CELL_M).astype(np.int32)

    def footprint(self, center, half, yaw: float, margin: float = 0.0) -> np.ndarray:
        hx, hy = half[0] + margin, half[1] + margin
        R = rotation_z(yaw)[:2, :2]
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ R.T + np.asarray(center)[:2]
        mask = np.zeros(self.shape, np.uint8)
        cv2.fillPoly(mask, [self._to_cells(corners)], 1)
        return mask.astype(bool)

    def fits(self, center, half, yaw, margin=0.02) -> bool:
        fp = self.footprint(center, half, yaw, margin)
        return fp.any() and not (fp & self.blocked).any()

    def block(self, center, half, yaw) -> None:
        self.blocked |= self.footprint(center, half, yaw)

    def free_points(self, clearance_m: float) -> np.ndarray:
        """(k, 2) world positions of cell centres at least ``clearance_m`` from anything blocked."""
        free = (~self.blocked).astype(np.uint8)
        dist = cv2.distanceTransform(free, cv2.DIST_L2, 5) * CELL_M
        rows, cols = np.nonzero(dist >= clearance_m)
        return np.stack([cols, rows], 1) * CELL_M + self.lo


# ---------------------------------------------------------------------------------------------- room
@dataclass
class Wall:
    """A wall segment of the floor outline (interior on the left of p0 → p1)."""

    p0: np.ndarray
    p1: np.ndarray
    height: float  # top at both ends (attic gable walls are not listed as usable walls)
    openings: list = field(default_factory=list)  # (s0, s1, z0, z1, kind)
    usable: bool = True  # furniture may stand against it
    max_item_height: float = 9.0

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def tangent(self) -> np.ndarray:
        return (self.p1 - self.p0) / self.length

    @property
    def normal(self) -> np.ndarray:
        t = self.tangent
        return np.array([-t[1], t[0]])  # inward

    def point(self, s: float, z: float = 0.0) -> np.ndarray:
        p = self.p0 + s * self.tangent
        return np.array([p[0], p[1], z])

    def facing_yaw(self) -> float:
        """Yaw of a piece of furniture whose front (local -y) faces into the room from this wall."""
        n = self.normal
        return float(np.arctan2(n[0], -n[1]))


@dataclass
class Room:
    outline: np.ndarray
    height: float
    walls: list
    occupancy: Occupancy
    kind: str
    slopes: list = field(default_factory=list)  # attic: (axis 0/1, side, knee_height, run) per sloped side
    floor_extra: list = field(default_factory=list)  # recess floors: extra polygons of the floor surface
    ceiling_extra: list = field(default_factory=list)
    floor_surface: Surface | None = None

    def ceiling_at(self, x: float, y: float) -> float:
        h = self.height
        lo, hi = self.outline.min(0), self.outline.max(0)
        for axis, side, knee, run in self.slopes:
            coord = (x, y)[axis]
            dist = coord - lo[axis] if side == 0 else hi[axis] - coord
            if dist < run:
                h = min(h, knee + (self.height - knee) * max(dist, 0.0) / run)
        return h


def _wall_pieces(length: float, height: float, openings) -> list:
    """Rectangles (s0, s1, z0, z1) covering the wall minus its openings."""
    pieces = []
    s = 0.0
    for s0, s1, z0, z1, _kind in sorted(openings):
        if s0 > s:
            pieces.append((s, s0, 0.0, height))
        if z0 > 0:
            pieces.append((s0, s1, 0.0, z0))
        if z1 < height:
            pieces.append((s0, s1, z1, height))
        s = s1
    if s < length:
        pieces.append((s, length, 0.0, height))
    return pieces


def build_room(b: SceneBuilder, rng: np.random.Generator, mats: dict) -> Room:
    W = rng.uniform(3.0, 7.5)
    D = rng.uniform(2.8, 6.5)
    H = rng.uniform(2.4, 3.1)
    kind = str(rng.choice(["box", "L", "attic", "alcove"], p=[0.3, 0.25, 0.2, 0.25]))
    if kind == "L" and min(W, D) > 3.2:
        a, c = rng.uniform(0.8, W * 0.45), rng.uniform(0.8, D * 0.45)
        outline = np.array([[0, 0], [W, 0], [W, D - c], [W - a, D - c], [W - a, D], [0, D]])
    else:
        kind = "box" if kind == "L" else kind
        outline = np.array([[0, 0], [W, 0], [W, D], [0, D]])
    room = Room(outline=outline.astype(np.float64), height=H, walls=[], occupancy=Occupancy(outline), kind=kind)
    if kind == "attic":
        sides = [(1, 0)] if rng.random() < 0.6 else [(1, 0), (1, 1)]
        for axis, side in sides:
            run = rng.uniform(0.25, 0.42) * D
            room.slopes.append((axis, side, rng.uniform(0.7, 1.5), run))
        room.height = H = H + rng.uniform(0.0, 0.4)
    n = len(outline)
    for i in range(n):
        p0, p1 = outline[i].astype(np.float64), outline[(i + 1) % n].astype(np.float64)
        room.walls.append(Wall(p0=p0, p1=p1, height=H))

    # --- openings: doors, windows, alcoves, niches on full-height walls
    full_walls = [w for w in room.walls if not _under_slope(room, w) and _gable_profile(room, w) is None]
    n_doors = int(rng.choice([0, 1, 1, 2]))
    n_windows = int(rng.choice([0, 1, 1, 2, 3]))
    n_alcoves = int(rng.integers(1, 3)) if kind == "alcove" else int(rng.random() < 0.1)
    n_niches = int(rng.random() < 0.25)
    plan = ["door"] * n_doors + ["window"] * n_windows + ["alcove"] * n_alcoves + ["niche"] * n_niches
    for what in plan if full_walls else []:
        for _try in range(8):
            wall = full_walls[int(rng.integers(len(full_walls)))]
            if what == "door":
                width, z0, z1 = rng.uniform(0.75, 0.95), 0.0, min(rng.uniform(1.95, 2.15), H - 0.15)
            elif what == "window":
                z0 = rng.uniform(0.6, 1.1)
                width, z1 = rng.uniform(0.5, 2.0), min(z0 + rng.uniform(0.8, 1.5), H - 0.15)
            elif what == "alcove":
                width, z0 = rng.uniform(0.8, 2.4), 0.0
                z1 = H if rng.random() < 0.5 else rng.uniform(1.9, H - 0.2)
            else:
                z0 = rng.uniform(0.7, 1.3)
                width, z1 = rng.uniform(0.35, 1.2), z0 + rng.uniform(0.3, 0.8)
            if wall.length < width + 0.3:
                continue
            s0 = rng.uniform(0.15, wall.length - width - 0.15)
            s1 = s0 + width
            if any(s0 < o[1] + 0.15 and s1 > o[0] - 0.15 for o in wall.openings):
                continue
            wall.openings.append((s0, s1, z0, z1, what))
            break

    # --- walls and recesses
    wall_mat = mats["wall"]
    for wall in room.walls:
        if _under_slope(room, wall):
            side_h = _knee_height(room, wall)
            wall.usable = True
            wall.max_item_height = side_h - 0.05
            pts = [wall.point(0, 0), wall.point(wall.length, 0), wall.point(wall.length, side_h), wall.point(0, side_h)]
            b.polygon(np.array(pts), wall_mat, outward=_n3(wall.normal), name="wall", casts_shadow=False)
            continue
        gable = _gable_profile(room, wall)
        if gable is not None:
            b.polygon(gable, wall_mat, outward=_n3(wall.normal), name="wall", casts_shadow=False)
            continue
        pieces = _wall_pieces(wall.length, H, wall.openings)
        polys = [np.array([wall.point(s0, z0), wall.point(s1, z0), wall.point(s1, z1), wall.point(s0, z1)])
                 for s0, s1, z0, z1 in pieces]
        b.polygons(polys, wall_mat, outward=_n3(wall.normal), name="wall")
        for opening in wall.openings:
            _build_opening(b, rng, room, wall, opening, mats)

    # --- floor, ceiling (and attic slopes)
    floor_polys = _outline_rects(outline) + room.floor_extra
    floor = b.polygons([_rect3(r, 0.0) for r in floor_polys if not isinstance(r, np.ndarray)]
                       + [r for r in floor_polys if isinstance(r, np.ndarray)],
                       mats["floor"], outward=UP, name="floor", u_hint=[1, 0, 0] if rng.random() < 0.5 else [0, 1, 0])
    room.floor_surface = floor
    ceil_rects = _outline_rects(outline)
    if room.slopes:
        (x0, y0), (x1, y1) = outline.min(0), outline.max(0)
        flat_lo, flat_hi = y0, y1
        for axis, side, knee, run in room.slopes:
            if side == 0:
                flat_lo = y0 + run
                pts = [[x0, y0, knee], [x0, flat_lo, H], [x1, flat_lo, H], [x1, y0, knee]]
            else:
                flat_hi = y1 - run
                pts = [[x0, y1, knee], [x1, y1, knee], [x1, flat_hi, H], [x0, flat_hi, H]]
            b.polygon(np.array(pts, float), mats["ceiling"], outward=[0, 0, -1], name="roof slope",
                      casts_shadow=False)
        ceil_rects = [(x0, flat_lo, x1, flat_hi)]
    ceil_polys = [_rect3(r, H) for r in ceil_rects] + room.ceiling_extra
    b.polygons(ceil_polys, mats["ceiling"], outward=-UP, name="ceiling")
    return room


def _n3(n2) -> np.ndarray:
    return np.array([n2[0], n2[1], 0.0])


def _rect3(r, z) -> np.ndarray:
    x0, y0, x1, y1 = r
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)


def _outline_rects(outline: np.ndarray) -> list:
    """Decompose a rectangle or an L outline (axis-aligned) into convex rectangles (x0, y0, x1, y1)."""
    if len(outline) == 4:
        (x0, y0), (x1, y1) = outline.min(0), outline.max(0)
        return [(x0, y0, x1, y1)]
    # L: [[0,0],[W,0],[W,D-c],[W-a,D-c],[W-a,D],[0,D]]
    W, Dc = outline[2]
    Wa, D = outline[4]
    return [(0.0, 0.0, W, Dc), (0.0, Dc, Wa, D)]


def _under_slope(room: Room, wall: Wall) -> bool:
    """Knee wall: runs along the low edge of a roof slope."""
    lo, hi = room.outline.min(0), room.outline.max(0)
    for axis, side, _knee, _run in room.slopes:
        edge = lo[axis] if side == 0 else hi[axis]
        if abs(wall.p0[axis] - edge) < 1e-9 and abs(wall.p1[axis] - edge) < 1e-9:
            return True
    return False


def _knee_height(room: Room, wall: Wall) -> float:
    lo, hi = room.outline.min(0), room.outline.max(0)
    for axis, side, knee, _run in room.slopes:
        edge = lo[axis] if side == 0 else hi[axis]
        if abs(wall.p0[axis] - edge) < 1e-9:
            return knee
    return room.height


def _gable_profile(room: Room, wall: Wall):
    """Polygon of a wall whose top follows the roof slopes (attic end wall), or None for a plain wall."""
    if not room.slopes:
        return None
    lo, hi = room.outline.min(0), room.outline.max(0)
    ys = [lo[1]]
    for axis, side, knee, run in room.slopes:
        ys += [lo[1] + run] if side == 0 else [hi[1] - run]
    ys.append(hi[1])
    ys = sorted(set(ys))
    if abs(wall.tangent[0]) > 0.5:  # runs along the slope's low edge direction: a plain wall
        return None
    x = wall.p0[0]
    top = [np.array([x, y, room.ceiling_at(x, y)]) for y in ys]
    return np.array([[x, lo[1], 0.0], [x, hi[1], 0.0]] + top[::-1])


def _build_opening(b: SceneBuilder, rng, room: Room, wall: Wall, opening, mats) -> None:
    """Door, window, alcove or niche: the recess behind the wall opening, each face its own plane."""
    s0, s1, z0, z1, kind = opening
    t, n = _n3(wall.tangent), _n3(wall.normal)
    depth = {"door": rng.uniform(0.08, 0.22), "window": rng.uniform(0.12, 0.35),
             "alcove": rng.uniform(0.35, 1.1), "niche": rng.uniform(0.15, 0.4)}[kind]
    A = wall.point(s0)
    Bp = wall.point(s1)
    back = -n * depth
    jamb_mat = mats["wall"] if kind in ("alcove", "niche") or rng.random() < 0.6 else mats["trim"]

    def quad(p, q, r, s_, mat, outward, name):
        b.polygon(np.array([p, q, r, s_]), mat, outward=outward, name=name, casts_shadow=False)

    zA, zB = np.array([0, 0, z0]), np.array([0, 0, z1])
    # side jambs face each other across the opening
    quad(A + zA, A + zA + back, A + zB + back, A + zB, jamb_mat, t, f"{kind} side")
    quad(Bp + zA, Bp + zB, Bp + zB + back, Bp + zA + back, jamb_mat, -t, f"{kind} side")
    if z1 < room.height - 1e-9:
        quad(A + zB, A + zB + back, Bp + zB + back, Bp + zB, jamb_mat, -UP, f"{kind} top")
    else:
        room.ceiling_extra.append(np.array([A + zB, Bp + zB, Bp + zB + back, A + zB + back]))
    if z0 > 0:
        quad(A + zA, Bp + zA, Bp + zA + back, A + zA + back, jamb_mat, UP, f"{kind} bottom")
    else:
        room.floor_extra.append(np.array([A, Bp, Bp + back, A + back]))
    # the back of the recess
    if kind == "door":
        door_mat = mats["door"]
        quad(A + zA + back, Bp + zA + back, Bp + zB + back, A + zB + back, door_mat, n, "door")
        b.new_group()
        width, height = s1 - s0, z1 - z0
        if rng.random() < 0.6:  # raised panels: thin boxes on the door leaf, each its own plane
            rows = int(rng.choice([1, 2]))
            n_cols = 1 if width < 0.8 else int(rng.choice([1, 2]))
            pw = (width - 0.12 - 0.06 * (n_cols - 1)) / n_cols
            ph = (height - 0.18 - 0.08 * (rows - 1)) / rows
            for r in range(rows):
                for c in range(n_cols):
                    uc = s0 + 0.06 + pw / 2 + c * (pw + 0.06)
                    zc = z0 + 0.1 + ph / 2 + r * (ph + 0.08)
                    center = wall.point(uc, zc) + back + n * 0.006
                    b.box(center, (pw, 0.012, ph), _wall_rotation(wall), door_mat, skip=("bottom", "back"),
                          name="door panel", casts_shadow=False)
        handle_s = s0 + 0.08 if rng.random() < 0.5 else s1 - 0.08
        hc = wall.point(handle_s, z0 + 1.0) + back + n * 0.05
        b.cylinder(hc, t, 0.01, 0.06, mats["metal"], name="handle")
        b.end_group()
        _trim(b, rng, wall, s0, s1, z0, z1, mats["trim"])
    elif kind == "window":
        quad(A + zA + back, Bp + zA + back, Bp + zB + back, A + zB + back, mats["window"], n, "window pane")
        if rng.random() < 0.5:  # glazing bars
            b.new_group()
            mid = 0.5 * (s0 + s1)
            R = _wall_rotation(wall)
            b.box(wall.point(mid, 0.5 * (z0 + z1)) + back + n * 0.02, (0.04, 0.04, z1 - z0), R, mats["trim"],
                  skip=("bottom", "back", "top"), name="window bar", casts_shadow=False)
            b.end_group()
        if rng.random() < 0.5:
            b.new_group()
            b.box(wall.point(0.5 * (s0 + s1), z0 - 0.02) + n * 0.04, (s1 - s0 + 0.1, 0.08, 0.04),
                  _wall_rotation(wall), mats["trim"], skip=("back",), name="window sill")
            b.end_group()
        if rng.random() < 0.5:
            _trim(b, rng, wall, s0, s1, z0, z1, mats["trim"])
        if rng.random() < 0.45:
            _curtains(b, rng, room, wall, s0, s1, z1, mats)
    else:
        quad(A + zA + back, Bp + zA + back, Bp + zB + back, A + zB + back, mats["wall"], n, f"{kind} back")
    if kind in ("door", "alcove"):
        wall_block = (s0 - 0.05, s1 + 0.05)
    else:
        wall_block = None
    # furniture must not block doors or alcoves (nor stand in front of them)
    if wall_block is not None:
        c = wall.point(0.5 * (s0 + s1))[:2] + wall.normal * 0.5
        room.occupancy.block(c, (0.5 * (s1 - s0) + 0.05, 0.55), np.arctan2(wall.tangent[1], wall.tangent[0]))


def _curtains(b: SceneBuilder, rng, room: Room, wall: Wall, s0, s1, z1, mats) -> None:
    """Pleated curtains beside a window: rows of overlapping vertical cylinders (non-planar) on a rod."""
    top = min(z1 + rng.uniform(0.05, 0.25), room.height - 0.05)
    bottom = rng.uniform(0.0, 0.03) if rng.random() < 0.6 else max(0.3, z1 - 1.8)
    r = rng.uniform(0.03, 0.07)
    n3 = _n3(wall.normal)
    off = rng.uniform(0.06, 0.12)
    mat = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
    width = rng.uniform(0.25, 0.6)
    b.new_group()
    rod_len = (s1 - s0) + 2 * width + 0.1
    b.cylinder(wall.point(0.5 * (s0 + s1), top + 0.02) + n3 * off, _n3(wall.tangent), 0.012, rod_len / 2,
               mats["metal"], name="curtain rod", casts_shadow=False)
    for a, c in ((s0 - width + 0.1, s0 + 0.1), (s1 - 0.1, s1 + width - 0.1)):
        n_pleats = max(2, int(round((c - a) / (1.6 * r))))
        for k, s in enumerate(np.linspace(a + r, c - r, n_pleats)):
            if s < r or s > wall.length - r:
                continue
            depth = off + (0.35 * r if k % 2 else 0.0)
            # no shadows: they would fall on the wall right behind, at the cost of testing the whole wall
            b.cylinder(wall.point(s, 0.5 * (top + bottom)) + n3 * depth, UP, r, 0.5 * (top - bottom), mat,
                       caps=(False, False), name="curtain", casts_shadow=False)
        if bottom < 0.1:
            center = wall.point(0.5 * (a + c))[:2] + wall.normal * (off + r)
            room.occupancy.block(center, (0.5 * (c - a) + 0.05, r + 0.1), np.arctan2(wall.tangent[1], wall.tangent[0]))
    b.end_group()


def _wall_rotation(wall: Wall) -> np.ndarray:
    """Rotation with local x along the wall, local -y into the room."""
    return rotation_z(wall.facing_yaw())


def _trim(b: SceneBuilder, rng, wall: Wall, s0, s1, z0, z1, mat) -> None:
    """Architrave: three thin boxes framing an opening, standing proud of the wall."""
    b.new_group()
    R = _wall_rotation(wall)
    w, d = rng.uniform(0.04, 0.09), rng.uniform(0.01, 0.025)
    n = _n3(wall.normal)
    for s in (s0 - w / 2, s1 + w / 2):
        b.box(wall.point(s, 0.5 * (z0 + z1 + w)) + n * d / 2, (w, d, z1 - z0 + w), R, mat, skip=("back",),
              name="trim", casts_shadow=False)
    b.box(wall.point(0.5 * (s0 + s1), z1 + w / 2) + n * d / 2, (s1 - s0, d, w), R, mat,
          skip=("back", "left", "right"), name="trim", casts_shadow=False)
    if z0 > 0:
        b.box(wall.point(0.5 * (s0 + s1), z0 - w / 2) + n * d / 2, (s1 - s0 + 2 * w, d, w), R, mat,
              skip=("back",), name="trim", casts_shadow=False)
    b.end_group()


# ---------------------------------------------------------------------------------------------- furniture
class Place:
    """A local frame on the floor: x right, -y front, z up (yaw about the world z axis)."""

    def __init__(self, x, y, yaw, z=0.0):
        self.R = rotation_z(yaw)
        self.o = np.array([x, y, z], np.float64)
        self.yaw = yaw

    def p(self, local) -> np.ndarray:
        return self.o + self.R @ np.asarray(local, np.float64)

    def box(self, b: SceneBuilder, center, size, mat, tilt=None, **kw):
        R = self.R if tilt is None else self.R @ tilt
        return b.box(self.p(center), size, R, mat, **kw)


@dataclass
class Support:
    """A horizontal rectangle where small objects may stand."""

    center: np.ndarray  # (3,) world, top surface height in z
    half: tuple
    yaw: float
    max_height: float = 0.5


def _handle(b, rng, place: Place, local, mats, vertical=False):
    mat = mats["metal"]
    kind = rng.random()
    if kind < 0.4:
        b.ellipsoid(place.p(local), np.full(3, rng.uniform(0.012, 0.02)), np.eye(3), mat, name="knob")
    elif kind < 0.8:
        axis = place.R @ ([0, 0, 1] if vertical else [1, 0, 0])
        b.cylinder(place.p(local), axis, 0.007, rng.uniform(0.04, 0.1), mat, name="handle")
    else:
        size = (0.012, 0.02, 0.1) if vertical else (0.1, 0.02, 0.012)
        place.box(b, local, size, mat, skip=("back",), name="handle")


def furniture_cabinet(b, rng, place: Place, dims, mats, tall=False):
    w, d, h = dims
    body = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    front = body if rng.random() < 0.5 else mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    plinth = rng.uniform(0.05, 0.12) if rng.random() < 0.6 else 0.0
    if plinth:
        place.box(b, (0, 0.03, plinth / 2), (w - 0.04, d - 0.06, plinth), body, skip=("bottom", "top", "back"),
                  name="cabinet plinth")
    top_t = 0.0
    if rng.random() < 0.5 and not tall:
        top_t = rng.uniform(0.02, 0.04)
        place.box(b, (0, -0.015, h - top_t / 2), (w + 0.04, d + 0.03, top_t), front if rng.random() < 0.5 else body,
                  skip=("back",), name="cabinet top")
    body_h = h - plinth - top_t
    place.box(b, (0, 0, plinth + body_h / 2), (w, d, body_h), body,
              skip=("bottom", "back") + (("top",) if top_t else ()), name="cabinet")
    # drawer fronts / doors: a grid of thin boxes standing proud of the carcass front
    n_cols = 1 if w < 0.55 else int(rng.integers(1, 4 if w > 1.0 else 3))
    if tall:
        n_rows = 1 if rng.random() < 0.7 else 2
    else:
        n_rows = int(rng.integers(1, max(2, int(body_h / 0.2)) + 1))
        n_rows = min(n_rows, 5)
    gap = rng.uniform(0.003, 0.01)
    fw = (w - gap * (n_cols + 1)) / n_cols
    fh = (body_h - gap * (n_rows + 1)) / n_rows
    t = rng.uniform(0.012, 0.022)
    for r in range(n_rows):
        for c in range(n_cols):
            x = -w / 2 + gap + fw / 2 + c * (fw + gap)
            z = plinth + gap + fh / 2 + r * (fh + gap)
            place.box(b, (x, -d / 2 - t / 2, z), (fw, t, fh), front, skip=("back",), name="cabinet front")
            if rng.random() < 0.85:
                if n_rows == 1 and n_cols > 1 or tall:
                    hx = x + (fw / 2 - 0.05) * (1 if c % 2 == 0 else -1)
                    _handle(b, rng, place, (hx, -d / 2 - t - 0.02, z + (0.0 if not tall else 0.05)), mats,
                            vertical=True)
                else:
                    _handle(b, rng, place, (x, -d / 2 - t - 0.02, z + fh * 0.25), mats)
    return [Support(place.p((0, 0, h)), (w / 2, d / 2), place.yaw, max_height=0.6)]


def furniture_bookshelf(b, rng, place: Place, dims, mats):
    w, d, h = dims
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    t = rng.uniform(0.015, 0.03)
    for side in (-1, 1):
        place.box(b, (side * (w / 2 - t / 2), 0, h / 2), (t, d, h), mat, skip=("bottom", "back"), name="shelf side")
    place.box(b, (0, 0, h - t / 2), (w - 2 * t, d, t), mat, skip=("back", "left", "right"), name="shelf top")
    back_mat = mat if rng.random() < 0.6 else mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    b.polygon(np.array([place.p(p) for p in [(-w / 2 + t, d / 2 - 0.01, 0), (w / 2 - t, d / 2 - 0.01, 0),
                                              (w / 2 - t, d / 2 - 0.01, h - t), (-w / 2 + t, d / 2 - 0.01, h - t)]]),
              back_mat, outward=place.R @ [0, -1, 0], name="shelf back")
    n_shelves = int(np.clip(round(h / rng.uniform(0.28, 0.42)), 2, 6))
    levels = np.linspace(rng.uniform(0.05, 0.12), h - t, n_shelves + 1)[:-1]
    supports = []
    for k, z in enumerate(levels):
        place.box(b, (0, -0.005, z + t / 2), (w - 2 * t, d - 0.01, t), mat,
                  skip=("back", "left", "right") + (("bottom",) if z < 0.2 else ()), name="shelf board")
        gap_h = (levels[k + 1] if k + 1 < len(levels) else h - t) - (z + t)
        # rows of books: one box per row, striped like book spines
        x = -w / 2 + t + rng.uniform(0.0, 0.1)
        while x < w / 2 - t - 0.1 and rng.random() < 0.85:
            run = min(rng.uniform(0.1, 0.5), w / 2 - t - x)
            bh = min(gap_h - 0.02, rng.uniform(0.15, 0.3))
            bd = min(d - 0.03, rng.uniform(0.12, 0.25))
            if bh > 0.05 and run > 0.05:
                spines = tx.Stripes(colors=np.stack([tx.random_color(rng, "any") for _ in range(4)]),
                                    widths_m=rng.uniform(0.015, 0.05, 4))
                place.box(b, (x + run / 2, -d / 2 + 0.01 + bd / 2 + rng.uniform(0, 0.02), z + t + bh / 2),
                          (run, bd, bh), mats["paper"], materials={"front": spines},
                          skip=("bottom", "back"), name="books")
            x += run + rng.uniform(0.02, 0.3)
        supports.append(Support(place.p((0, 0, z + t)), (w / 2 - t, d / 2), place.yaw, max_height=gap_h - 0.03))
    return supports[-1:] if rng.random() < 0.5 else [supports[int(rng.integers(len(supports)))]]


def furniture_table(b, rng, place: Place, dims, mats, desk=False):
    w, d, h = dims
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    t = rng.uniform(0.02, 0.05)
    place.box(b, (0, 0, h - t / 2), (w, d, t), mat, skip=(), name="table top")
    leg_kind = rng.random()
    inset = rng.uniform(0.03, 0.08)
    leg_mat = mat if rng.random() < 0.6 else mats["metal"]
    if leg_kind < 0.5:
        s = rng.uniform(0.03, 0.06)
        for sx in (-1, 1):
            for sy in (-1, 1):
                place.box(b, (sx * (w / 2 - inset), sy * (d / 2 - inset), (h - t) / 2), (s, s, h - t), leg_mat,
                          skip=("bottom", "top"), name="table leg")
    elif leg_kind < 0.8 or desk:
        r = rng.uniform(0.015, 0.03)
        for sx in (-1, 1):
            for sy in (-1, 1):
                b.cylinder(place.p((sx * (w / 2 - inset), sy * (d / 2 - inset), (h - t) / 2)), UP, r, (h - t) / 2,
                           leg_mat, caps=(False, False), name="table leg")
    else:
        b.cylinder(place.p((0, 0, (h - t) / 2)), UP, rng.uniform(0.04, 0.08), (h - t) / 2, leg_mat,
                   caps=(False, False), name="table pedestal")
        b.cylinder(place.p((0, 0, 0.015)), UP, min(w, d) * 0.3, 0.015, leg_mat, caps=(True, False), name="table foot")
    if desk and rng.random() < 0.6:
        dw = min(0.45, w * 0.35)
        side = 1 if rng.random() < 0.5 else -1
        place.box(b, (side * (w / 2 - dw / 2 - 0.02), 0.02, (h - t) / 2), (dw, d - 0.08, h - t - 0.02), mat,
                  skip=("bottom", "back"), name="desk drawers")
        for k in range(3):
            fh = (h - t - 0.06) / 3
            place.box(b, (side * (w / 2 - dw / 2 - 0.02), -d / 2 + 0.04 - 0.009, 0.02 + fh / 2 + k * (fh + 0.005)),
                      (dw - 0.01, 0.018, fh), mat, skip=("back",), name="drawer front")
    return [Support(place.p((0, 0, h)), (w / 2, d / 2), place.yaw, max_height=0.6)]


def furniture_bed(b, rng, place: Place, dims, mats):
    w, length, _h = dims  # local y along the bed, head at +y (against the wall)
    frame_h = rng.uniform(0.2, 0.4)
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    place.box(b, (0, 0, frame_h / 2), (w, length, frame_h), mat, skip=("bottom", "back"), name="bed frame")
    mh = rng.uniform(0.12, 0.25)
    sheet = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
    place.box(b, (0, 0.01, frame_h + mh / 2), (w - 0.04, length - 0.04, mh), sheet, skip=("bottom", "back"),
              name="mattress")
    if rng.random() < 0.7:
        blanket = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
        bl = length * rng.uniform(0.5, 0.75)
        place.box(b, (0, -length / 2 + bl / 2 - 0.02, frame_h + mh / 2 + 0.02), (w + 0.02, bl + 0.02, mh + 0.05),
                  blanket, skip=("bottom",), name="blanket")
    hb_h = rng.uniform(0.5, 1.1)
    tilt = rotation_axis([1, 0, 0], -rng.uniform(0.0, 0.25)) if rng.random() < 0.5 else None
    place.box(b, (0, length / 2 - 0.04, frame_h + hb_h / 2), (w + 0.04, 0.06, frame_h + hb_h), mat, tilt=tilt,
              skip=("bottom", "back"), name="headboard")
    n_pillows = 1 if w < 1.2 else 2
    pil_mat = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
    for k in range(n_pillows):
        x = 0 if n_pillows == 1 else (k - 0.5) * w / 2
        b.ellipsoid(place.p((x, length / 2 - 0.3, frame_h + mh + 0.06)),
                    (min(0.3, w / (2 * n_pillows) - 0.03), 0.18, 0.07), place.R, pil_mat, name="pillow")
    return []


def furniture_sofa(b, rng, place: Place, dims, mats):
    w, d, _h = dims
    mat = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
    seat_h = rng.uniform(0.38, 0.48)
    arm_w = rng.uniform(0.1, 0.22)
    back_d = rng.uniform(0.15, 0.25)
    place.box(b, (0, 0, seat_h / 2), (w - 2 * arm_w, d, seat_h), mat, skip=("bottom", "back"), name="sofa seat")
    back_h = rng.uniform(0.35, 0.55)
    tilt = rotation_axis([1, 0, 0], -rng.uniform(0.05, 0.25))
    place.box(b, (0, d / 2 - back_d / 2, seat_h + back_h / 2 - 0.02), (w - 2 * arm_w, back_d, back_h), mat, tilt=tilt,
              skip=("bottom", "back"), name="sofa back")
    arm_h = seat_h + rng.uniform(0.12, 0.25)
    for s in (-1, 1):
        place.box(b, (s * (w / 2 - arm_w / 2), 0, arm_h / 2), (arm_w, d, arm_h), mat, skip=("bottom", "back"),
                  name="sofa arm")
    if rng.random() < 0.7:
        pil = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
        for s in (-1, 1):
            if rng.random() < 0.7:
                b.ellipsoid(place.p((s * (w / 2 - arm_w - 0.2), d / 2 - back_d - 0.08, seat_h + 0.18)),
                            (0.18, 0.07, 0.16), place.R @ rotation_axis([1, 0, 0], -0.2), pil, name="cushion")
    return []


def furniture_armchair(b, rng, place: Place, dims, mats):
    """Boxy frame with soft (ellipsoid) seat and back cushions."""
    w, d, _h = dims
    mat = mats["fabric"][int(rng.integers(len(mats["fabric"])))]
    base_h = rng.uniform(0.25, 0.35)
    arm_w = rng.uniform(0.1, 0.18)
    arm_h = base_h + rng.uniform(0.2, 0.3)
    place.box(b, (0, 0, base_h / 2), (w - 2 * arm_w, d, base_h), mat, skip=("bottom",), name="armchair base")
    for s in (-1, 1):
        place.box(b, (s * (w / 2 - arm_w / 2), 0, arm_h / 2), (arm_w, d, arm_h), mat, skip=("bottom",),
                  name="armchair arm")
    place.box(b, (0, d / 2 - 0.08, (base_h + arm_h + 0.3) / 2), (w - 2 * arm_w, 0.16, arm_h + 0.3 - base_h + 0.1),
              mat, skip=("bottom",), name="armchair back")
    cushion = mats["fabric"][int(rng.integers(len(mats["fabric"])))] if rng.random() < 0.5 else mat
    b.ellipsoid(place.p((0, -0.05, base_h + 0.05)), ((w - 2 * arm_w) / 2, d / 2 - 0.1, 0.09), place.R, cushion,
                name="seat cushion")
    b.ellipsoid(place.p((0, d / 2 - 0.22, base_h + 0.3)), ((w - 2 * arm_w) / 2 - 0.02, 0.08, 0.22),
                place.R @ rotation_axis([1, 0, 0], -0.15), cushion, name="back cushion")
    return []


def furniture_chair(b, rng, place: Place, dims, mats):
    w, d, _h = dims
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    seat_h = rng.uniform(0.42, 0.48)
    t = rng.uniform(0.03, 0.06)
    place.box(b, (0, 0, seat_h - t / 2), (w, d, t), mat, skip=(), name="chair seat")
    s = rng.uniform(0.025, 0.04)
    for sx in (-1, 1):
        for sy in (-1, 1):
            place.box(b, (sx * (w / 2 - s), sy * (d / 2 - s), (seat_h - t) / 2), (s, s, seat_h - t), mat,
                      skip=("top", "bottom"), name="chair leg")
    back_h = rng.uniform(0.3, 0.5)
    tilt = rotation_axis([1, 0, 0], -rng.uniform(0.05, 0.25))
    place.box(b, (0, d / 2 - 0.02, seat_h + back_h / 2), (w, 0.03, back_h), mat, tilt=tilt, skip=("bottom",),
              name="chair back")
    return []


def furniture_ramp(b, rng, place: Place, dims, mats):
    w, d, h = dims
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))] if rng.random() < 0.5 else mats["floor_alt"]
    b.wedge(place.o, d, w, h, place.yaw + np.pi / 2, mat, name="ramp")
    return []


def furniture_steps(b, rng, place: Place, dims, mats):
    w, d, h = dims
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))] if rng.random() < 0.5 else mats["floor_alt"]
    n = int(rng.integers(2, 4))
    for k in range(n):
        depth = d * (n - k) / n
        place.box(b, (0, d / 2 - depth / 2, (k + 0.5) * h / n), (w, depth, h / n), mat, skip=("bottom",),
                  name="step")
    return [Support(place.p((0, d / 2 - d / (2 * n), h)), (w / 2, d / (2 * n)), place.yaw, max_height=0.4)]


def furniture_boxes(b, rng, place: Place, dims, mats):
    w, d, h = dims
    z = 0.0
    n = int(rng.integers(1, 4))
    bw, bd = w, d
    for k in range(n):
        bh = h / n * rng.uniform(0.8, 1.2)
        mat = mats["cardboard"] if rng.random() < 0.6 else tx.random_object_material(rng)
        yaw = rng.uniform(-0.3, 0.3) if k else 0.0
        place.box(b, (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), z + bh / 2), (bw, bd, bh), mat,
                  tilt=rotation_z(yaw), skip=("bottom",), name="box")
        z += bh
        bw, bd = bw * rng.uniform(0.6, 0.95), bd * rng.uniform(0.6, 0.95)
    return []


def furniture_round(b, rng, place: Place, dims, mats, room: Room):
    """Curved things standing on the floor (labelled non-planar, except their flat caps)."""
    w, d, h = dims
    kind = rng.random()
    mat = tx.random_object_material(rng)
    if kind < 0.12:
        r = min(w, d) / 2
        b.ellipsoid(place.p((0, 0, r)), (r, r, r), np.eye(3), mat, name="ball")
    elif kind < 0.25:  # bean bag / pouf: a squashed ellipsoid
        r = rng.uniform(0.3, 0.45)
        rz = r * rng.uniform(0.5, 0.8)
        b.ellipsoid(place.p((0, 0, rz * 0.95)), (r, r * rng.uniform(0.8, 1.0), rz), place.R,
                    mats["fabric"][int(rng.integers(len(mats["fabric"])))], name="bean bag")
    elif kind < 0.45:
        r = min(w, d) / 2
        b.cylinder(place.p((0, 0, h / 2)), UP, r, h / 2, mat, caps=(rng.random() < 0.5, True), name="bin")
    elif kind < 0.6:
        top = room.ceiling_at(*place.o[:2])
        r = min(w, d) / 2
        b.cylinder(place.p((0, 0, top / 2)), UP, r, top / 2, mats["wall"] if rng.random() < 0.5 else mat,
                   caps=(False, False), name="column")
    elif kind < 0.8:
        b.cylinder(place.p((0, 0, 0.015)), UP, 0.15, 0.015, mats["metal"], caps=(True, False), name="lamp foot")
        pole = rng.uniform(1.2, 1.7)
        b.cylinder(place.p((0, 0, pole / 2)), UP, 0.012, pole / 2, mats["metal"], caps=(False, False),
                   name="lamp pole")
        shade = tx.Fabric(color=tx.random_color(rng, "wall"), color2=tx.random_color(rng, "wall"))
        b.cone(place.p((0, 0, pole - 0.05)), UP, rng.uniform(0.15, 0.25), rng.uniform(0.08, 0.14),
               rng.uniform(0.2, 0.3), shade, caps=(False, False), name="lamp shade")
    else:
        pot_h = rng.uniform(0.2, 0.45)
        b.cone(place.p((0, 0, 0)), UP, 0.12, rng.uniform(0.15, 0.22), pot_h, mat, caps=(False, True), name="pot")
        leaf = tx.Fabric(color=tx.hsv(rng.uniform(0.22, 0.38), rng.uniform(0.4, 0.8), rng.uniform(0.2, 0.5)),
                         color2=tx.hsv(rng.uniform(0.22, 0.38), rng.uniform(0.4, 0.8), rng.uniform(0.1, 0.4)),
                         weave_per_m=900, mottle=0.6)
        for _ in range(int(rng.integers(2, 5))):
            rr = rng.uniform(0.12, 0.25, 3)
            b.ellipsoid(place.p((rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), pot_h + rr[2] + rng.uniform(0, 0.3))),
                        rr, rotation_z(rng.uniform(0, np.pi)), leaf, name="foliage")
    return []


def furniture_leaning(b, rng, place: Place, dims, mats):
    """A board, mirror or framed picture leaning against the wall: a slanted box."""
    w, d, h = dims
    angle = rng.uniform(0.08, 0.3)
    mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    tilt = rotation_axis([1, 0, 0], -angle)
    t = 0.03
    faces = place.box(b, (0, d / 2 - np.sin(angle) * h / 2 - t, np.cos(angle) * h / 2), (w, t, h), mat, tilt=tilt,
                      skip=("bottom", "back"), name="leaning board")
    if rng.random() < 0.6:
        front = faces["front"]
        u0, v0, u1, v1 = front.uv_extent()
        m = 0.06 * min(u1 - u0, v1 - v0)
        front.add_decal(tx.Decal(u0 + m, v0 + m, u1 - m, v1 - m, picture=tx.Picture.random(rng)))
    return []


def furniture_tv(b, rng, place: Place, dims, mats):
    furniture_cabinet(b, rng, place, dims, mats)  # its top holds the TV, so no free support
    w, d, h = dims
    tv_w = min(w * rng.uniform(0.6, 0.95), 1.4)
    tv_h = tv_w * 0.58
    b.new_group()
    place.box(b, (0, 0.02, h + 0.02), (0.3, 0.2, 0.04), mats["metal"], skip=("bottom",), name="tv foot")
    place.box(b, (0, 0.03, h + 0.04 + 0.06), (0.06, 0.03, 0.12), mats["metal"], skip=("bottom", "top"),
              name="tv stand")
    faces = place.box(b, (0, 0.0, h + 0.1 + tv_h / 2), (tv_w, 0.04, tv_h), mats["dark"], skip=("bottom",), name="tv")
    u0, v0, u1, v1 = faces["front"].uv_extent()
    m = 0.015
    if rng.random() < 0.5:
        faces["front"].add_decal(tx.Decal(u0 + m, v0 + m, u1 - m, v1 - m, material=mats["screen"]))
    else:
        faces["front"].add_decal(tx.Decal(u0 + m, v0 + m, u1 - m, v1 - m, picture=tx.Picture.random(rng)))
    return []


def furniture_counter(b, rng, place: Place, dims, mats, room: Room):
    """Kitchen run: base units with a worktop and, often, wall units above."""
    w, d, h = dims
    n_units = max(1, int(round(w / rng.uniform(0.45, 0.8))))
    uw = w / n_units
    body = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
    plinth = rng.uniform(0.08, 0.12)
    place.box(b, (0, 0.05, plinth / 2), (w, d - 0.1, plinth), mats["dark"], skip=("bottom", "top", "back"),
              name="counter plinth")
    place.box(b, (0, 0, plinth + (h - plinth - 0.04) / 2), (w, d - 0.02, h - plinth - 0.04), body,
              skip=("bottom", "back", "top"), name="counter")
    for k in range(n_units):
        x = -w / 2 + uw * (k + 0.5)
        fh = h - plinth - 0.04 - 0.01
        place.box(b, (x, -(d - 0.02) / 2 - 0.009, plinth + fh / 2 + 0.003), (uw - 0.006, 0.018, fh), body,
                  skip=("back",), name="counter door")
        _handle(b, rng, place, (x + uw / 2 - 0.06, -(d - 0.02) / 2 - 0.04, plinth + fh - 0.08), mats, vertical=True)
    top_mat = mats["worktop"]
    place.box(b, (0, -0.01, h - 0.02), (w + 0.02, d + 0.02, 0.04), top_mat, skip=("back",), name="worktop")
    if rng.random() < 0.6 and room.height > 2.35:
        top = min(room.height - 0.05, 2.3)
        z0 = min(h + rng.uniform(0.5, 0.7), top - 0.3)
        ud = rng.uniform(0.3, 0.38)
        b.new_group()
        place.box(b, (0, d / 2 - ud / 2, (z0 + top) / 2), (w, ud, top - z0), body, skip=("back",), name="wall unit")
        for k in range(n_units):
            x = -w / 2 + uw * (k + 0.5)
            place.box(b, (x, d / 2 - ud - 0.009, (z0 + top) / 2), (uw - 0.006, 0.018, top - z0 - 0.01), body,
                      skip=("back",), name="wall unit door")
        b.end_group()
    return [Support(place.p((0, 0, h)), (w / 2, d / 2), place.yaw, max_height=0.4)]


# catalogue: name -> (weight, against wall?, dims sampler, builder)
def _catalogue():
    return {
        "cabinet": (3.0, True, lambda r: (r.uniform(0.4, 1.8), r.uniform(0.35, 0.6), r.uniform(0.45, 1.2)),
                    lambda b, r, p, dm, m, room: furniture_cabinet(b, r, p, dm, m)),
        "wardrobe": (1.0, True, lambda r: (r.uniform(0.8, 2.0), r.uniform(0.5, 0.65), r.uniform(1.8, 2.2)),
                     lambda b, r, p, dm, m, room: furniture_cabinet(b, r, p, dm, m, tall=True)),
        "bookshelf": (2.0, True, lambda r: (r.uniform(0.6, 1.6), r.uniform(0.25, 0.4), r.uniform(0.8, 2.1)),
                      lambda b, r, p, dm, m, room: furniture_bookshelf(b, r, p, dm, m)),
        "table": (2.0, False, lambda r: (r.uniform(0.6, 1.8), r.uniform(0.6, 1.0), r.uniform(0.7, 0.78)),
                  lambda b, r, p, dm, m, room: furniture_table(b, r, p, dm, m)),
        "desk": (1.5, True, lambda r: (r.uniform(1.0, 1.6), r.uniform(0.55, 0.8), r.uniform(0.72, 0.78)),
                 lambda b, r, p, dm, m, room: furniture_table(b, r, p, dm, m, desk=True)),
        "bed": (1.0, True, lambda r: (r.uniform(0.9, 1.8), r.uniform(1.9, 2.1), 1.0),
                lambda b, r, p, dm, m, room: furniture_bed(b, r, p, dm, m)),
        "sofa": (1.0, True, lambda r: (r.uniform(1.4, 2.4), r.uniform(0.8, 1.0), 0.9),
                 lambda b, r, p, dm, m, room: furniture_sofa(b, r, p, dm, m)),
        "armchair": (1.0, True, lambda r: (r.uniform(0.7, 0.95), r.uniform(0.7, 0.9), 0.9),
                     lambda b, r, p, dm, m, room: furniture_armchair(b, r, p, dm, m)),
        "chair": (1.5, False, lambda r: (r.uniform(0.4, 0.5), r.uniform(0.4, 0.5), 0.9),
                  lambda b, r, p, dm, m, room: furniture_chair(b, r, p, dm, m)),
        "ramp": (0.8, False, lambda r: (r.uniform(0.6, 1.2), r.uniform(0.8, 2.0), r.uniform(0.15, 0.5)),
                 lambda b, r, p, dm, m, room: furniture_ramp(b, r, p, dm, m)),
        "steps": (0.6, True, lambda r: (r.uniform(0.6, 1.5), r.uniform(0.5, 1.0), r.uniform(0.3, 0.6)),
                  lambda b, r, p, dm, m, room: furniture_steps(b, r, p, dm, m)),
        "boxes": (1.5, False, lambda r: (r.uniform(0.25, 0.7), r.uniform(0.25, 0.6), r.uniform(0.2, 0.9)),
                  lambda b, r, p, dm, m, room: furniture_boxes(b, r, p, dm, m)),
        "round": (3.5, False, lambda r: (r.uniform(0.2, 0.6),) * 2 + (r.uniform(0.3, 0.7),),
                  lambda b, r, p, dm, m, room: furniture_round(b, r, p, dm, m, room)),
        "leaning": (0.7, True, lambda r: (r.uniform(0.4, 1.2), 0.35, r.uniform(0.5, 1.5)),
                    lambda b, r, p, dm, m, room: furniture_leaning(b, r, p, dm, m)),
        "tv": (0.8, True, lambda r: (r.uniform(1.0, 1.8), r.uniform(0.35, 0.5), r.uniform(0.4, 0.6)),
               lambda b, r, p, dm, m, room: furniture_tv(b, r, p, dm, m)),
        "counter": (0.8, True, lambda r: (r.uniform(1.2, 3.0), r.uniform(0.55, 0.65), r.uniform(0.86, 0.92)),
                    lambda b, r, p, dm, m, room: furniture_counter(b, r, p, dm, m, room)),
    }


# ---------------------------------------------------------------------------------------------- small objects
def place_small_objects(b: SceneBuilder, rng, support: Support, mats) -> None:
    hx, hy = support.half
    n = int(rng.integers(1, 4))
    slots = np.linspace(-hx, hx, n + 1)
    R = rotation_z(support.yaw)
    for k in range(n):
        span = slots[k + 1] - slots[k]
        if span < 0.12:
            continue
        x = 0.5 * (slots[k] + slots[k + 1])
        y = rng.uniform(-hy * 0.4, hy * 0.4)
        base = support.center + R @ np.array([x, y, 0.0])
        b.new_group()
        _small_object(b, rng, base, support.yaw + rng.uniform(-0.4, 0.4), min(span * 0.8, 2 * hy * 0.8),
                      support.max_height, mats)
        b.end_group()


def _small_object(b, rng, base, yaw, size, max_h, mats):
    place = Place(base[0], base[1], yaw, base[2])
    kind = rng.random()
    if kind < 0.2 and size > 0.3 and max_h > 0.3:  # laptop with its lid open: a slanted plane
        w, d = min(size, rng.uniform(0.3, 0.38)), rng.uniform(0.21, 0.25)
        t = 0.018
        body = mats["metal"] if rng.random() < 0.5 else mats["dark"]
        place.box(b, (0, 0, t / 2), (w, d, t), body, skip=("bottom",), name="laptop")
        opening = rng.uniform(1.6, 2.2)  # angle between base and lid (rad); the lid leans back past vertical
        tilt = rotation_axis([1, 0, 0], -(opening - np.pi / 2))
        lid = place.box(b, np.array([0, d / 2, t]) + tilt @ np.array([0, 0.004, d / 2]), (w, 0.008, d),
                        body, tilt=tilt, skip=(), name="laptop lid")
        face = lid["front"]
        u0, v0, u1, v1 = face.uv_extent()
        face.add_decal(tx.Decal(u0 + 0.01, v0 + 0.015, u1 - 0.01, v1 - 0.01,
                                picture=tx.Picture.random(rng) if rng.random() < 0.6 else None,
                                material=mats["screen"]))
    elif kind < 0.4:  # books / boxes
        z = 0.0
        for _ in range(int(rng.integers(1, 4))):
            w, d, h = min(size, rng.uniform(0.12, 0.3)), rng.uniform(0.1, 0.25), rng.uniform(0.02, 0.08)
            if z + h > max_h:
                break
            mat = tx.Paint(color=tx.random_color(rng, "any"), blotch=0.02)
            place.box(b, (0, 0, z + h / 2), (w, d, h), mat, tilt=rotation_z(rng.uniform(-0.3, 0.3)),
                      skip=("bottom",), name="book")
            z += h
    elif kind < 0.55:  # mug, can, vase: cylinders
        r = rng.uniform(0.03, 0.08)
        h = min(rng.uniform(0.08, 0.3), max_h)
        b.cylinder(place.p((0, 0, h / 2)), UP, r, h / 2, tx.random_object_material(rng), caps=(True, False),
                   name="cylinder")
    elif kind < 0.65:  # bottle
        r = rng.uniform(0.03, 0.05)
        h = min(rng.uniform(0.15, 0.25), max_h - 0.08)
        if h > 0.05:
            mat = tx.random_object_material(rng)
            b.cylinder(place.p((0, 0, h / 2)), UP, r, h / 2, mat, caps=(False, False), name="bottle")
            b.cone(place.p((0, 0, h)), UP, r, 0.012, 0.08, mat, caps=(False, True), name="bottle neck")
    elif kind < 0.8:  # fruit / ball
        r = min(rng.uniform(0.03, 0.1), max_h / 2)
        b.ellipsoid(place.p((0, 0, r)), (r, r, r * rng.uniform(0.8, 1.0)), np.eye(3),
                    tx.random_object_material(rng), name="ball")
    elif kind < 0.9 and max_h > 0.45:  # desk lamp
        mat = tx.random_object_material(rng)
        b.cylinder(place.p((0, 0, 0.01)), UP, 0.07, 0.01, mat, caps=(True, False), name="lamp foot")
        b.cylinder(place.p((0, 0, 0.2)), UP, 0.01, 0.19, mat, caps=(False, False), name="lamp arm")
        b.cone(place.p((0, 0, 0.33)), UP, rng.uniform(0.08, 0.12), rng.uniform(0.03, 0.06), 0.12, mat,
               caps=(False, False), name="lamp shade")
    elif max_h > 0.35:  # monitor
        w = min(size, rng.uniform(0.4, 0.6))
        h = w * 0.6
        place.box(b, (0, 0.02, 0.01), (0.2, 0.15, 0.02), mats["dark"], skip=("bottom",), name="monitor foot")
        place.box(b, (0, 0.05, 0.09), (0.04, 0.02, 0.16), mats["dark"], skip=("bottom", "top"), name="monitor stand")
        faces = place.box(b, (0, 0.03, 0.08 + h / 2), (w, 0.025, h), mats["dark"], skip=("bottom",), name="monitor")
        u0, v0, u1, v1 = faces["front"].uv_extent()
        faces["front"].add_decal(tx.Decal(u0 + 0.01, v0 + 0.01, u1 - 0.01, v1 - 0.01,
                                          picture=tx.Picture.random(rng) if rng.random() < 0.7 else None,
                                          material=mats["screen"]))


# ---------------------------------------------------------------------------------------------- wall decor
def add_wall_decor(b: SceneBuilder, rng, room: Room, mats, wall_surfaces) -> None:
    """Posters (flush decals: same plane), framed pictures and wall shelves (their own planes), skirting."""
    for wall in room.walls:
        surf = wall_surfaces.get(id(wall))
        if wall.length < 0.8 or wall.max_item_height < 2.0:
            continue
        n3 = _n3(wall.normal)
        R = _wall_rotation(wall)
        for _ in range(int(rng.choice([0, 0, 1, 1, 2, 3]))):
            w = rng.uniform(0.25, 1.2)
            h = w * rng.uniform(0.5, 1.5)
            s = rng.uniform(0.05 + w / 2, max(0.06 + w / 2, wall.length - w / 2 - 0.05))
            zc = rng.uniform(1.1, 1.8)
            if zc + h / 2 > wall.height - 0.1 or any(o[0] - 0.05 < s + w / 2 and o[1] + 0.05 > s - w / 2
                                                     for o in wall.openings):
                continue
            if rng.random() < 0.5 and surf is not None:
                # poster: decal on the wall surface; (u, v) of the wall = (distance along it, height)
                su, sv = _wall_uv(surf, wall.point(s, zc))
                surf.add_decal(tx.Decal(su - w / 2, sv - h / 2, su + w / 2, sv + h / 2, picture=tx.Picture.random(rng)))
            else:
                b.new_group()
                depth = rng.uniform(0.015, 0.05)
                frame_mat = mats["trim"] if rng.random() < 0.5 else mats["dark"]
                faces = b.box(wall.point(s, zc) + n3 * depth / 2, (w, depth, h), R, frame_mat, skip=("back",),
                              name="picture")
                u0, v0, u1, v1 = faces["front"].uv_extent()
                m = rng.uniform(0.02, 0.08)
                faces["front"].add_decal(tx.Decal(u0 + m, v0 + m, u1 - m, v1 - m, picture=tx.Picture.random(rng)))
                b.end_group()
        if rng.random() < 0.2:  # a wall shelf board
            w = min(rng.uniform(0.5, 1.2), wall.length - 0.2)
            s = rng.uniform(0.1 + w / 2, wall.length - w / 2 - 0.1)
            zc = rng.uniform(1.2, 1.9)
            if not any(o[0] - 0.05 < s + w / 2 and o[1] + 0.05 > s - w / 2 for o in wall.openings):
                b.new_group()
                d = rng.uniform(0.15, 0.3)
                mat = mats["furniture"][int(rng.integers(len(mats["furniture"])))]
                b.box(wall.point(s, zc) + n3 * d / 2, (w, d, 0.025), R, mat, skip=("back",), name="wall shelf")
                b.end_group()
                place_small_objects(b, rng, Support(wall.point(s, zc + 0.0125) + n3 * d / 2, (w / 2, d / 2),
                                                    wall.facing_yaw(), max_height=0.3), mats)
    if rng.random() < 0.4:  # skirting boards
        mat = mats["trim"]
        h = rng.uniform(0.05, 0.12)
        t = rng.uniform(0.01, 0.02)
        for wall in room.walls:
            pieces = [(p[0], p[1]) for p in _wall_pieces(wall.length, 1.0, [o for o in wall.openings if o[2] <= 0])
                      if p[2] == 0.0 and p[3] == 1.0]
            for s0, s1 in pieces:
                if s1 - s0 < 0.1:
                    continue
                b.box(wall.point(0.5 * (s0 + s1), h / 2) + _n3(wall.normal) * t / 2, (s1 - s0, t, h),
                      _wall_rotation(wall), mat, skip=("back", "bottom", "left", "right"), name="skirting",
                      casts_shadow=False)


def _wall_uv(surf: Surface, point) -> tuple[float, float]:
    rel = np.asarray(point) - surf.origin
    return float(rel @ surf.axis_u), float(rel @ surf.axis_v)


# ---------------------------------------------------------------------------------------------- scene
def _materials(rng) -> dict:
    wall = tx.random_wall_material(rng)
    if rng.random() < 0.35:
        ceiling = wall if isinstance(wall, tx.Paint) else tx.Paint(color=tx.representative_color(wall), blotch=0.02)
    else:
        ceiling = tx.Paint(color=tx.hsv(0.1, rng.uniform(0, 0.08), rng.uniform(0.8, 0.97)), blotch=0.02)
    furniture = [tx.random_furniture_material(rng) for _ in range(int(rng.integers(2, 5)))]
    if rng.random() < 0.3:  # furniture painted like the walls: planes of one colour meeting at an edge
        furniture.append(tx.Paint(color=tx.jitter_color(rng, tx.representative_color(wall), 0.04)))
    fabric = [tx.Fabric(color=c, color2=tx.jitter_color(rng, c, 0.3), weave_per_m=rng.uniform(200, 800))
              for c in (tx.random_color(rng, "fabric") for _ in range(3))]
    fabric.append(tx.Stripes(colors=np.stack([tx.random_color(rng, "fabric"), tx.random_color(rng, "wall")]),
                             widths_m=rng.uniform(0.02, 0.1, 2)))
    outdoor = tx.Picture.random(rng)
    outdoor.background = np.stack([tx.hsv(rng.uniform(0.55, 0.62), rng.uniform(0.2, 0.6), rng.uniform(0.8, 1.0)),
                                   tx.hsv(rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.6), rng.uniform(0.3, 0.7))])
    window = tx.Material(color=np.array([0.9, 0.95, 1.0], np.float32))
    trim = tx.Paint(color=tx.random_color(rng, "neutral") if rng.random() < 0.5 else tx.hsv(0, 0, 0.92), blotch=0.01)
    return {
        "wall": wall,
        "ceiling": ceiling,
        "floor": tx.random_floor_material(rng),
        "floor_alt": tx.random_floor_material(rng),
        "furniture": furniture,
        "fabric": fabric,
        "door": furniture[0] if rng.random() < 0.4 else tx.Paint(color=tx.random_color(rng, "neutral"), blotch=0.01),
        "trim": trim,
        "metal": tx.Paint(color=tx.random_color(rng, "neutral"), specular=0.6, shininess=60, blotch=0.0),
        "dark": tx.Paint(color=tx.random_color(rng, "dark"), specular=0.3, shininess=40, blotch=0.0,
                         ir_dropout=0.3),
        "screen": tx.Screen(color=tx.hsv(rng.uniform(0.5, 0.7), 0.3, rng.uniform(0.04, 0.12)), specular=0.5,
                            shininess=80, ir_dropout=0.5),
        "paper": tx.Paint(color=tx.hsv(0.12, 0.1, 0.9)),
        "cardboard": tx.Paint(color=tx.hsv(rng.uniform(0.07, 0.1), rng.uniform(0.35, 0.55), rng.uniform(0.5, 0.75)),
                              blotch=0.05),
        "worktop": furniture[-1] if rng.random() < 0.5 else tx.Marble(color=tx.random_color(rng, "neutral"),
                                                                      vein=tx.random_color(rng, "neutral")),
        "window_picture": outdoor,
        "window_material": window,
    }


def build_scene(rng: np.random.Generator) -> tuple[Scene, Room, list]:
    """Sample a room with furniture and a light. Returns (scene, room, camera targets (k, 3))."""
    bank = tx.NoiseBank(rng)
    mats = _materials(rng)
    mats["window"] = mats["window_material"]
    b = SceneBuilder()
    room = build_room(b, rng, mats)
    # window panes show an outdoor picture
    for s in b.surfaces:
        if s.name == "window pane":
            u0, v0, u1, v1 = s.uv_extent()
            s.add_decal(tx.Decal(u0, v0, u1, v1, picture=mats["window_picture"]))
    wall_surfaces = {}
    for wall in room.walls:
        for s in b.surfaces:
            if s.name == "wall" and abs(np.dot(s.normal[:2], wall.normal) - 1) < 1e-9 \
                    and abs(s.normal @ wall.point(0) + s.offset) < 1e-9:
                wall_surfaces[id(wall)] = s
    targets = []
    catalogue = _catalogue()
    names = list(catalogue)
    weights = np.array([catalogue[k][0] for k in names])
    area = float(np.prod(room.outline.max(0) - room.outline.min(0)))
    n_items = int(rng.integers(4, 7 + int(area / 5)))
    supports: list[Support] = []
    for _ in range(n_items):
        name = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        _w, against_wall, dims_fn, build = catalogue[name]
        dims = dims_fn(rng)
        w, d, h = dims
        half = (w / 2, d / 2)
        placed = None
        for _try in range(12):
            if against_wall:
                walls = [wl for wl in room.walls if wl.usable and wl.max_item_height > h and wl.length > w + 0.1]
                if not walls:
                    break
                wall = walls[int(rng.integers(len(walls)))]
                s = rng.uniform(w / 2 + 0.02, wall.length - w / 2 - 0.02)
                yaw = wall.facing_yaw()
                c = wall.point(s)[:2] + wall.normal * (d / 2 + 0.01)
                if any(o[0] - 0.02 < s + w / 2 and o[1] + 0.02 > s - w / 2 and o[2] < h for o in wall.openings):
                    continue
            else:
                pts = room.occupancy.free_points(max(half) + 0.05)
                if len(pts) == 0:
                    break
                c = pts[int(rng.integers(len(pts)))] + rng.uniform(-0.02, 0.02, 2)
                yaw = rng.uniform(-np.pi, np.pi) if rng.random() < 0.5 else np.round(rng.uniform(-2, 2)) * np.pi / 2
            corners = np.array([[sx * half[0], sy * half[1]] for sx in (-1, 1) for sy in (-1, 1)])
            corners = corners @ rotation_z(yaw)[:2, :2].T + c
            if min(room.ceiling_at(*p) for p in corners) < h + 0.1:  # attic slopes
                continue
            if room.occupancy.fits(c, half, yaw):
                placed = (c, yaw)
                break
        if placed is None:
            continue
        c, yaw = placed
        room.occupancy.block(c, half, yaw)
        b.new_group()
        supports += build(b, rng, Place(c[0], c[1], yaw), dims, mats, room) or []
        b.end_group()
        targets.append(np.array([c[0], c[1], h * 0.6]))
        if name == "table" and rng.random() < 0.6:  # chairs around tables
            for side in (-1, 1):
                if rng.random() < 0.6:
                    off = rotation_z(yaw)[:2, :2] @ np.array([0.0, side * (d / 2 + 0.25)])
                    cc = c + off
                    if room.occupancy.fits(cc, (0.23, 0.23), yaw):
                        room.occupancy.block(cc, (0.23, 0.23), yaw)
                        b.new_group()
                        furniture_chair(b, rng, Place(cc[0], cc[1], yaw + (np.pi if side > 0 else 0.0)),
                                        (0.45, 0.45, 0.9), mats)
                        b.end_group()
    for sup in supports:
        headroom = room.ceiling_at(*sup.center[:2]) - sup.center[2] - 0.1
        sup.max_height = min(sup.max_height, headroom)
        if sup.max_height > 0.05 and rng.random() < 0.9:
            place_small_objects(b, rng, sup, mats)
            targets.append(sup.center + np.array([0, 0, 0.1]))
    # clutter on the floor: balls, bins, boxes, shoes
    for _ in range(int(rng.integers(0, 4))):
        pts = room.occupancy.free_points(0.15)
        if len(pts) == 0:
            break
        c = pts[int(rng.integers(len(pts)))]
        room.occupancy.block(c, (0.12, 0.12), 0.0)
        b.new_group()
        _small_object(b, rng, np.array([c[0], c[1], 0.0]), rng.uniform(-np.pi, np.pi), 0.3, 0.5, mats)
        b.end_group()
    add_wall_decor(b, rng, room, mats, wall_surfaces)
    # rug: a flush decal on the floor (same plane as the floor)
    if rng.random() < 0.35:
        pts = room.occupancy.free_points(0.3)
        if len(pts):
            c = pts[int(rng.integers(len(pts)))]
            su, sv = _wall_uv(room.floor_surface, [c[0], c[1], 0.0])
            rw, rd = rng.uniform(0.6, 2.0), rng.uniform(0.5, 1.5)
            rug = tx.random_floor_material(rng) if rng.random() < 0.5 else tx.Tiles(
                colors=np.stack([tx.random_color(rng, "fabric"), tx.random_color(rng, "fabric")]),
                tile_u_m=rng.uniform(0.05, 0.3), tile_v_m=rng.uniform(0.05, 0.3), grout_m=0.0,
                pattern="checker")
            room.floor_surface.add_decal(tx.Decal(su - rw / 2, sv - rd / 2, su + rw / 2, sv + rd / 2, material=rug))

    light = _sample_light(rng, room)
    # visible lamp: a small emissive bulb/shade at the light (casts no shadow, or it would hide the light)
    lamp_mat = tx.Material(color=np.clip(light.color / light.color.max(), 0, 1).astype(np.float32), emissive=True)
    b.ellipsoid(light.position + [0, 0, 0.06], (0.09, 0.09, 0.06), np.eye(3), lamp_mat, name="lamp",
                casts_shadow=False)
    top = room.ceiling_at(*light.position[:2])
    if top - light.position[2] > 0.15:
        cord = top - light.position[2] - 0.1
        b.cylinder(light.position + [0, 0, 0.1 + cord / 2], UP, 0.006, cord / 2, mats["dark"], caps=(False, False),
                   name="lamp cord", casts_shadow=False)
    scene = Scene(surfaces=b.surfaces, quadrics=b.quadrics, light=light, bank=bank, n_shadow_groups=b.n_groups,
                  room_polygon=room.outline, info={"room": room.kind})
    return scene, room, targets


def _color_temperature(rng) -> np.ndarray:
    """Rough white balance of indoor lights (warm 2700 K to cool 6500 K)."""
    t = rng.uniform(0, 1)
    warm = np.array([1.0, 0.78, 0.55])
    cool = np.array([0.85, 0.92, 1.0])
    return warm * (1 - t) + cool * t


def _sample_light(rng, room: Room) -> Light:
    free = room.occupancy.free_points(0.3)
    if len(free) == 0:
        free = room.occupancy.free_points(0.0)
    xy = free[int(rng.integers(len(free)))]
    top = room.ceiling_at(*xy)
    z = top - rng.uniform(0.2, 0.7)
    return Light(
        position=np.array([xy[0], xy[1], max(z, 1.9)]),
        color=_color_temperature(rng),
        power=rng.uniform(1.5, 3.0),
        falloff_m=rng.uniform(2.0, 5.0),
        radius_m=rng.uniform(0.0, 0.12),
        ambient=rng.uniform(0.06, 0.3),
        ambient_color=_color_temperature(rng) * 0.5 + 0.5,
        fill=rng.uniform(0.0, 0.35),
        fill_direction=np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1.0, -0.2)]),
        fill_color=np.array([0.85, 0.92, 1.0]) * rng.uniform(0.8, 1.1),
    )


# ---------------------------------------------------------------------------------------------- camera
def sample_camera_pose(rng: np.random.Generator, room: Room, targets: list) -> tuple[np.ndarray, np.ndarray]:
    """A hand-held (1.1–1.8 m) or robot (0.5–1.1 m) camera standing in free space, looking at furniture or a
    wall with a pitch of -35°..+17° and a roll of a few degrees (sometimes up to ±26°).
    Returns (position (3,), world-from-camera rotation (3, 3))."""
    from .scene import look_rotation

    free = room.occupancy.free_points(0.35)
    if len(free) == 0:
        free = room.occupancy.free_points(0.1)
    if len(free) == 0:
        free = room.outline.mean(0, keepdims=True)
    xy = free[int(rng.integers(len(free)))] + rng.uniform(-0.02, 0.02, 2)
    height = rng.uniform(1.1, 1.8) if rng.random() < 0.6 else rng.uniform(0.5, 1.1)
    height = min(height, room.ceiling_at(*xy) - 0.25)
    pos = np.array([xy[0], xy[1], height])
    target = None
    for _ in range(6):
        if targets and rng.random() < 0.7:
            cand = np.asarray(targets[int(rng.integers(len(targets)))], np.float64)
        else:
            wall = room.walls[int(rng.integers(len(room.walls)))]
            cand = wall.point(rng.uniform(0, wall.length), rng.uniform(0.2, min(2.0, wall.height)))
        if np.linalg.norm(cand[:2] - pos[:2]) > 0.8:
            target = cand
            break
    if target is None:
        ang = rng.uniform(-np.pi, np.pi)
        target = pos + np.array([np.cos(ang), np.sin(ang), -0.3])
    delta = target - pos
    yaw = np.arctan2(delta[1], delta[0]) + rng.normal(0.0, 0.15)
    pitch = np.arctan2(delta[2], np.linalg.norm(delta[:2])) + rng.normal(0.0, 0.08)
    pitch = float(np.clip(pitch, -0.6, 0.3))
    roll = rng.normal(0.0, 0.05) if rng.random() < 0.85 else rng.uniform(-0.45, 0.45)
    forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    return pos, look_rotation(forward, roll)
