"""The room's shell: walls around their openings, the recesses of doors, windows, alcoves and niches (with door
panels, glazing bars, sills, architraves and curtains), the floor and the ceiling or attic slopes."""
from __future__ import annotations

import numpy as np

from ..scene import UP, SceneBuilder
from .room import (Occupancy, Room, Wall, gable_profile, in_3d, knee_height, one_of, outline_rects, rect3,
                   under_slope, wall_pieces, wall_rotation)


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
    full_walls = [w for w in room.walls if not under_slope(room, w) and gable_profile(room, w) is None]
    n_doors = int(rng.choice([0, 1, 1, 2]))
    n_windows = int(rng.choice([0, 1, 1, 2, 3]))
    n_alcoves = int(rng.integers(1, 3)) if kind == "alcove" else int(rng.random() < 0.1)
    n_niches = int(rng.random() < 0.25)
    plan = ["door"] * n_doors + ["window"] * n_windows + ["alcove"] * n_alcoves + ["niche"] * n_niches
    for what in plan if full_walls else []:
        for _try in range(8):
            wall = one_of(rng, full_walls)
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
        if under_slope(room, wall):
            side_h = knee_height(room, wall)
            wall.usable = True
            wall.max_item_height = side_h - 0.05
            pts = [wall.point(0, 0), wall.point(wall.length, 0), wall.point(wall.length, side_h), wall.point(0, side_h)]
            b.polygon(np.array(pts), wall_mat, outward=in_3d(wall.normal), name="wall", casts_shadow=False)
            continue
        gable = gable_profile(room, wall)
        if gable is not None:
            b.polygon(gable, wall_mat, outward=in_3d(wall.normal), name="wall", casts_shadow=False)
            continue
        pieces = wall_pieces(wall.length, H, wall.openings)
        polys = [np.array([wall.point(s0, z0), wall.point(s1, z0), wall.point(s1, z1), wall.point(s0, z1)])
                 for s0, s1, z0, z1 in pieces]
        b.polygons(polys, wall_mat, outward=in_3d(wall.normal), name="wall")
        for opening in wall.openings:
            build_opening(b, rng, room, wall, opening, mats)

    # --- floor, ceiling (and attic slopes)
    floor_polys = outline_rects(outline) + room.floor_extra
    floor = b.polygons([rect3(r, 0.0) for r in floor_polys if not isinstance(r, np.ndarray)]
                       + [r for r in floor_polys if isinstance(r, np.ndarray)],
                       mats["floor"], outward=UP, name="floor", u_hint=[1, 0, 0] if rng.random() < 0.5 else [0, 1, 0])
    room.floor_surface = floor
    ceil_rects = outline_rects(outline)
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
    ceil_polys = [rect3(r, H) for r in ceil_rects] + room.ceiling_extra
    b.polygons(ceil_polys, mats["ceiling"], outward=-UP, name="ceiling")
    return room


def build_opening(b: SceneBuilder, rng, room: Room, wall: Wall, opening, mats) -> None:
    """Door, window, alcove or niche: the recess behind the wall opening, each face its own plane."""
    s0, s1, z0, z1, kind = opening
    t, n = in_3d(wall.tangent), in_3d(wall.normal)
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
                    b.box(center, (pw, 0.012, ph), wall_rotation(wall), door_mat, skip=("bottom", "back"),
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
            R = wall_rotation(wall)
            b.box(wall.point(mid, 0.5 * (z0 + z1)) + back + n * 0.02, (0.04, 0.04, z1 - z0), R, mats["trim"],
                  skip=("bottom", "back", "top"), name="window bar", casts_shadow=False)
            b.end_group()
        if rng.random() < 0.5:
            b.new_group()
            b.box(wall.point(0.5 * (s0 + s1), z0 - 0.02) + n * 0.04, (s1 - s0 + 0.1, 0.08, 0.04),
                  wall_rotation(wall), mats["trim"], skip=("back",), name="window sill")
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
    n3 = in_3d(wall.normal)
    off = rng.uniform(0.06, 0.12)
    mat = one_of(rng, mats["fabric"])
    width = rng.uniform(0.25, 0.6)
    b.new_group()
    rod_len = (s1 - s0) + 2 * width + 0.1
    b.cylinder(wall.point(0.5 * (s0 + s1), top + 0.02) + n3 * off, in_3d(wall.tangent), 0.012, rod_len / 2,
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


def _trim(b: SceneBuilder, rng, wall: Wall, s0, s1, z0, z1, mat) -> None:
    """Architrave: three thin boxes framing an opening, standing proud of the wall."""
    b.new_group()
    R = wall_rotation(wall)
    w, d = rng.uniform(0.04, 0.09), rng.uniform(0.01, 0.025)
    n = in_3d(wall.normal)
    for s in (s0 - w / 2, s1 + w / 2):
        b.box(wall.point(s, 0.5 * (z0 + z1 + w)) + n * d / 2, (w, d, z1 - z0 + w), R, mat, skip=("back",),
              name="trim", casts_shadow=False)
    b.box(wall.point(0.5 * (s0 + s1), z1 + w / 2) + n * d / 2, (s1 - s0, d, w), R, mat,
          skip=("back", "left", "right"), name="trim", casts_shadow=False)
    if z0 > 0:
        b.box(wall.point(0.5 * (s0 + s1), z0 - w / 2) + n * d / 2, (s1 - s0 + 2 * w, d, w), R, mat,
              skip=("back",), name="trim", casts_shadow=False)
    b.end_group()
