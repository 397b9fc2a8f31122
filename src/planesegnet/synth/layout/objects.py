"""Small things: objects on tables and shelves (laptops, books, mugs, lamps, monitors), and wall decor (posters,
framed pictures, wall shelves, skirting boards)."""
from __future__ import annotations

import numpy as np

from .. import textures as tx
from ..scene import UP, SceneBuilder, Surface, rotation_axis, rotation_z
from .furniture import Place, Support
from .room import Room, in_3d, one_of, wall_pieces, wall_rotation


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
        small_object(b, rng, base, support.yaw + rng.uniform(-0.4, 0.4), min(span * 0.8, 2 * hy * 0.8),
                      support.max_height, mats)
        b.end_group()


def small_object(b, rng, base, yaw, size, max_h, mats):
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


def add_wall_decor(b: SceneBuilder, rng, room: Room, mats, wall_surfaces) -> None:
    """Posters (flush decals: same plane), framed pictures and wall shelves (their own planes), skirting."""
    for wall in room.walls:
        surf = wall_surfaces.get(id(wall))
        if wall.length < 0.8 or wall.max_item_height < 2.0:
            continue
        n3 = in_3d(wall.normal)
        R = wall_rotation(wall)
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
                su, sv = surface_uv(surf, wall.point(s, zc))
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
                mat = one_of(rng, mats["furniture"])
                b.box(wall.point(s, zc) + n3 * d / 2, (w, d, 0.025), R, mat, skip=("back",), name="wall shelf")
                b.end_group()
                place_small_objects(b, rng, Support(wall.point(s, zc + 0.0125) + n3 * d / 2, (w / 2, d / 2),
                                                    wall.facing_yaw(), max_height=0.3), mats)
    if rng.random() < 0.4:  # skirting boards
        mat = mats["trim"]
        h = rng.uniform(0.05, 0.12)
        t = rng.uniform(0.01, 0.02)
        for wall in room.walls:
            pieces = [(p[0], p[1]) for p in wall_pieces(wall.length, 1.0, [o for o in wall.openings if o[2] <= 0])
                      if p[2] == 0.0 and p[3] == 1.0]
            for s0, s1 in pieces:
                if s1 - s0 < 0.1:
                    continue
                b.box(wall.point(0.5 * (s0 + s1), h / 2) + in_3d(wall.normal) * t / 2, (s1 - s0, t, h),
                      wall_rotation(wall), mat, skip=("back", "bottom", "left", "right"), name="skirting",
                      casts_shadow=False)


def surface_uv(surf: Surface, point) -> tuple[float, float]:
    rel = np.asarray(point) - surf.origin
    return float(rel @ surf.axis_u), float(rel @ surf.axis_v)
