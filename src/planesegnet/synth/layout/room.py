"""The room's floor plan: an occupancy grid of the floor, its walls (with their openings) and the room, plus the
geometry helpers the other stages share (wall pieces around openings, attic slopes, floor rectangles)."""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..scene import Surface, rotation_z


CELL_M = 0.05  # occupancy grid resolution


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


def wall_pieces(length: float, height: float, openings) -> list:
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


def one_of(rng: np.random.Generator, items):
    """One element of ``items``, uniformly (one ``rng.integers`` draw, so a scene stays a function of its seed)."""
    return items[int(rng.integers(len(items)))]


def in_3d(n2) -> np.ndarray:
    return np.array([n2[0], n2[1], 0.0])


def rect3(r, z) -> np.ndarray:
    x0, y0, x1, y1 = r
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)


def outline_rects(outline: np.ndarray) -> list:
    """Decompose a rectangle or an L outline (axis-aligned) into convex rectangles (x0, y0, x1, y1)."""
    if len(outline) == 4:
        (x0, y0), (x1, y1) = outline.min(0), outline.max(0)
        return [(x0, y0, x1, y1)]
    # L: [[0,0],[W,0],[W,D-c],[W-a,D-c],[W-a,D],[0,D]]
    W, Dc = outline[2]
    Wa, D = outline[4]
    return [(0.0, 0.0, W, Dc), (0.0, Dc, Wa, D)]


def under_slope(room: Room, wall: Wall) -> bool:
    """Knee wall: runs along the low edge of a roof slope."""
    lo, hi = room.outline.min(0), room.outline.max(0)
    for axis, side, _knee, _run in room.slopes:
        edge = lo[axis] if side == 0 else hi[axis]
        if abs(wall.p0[axis] - edge) < 1e-9 and abs(wall.p1[axis] - edge) < 1e-9:
            return True
    return False


def knee_height(room: Room, wall: Wall) -> float:
    lo, hi = room.outline.min(0), room.outline.max(0)
    for axis, side, knee, _run in room.slopes:
        edge = lo[axis] if side == 0 else hi[axis]
        if abs(wall.p0[axis] - edge) < 1e-9:
            return knee
    return room.height


def gable_profile(room: Room, wall: Wall):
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


def wall_rotation(wall: Wall) -> np.ndarray:
    """Rotation with local x along the wall, local -y into the room."""
    return rotation_z(wall.facing_yaw())
