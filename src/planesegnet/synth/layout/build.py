"""A whole scene: materials, the room's shell, furniture placed on the free floor, small objects on their supports,
floor clutter, wall decor, a rug and the light."""
from __future__ import annotations

import numpy as np

from .. import textures as tx
from ..scene import UP, Light, Scene, SceneBuilder, rotation_z
from .furniture import Place, Support, furniture_catalogue, furniture_chair
from .objects import add_wall_decor, place_small_objects, small_object, surface_uv
from .room import Room, one_of
from .shell import build_room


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
    catalogue = furniture_catalogue()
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
                wall = one_of(rng, walls)
                s = rng.uniform(w / 2 + 0.02, wall.length - w / 2 - 0.02)
                yaw = wall.facing_yaw()
                c = wall.point(s)[:2] + wall.normal * (d / 2 + 0.01)
                if any(o[0] - 0.02 < s + w / 2 and o[1] + 0.02 > s - w / 2 and o[2] < h for o in wall.openings):
                    continue
            else:
                pts = room.occupancy.free_points(max(half) + 0.05)
                if len(pts) == 0:
                    break
                c = one_of(rng, pts) + rng.uniform(-0.02, 0.02, 2)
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
        c = one_of(rng, pts)
        room.occupancy.block(c, (0.12, 0.12), 0.0)
        b.new_group()
        small_object(b, rng, np.array([c[0], c[1], 0.0]), rng.uniform(-np.pi, np.pi), 0.3, 0.5, mats)
        b.end_group()
    add_wall_decor(b, rng, room, mats, wall_surfaces)
    # rug: a flush decal on the floor (same plane as the floor)
    if rng.random() < 0.35:
        pts = room.occupancy.free_points(0.3)
        if len(pts):
            c = one_of(rng, pts)
            su, sv = surface_uv(room.floor_surface, [c[0], c[1], 0.0])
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
    xy = one_of(rng, free)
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
