"""Furniture made of planar faces (cabinets, shelves, tables, beds, sofas, counters...) and curved things standing
on the floor, each built in a local floor frame (``Place``); ``furniture_catalogue`` lists them with their sampling
weights and size ranges. Builders return the ``Support`` rectangles small objects may stand on."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import textures as tx
from ..scene import UP, SceneBuilder, rotation_axis, rotation_z
from .room import Room, one_of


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
    body = one_of(rng, mats["furniture"])
    front = body if rng.random() < 0.5 else one_of(rng, mats["furniture"])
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
    mat = one_of(rng, mats["furniture"])
    t = rng.uniform(0.015, 0.03)
    for side in (-1, 1):
        place.box(b, (side * (w / 2 - t / 2), 0, h / 2), (t, d, h), mat, skip=("bottom", "back"), name="shelf side")
    place.box(b, (0, 0, h - t / 2), (w - 2 * t, d, t), mat, skip=("back", "left", "right"), name="shelf top")
    back_mat = mat if rng.random() < 0.6 else one_of(rng, mats["furniture"])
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
    return supports[-1:] if rng.random() < 0.5 else [one_of(rng, supports)]


def furniture_table(b, rng, place: Place, dims, mats, desk=False):
    w, d, h = dims
    mat = one_of(rng, mats["furniture"])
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
    mat = one_of(rng, mats["furniture"])
    place.box(b, (0, 0, frame_h / 2), (w, length, frame_h), mat, skip=("bottom", "back"), name="bed frame")
    mh = rng.uniform(0.12, 0.25)
    sheet = one_of(rng, mats["fabric"])
    place.box(b, (0, 0.01, frame_h + mh / 2), (w - 0.04, length - 0.04, mh), sheet, skip=("bottom", "back"),
              name="mattress")
    if rng.random() < 0.7:
        blanket = one_of(rng, mats["fabric"])
        bl = length * rng.uniform(0.5, 0.75)
        place.box(b, (0, -length / 2 + bl / 2 - 0.02, frame_h + mh / 2 + 0.02), (w + 0.02, bl + 0.02, mh + 0.05),
                  blanket, skip=("bottom",), name="blanket")
    hb_h = rng.uniform(0.5, 1.1)
    tilt = rotation_axis([1, 0, 0], -rng.uniform(0.0, 0.25)) if rng.random() < 0.5 else None
    place.box(b, (0, length / 2 - 0.04, frame_h + hb_h / 2), (w + 0.04, 0.06, frame_h + hb_h), mat, tilt=tilt,
              skip=("bottom", "back"), name="headboard")
    n_pillows = 1 if w < 1.2 else 2
    pil_mat = one_of(rng, mats["fabric"])
    for k in range(n_pillows):
        x = 0 if n_pillows == 1 else (k - 0.5) * w / 2
        b.ellipsoid(place.p((x, length / 2 - 0.3, frame_h + mh + 0.06)),
                    (min(0.3, w / (2 * n_pillows) - 0.03), 0.18, 0.07), place.R, pil_mat, name="pillow")
    return []


def furniture_sofa(b, rng, place: Place, dims, mats):
    w, d, _h = dims
    mat = one_of(rng, mats["fabric"])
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
        pil = one_of(rng, mats["fabric"])
        for s in (-1, 1):
            if rng.random() < 0.7:
                b.ellipsoid(place.p((s * (w / 2 - arm_w - 0.2), d / 2 - back_d - 0.08, seat_h + 0.18)),
                            (0.18, 0.07, 0.16), place.R @ rotation_axis([1, 0, 0], -0.2), pil, name="cushion")
    return []


def furniture_armchair(b, rng, place: Place, dims, mats):
    """Boxy frame with soft (ellipsoid) seat and back cushions."""
    w, d, _h = dims
    mat = one_of(rng, mats["fabric"])
    base_h = rng.uniform(0.25, 0.35)
    arm_w = rng.uniform(0.1, 0.18)
    arm_h = base_h + rng.uniform(0.2, 0.3)
    place.box(b, (0, 0, base_h / 2), (w - 2 * arm_w, d, base_h), mat, skip=("bottom",), name="armchair base")
    for s in (-1, 1):
        place.box(b, (s * (w / 2 - arm_w / 2), 0, arm_h / 2), (arm_w, d, arm_h), mat, skip=("bottom",),
                  name="armchair arm")
    place.box(b, (0, d / 2 - 0.08, (base_h + arm_h + 0.3) / 2), (w - 2 * arm_w, 0.16, arm_h + 0.3 - base_h + 0.1),
              mat, skip=("bottom",), name="armchair back")
    cushion = one_of(rng, mats["fabric"]) if rng.random() < 0.5 else mat
    b.ellipsoid(place.p((0, -0.05, base_h + 0.05)), ((w - 2 * arm_w) / 2, d / 2 - 0.1, 0.09), place.R, cushion,
                name="seat cushion")
    b.ellipsoid(place.p((0, d / 2 - 0.22, base_h + 0.3)), ((w - 2 * arm_w) / 2 - 0.02, 0.08, 0.22),
                place.R @ rotation_axis([1, 0, 0], -0.15), cushion, name="back cushion")
    return []


def furniture_chair(b, rng, place: Place, dims, mats):
    w, d, _h = dims
    mat = one_of(rng, mats["furniture"])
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
    mat = one_of(rng, mats["furniture"]) if rng.random() < 0.5 else mats["floor_alt"]
    b.wedge(place.o, d, w, h, place.yaw + np.pi / 2, mat, name="ramp")
    return []


def furniture_steps(b, rng, place: Place, dims, mats):
    w, d, h = dims
    mat = one_of(rng, mats["furniture"]) if rng.random() < 0.5 else mats["floor_alt"]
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
                    one_of(rng, mats["fabric"]), name="bean bag")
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
    mat = one_of(rng, mats["furniture"])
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
    body = one_of(rng, mats["furniture"])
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
def furniture_catalogue():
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
