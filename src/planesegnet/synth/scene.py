"""Scene description for the synthetic generator: planar surfaces, curved solids, light and camera.

World frame: metres, z up, the floor at z = 0. Camera frame: OpenCV (x right, y down, z forward).

A :class:`Surface` is one *plane instance candidate*: a plane n·X + offset = 0 with a union of convex
polygons on it (an L-shaped floor is two rectangles of one surface; a wall around a door opening is
three). Separate faces that happen to be coplanar (two drawer fronts, two cabinet tops) are separate
surfaces, and so separate instances. A :class:`Quadric` (ellipsoid, cylinder, cone frustum) is non-planar
and labelled 0; the planar caps of cylinders and cones are surfaces of their own.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .textures import Decal, Material, NoiseBank

UP = np.array([0.0, 0.0, 1.0])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rotation_z(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_axis(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues rotation about a unit axis."""
    k = _unit(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * kx + (1 - np.cos(angle_rad)) * (kx @ kx)


@dataclass(eq=False)
class Surface:
    """A planar instance candidate.

    normal (3,) unit and offset: the plane normal·X + offset = 0 (world). For ``one_sided`` surfaces
    (faces of closed solids, room walls) the normal points to the side they are seen from and the
    renderer culls them from behind. origin, axis_u, axis_v (3,): the in-plane texture frame,
    axis_u × axis_v = normal. polygons: list of (m, 2) convex polygons in (u, v), counter-clockwise.
    shadow_group: index of the occluder group that casts shadows (-1: casts none, e.g. the room shell).
    """

    normal: np.ndarray
    offset: float
    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    polygons: list
    material: Material
    decals: list = field(default_factory=list)
    one_sided: bool = True
    shadow_group: int = -1
    name: str = ""
    _world: list | None = field(default=None, repr=False)  # cached world_polygons()

    @classmethod
    def from_polygons(cls, polygons_w, material: Material, *, outward=None, one_sided: bool = True,
                      shadow_group: int = -1, name: str = "", u_hint=None) -> "Surface":
        """Build from coplanar convex 3-D polygons (list of (m, 3)); ``outward`` (3,) picks the visible side.

        The texture frame has v pointing up on walls and u along ``u_hint`` (or the first edge) on
        horizontal or slanted planes.
        """
        polys = [np.asarray(p, dtype=np.float64) for p in polygons_w]
        first = polys[0]
        # Newell's method: robust normal of a planar polygon, oriented by the vertex order
        a, b = first, np.concatenate([first[1:], first[:1]])
        normal = _unit([np.sum((a[:, 1] - b[:, 1]) * (a[:, 2] + b[:, 2])),
                        np.sum((a[:, 2] - b[:, 2]) * (a[:, 0] + b[:, 0])),
                        np.sum((a[:, 0] - b[:, 0]) * (a[:, 1] + b[:, 1]))])
        if outward is not None and np.dot(normal, outward) < 0:
            normal = -normal
        origin = first[0].copy()
        offset = -float(np.dot(normal, origin))
        if abs(normal[2]) < 0.9:
            axis_v = _unit(UP - normal[2] * normal)
            axis_u = _cross(axis_v, normal)
        else:
            hint = first[1] - first[0] if u_hint is None else np.asarray(u_hint, np.float64)
            axis_u = _unit(hint - np.dot(hint, normal) * normal)
            axis_v = _cross(normal, axis_u)
        uv_polys = []
        for p in polys:
            dist = np.abs(p @ normal + offset).max()
            if dist > 1e-6:
                raise ValueError(f"surface {name!r}: polygons are not coplanar ({dist:.2e} m)")
            rel = p - origin
            uv = np.stack([rel @ axis_u, rel @ axis_v], axis=1)
            x, y = uv[:, 0], uv[:, 1]
            if np.dot(x[:-1], y[1:]) + x[-1] * y[0] - np.dot(x[1:], y[:-1]) - x[0] * y[-1] < 0:
                uv = uv[::-1]  # counter-clockwise in (u, v)
            uv_polys.append(uv)
        return cls(normal=normal, offset=offset, origin=origin, axis_u=axis_u, axis_v=axis_v, polygons=uv_polys,
                   material=material, one_sided=one_sided, shadow_group=shadow_group, name=name)

    def world_polygons(self) -> list:
        """list of (m, 3) world vertices."""
        if self._world is None:
            frame = np.stack([self.axis_u, self.axis_v])
            self._world = [self.origin + uv @ frame for uv in self.polygons]
        return self._world

    def uv_extent(self) -> tuple[float, float, float, float]:
        allp = np.concatenate(self.polygons)
        return float(allp[:, 0].min()), float(allp[:, 1].min()), float(allp[:, 0].max()), float(allp[:, 1].max())

    def add_decal(self, decal: Decal) -> None:
        self.decals.append(decal)


@dataclass(eq=False)
class Quadric:
    """A curved (non-planar) solid.

    kind: "ellipsoid" (radii (3,) along the local axes), "cylinder" (radius, half_length, axis = local z,
    centred at ``center``) or "cone" (frustum from radius r0 at ``center`` to r1 at ``center + length·z``).
    rotation (3, 3): columns are the local axes in the world.
    """

    kind: str
    center: np.ndarray
    rotation: np.ndarray
    material: Material
    radii: np.ndarray = field(default_factory=lambda: np.ones(3))
    radius: float = 0.1
    half_length: float = 0.1
    r0: float = 0.1
    r1: float = 0.05
    length: float = 0.2
    shadow_group: int = -1
    name: str = ""

    def bounding_corners(self) -> np.ndarray:
        """(8, 3) world corners of an oriented box enclosing the solid."""
        if self.kind == "ellipsoid":
            lo, hi = -self.radii, self.radii
        elif self.kind == "cylinder":
            lo = np.array([-self.radius, -self.radius, -self.half_length])
            hi = -lo
        else:
            r = max(self.r0, self.r1)
            lo, hi = np.array([-r, -r, 0.0]), np.array([r, r, self.length])
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return self.center + corners @ self.rotation.T


@dataclass
class Light:
    """A point light (optionally jittered over a disc of ``radius_m`` for soft shadows) plus ambient and fill.

    power: diffuse irradiance at 0 m (falls off as 1/(1 + (r/falloff_m)^2)); fill_direction: direction the
    fill light travels (world), unshadowed, e.g. daylight from a window.
    """

    position: np.ndarray
    color: np.ndarray
    power: float = 1.0
    falloff_m: float = 2.5
    radius_m: float = 0.05
    ambient: float = 0.3
    ambient_color: np.ndarray = field(default_factory=lambda: np.ones(3))
    fill: float = 0.2
    fill_direction: np.ndarray = field(default_factory=lambda: _unit([0.3, 0.2, -1.0]))
    fill_color: np.ndarray = field(default_factory=lambda: np.ones(3))


@dataclass
class Camera:
    """Pinhole camera. rotation (3, 3): world-from-camera, columns = camera x (right), y (down), z (forward)
    in the world; position (3,) the optical centre in the world."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rotation: np.ndarray
    position: np.ndarray

    def to_camera(self, points_w: np.ndarray) -> np.ndarray:
        """(N, 3) world -> (N, 3) camera frame."""
        return (np.asarray(points_w) - self.position) @ self.rotation

    def direction_to_camera(self, vectors_w: np.ndarray) -> np.ndarray:
        return np.asarray(vectors_w) @ self.rotation

    def plane_to_camera(self, normal_w: np.ndarray, offset_w: float) -> tuple[np.ndarray, float]:
        """World plane n·X + d = 0 -> camera-frame (n_c, d_c) with the same sign convention."""
        return self.rotation.T @ normal_w, float(np.dot(normal_w, self.position) + offset_w)

    @property
    def intrinsics(self) -> dict:
        return {"fx": float(self.fx), "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy)}


def look_rotation(forward_w, roll_rad: float = 0.0) -> np.ndarray:
    """World-from-camera rotation for a camera looking along ``forward_w`` with z-up world and a roll."""
    f = _unit(forward_w)
    right = _cross(f, UP)
    if np.linalg.norm(right) < 1e-6:  # looking straight up/down: any right vector
        right = np.array([1.0, 0.0, 0.0])
    right = _unit(right)
    down = _cross(f, right)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    right, down = c * right + s * down, -s * right + c * down
    return np.stack([right, down, f], axis=1)


@dataclass
class Scene:
    """Everything the renderer needs besides the camera."""

    surfaces: list
    quadrics: list
    light: Light
    bank: NoiseBank
    n_shadow_groups: int = 0
    room_polygon: np.ndarray | None = None  # (m, 2) floor outline, for camera placement
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------- builders
class SceneBuilder:
    """Collects surfaces and solids; each furniture piece opens a new shadow group."""

    def __init__(self):
        self.surfaces: list[Surface] = []
        self.quadrics: list[Quadric] = []
        self.n_groups = 0
        self.group = -1

    def new_group(self) -> int:
        self.group = self.n_groups
        self.n_groups += 1
        return self.group

    def end_group(self) -> None:
        self.group = -1

    def polygon(self, points, material, *, outward=None, one_sided=True, name="", u_hint=None,
                casts_shadow=True) -> Surface:
        s = Surface.from_polygons([points], material, outward=outward, one_sided=one_sided,
                                  shadow_group=self.group if casts_shadow else -1, name=name, u_hint=u_hint)
        self.surfaces.append(s)
        return s

    def polygons(self, points_list, material, *, outward=None, one_sided=True, name="", casts_shadow=False,
                 u_hint=None) -> Surface:
        s = Surface.from_polygons(points_list, material, outward=outward, one_sided=one_sided,
                                  shadow_group=self.group if casts_shadow else -1, name=name, u_hint=u_hint)
        self.surfaces.append(s)
        return s

    def box(self, center, size, rotation=None, material=None, *, materials=None, skip=("bottom",), name="box",
            casts_shadow=True) -> dict:
        """An oriented box of ``size`` (sx, sy, sz) metres: up to six one-sided rectangles, each its own surface.

        materials: optional dict face-name -> Material overriding ``material`` for "top", "bottom",
        "front" (-y local), "back" (+y), "left" (-x), "right" (+x). Returns face name -> Surface.
        """
        center = np.asarray(center, np.float64)
        R = np.eye(3) if rotation is None else np.asarray(rotation, np.float64)
        hx, hy, hz = 0.5 * np.asarray(size, np.float64)
        faces = {
            "right": (np.array([1.0, 0, 0]), [(hx, -hy, -hz), (hx, hy, -hz), (hx, hy, hz), (hx, -hy, hz)]),
            "left": (np.array([-1.0, 0, 0]), [(-hx, -hy, -hz), (-hx, -hy, hz), (-hx, hy, hz), (-hx, hy, -hz)]),
            "back": (np.array([0, 1.0, 0]), [(-hx, hy, -hz), (-hx, hy, hz), (hx, hy, hz), (hx, hy, -hz)]),
            "front": (np.array([0, -1.0, 0]), [(-hx, -hy, -hz), (hx, -hy, -hz), (hx, -hy, hz), (-hx, -hy, hz)]),
            "top": (np.array([0, 0, 1.0]), [(-hx, -hy, hz), (hx, -hy, hz), (hx, hy, hz), (-hx, hy, hz)]),
            "bottom": (np.array([0, 0, -1.0]), [(-hx, -hy, -hz), (-hx, hy, -hz), (hx, hy, -hz), (hx, -hy, -hz)]),
        }
        out = {}
        for face, (normal, corners) in faces.items():
            if face in skip:
                continue
            pts = center + np.asarray(corners) @ R.T
            mat = (materials or {}).get(face, material)
            out[face] = self.polygon(pts, mat, outward=R @ normal, name=f"{name}.{face}",
                                     u_hint=R[:, 0], casts_shadow=casts_shadow)
        return out

    def wedge(self, center_floor, length, width, height, yaw, material, *, name="ramp") -> dict:
        """A ramp: rises from 0 at local x = -length/2 to ``height`` at +length/2; slanted top, vertical back."""
        R = rotation_z(yaw)
        c = np.asarray(center_floor, np.float64)
        hl, hw = length / 2, width / 2
        p = lambda x, y, z: c + R @ np.array([x, y, z])  # noqa: E731
        inner = c + R @ np.array([hl / 3, 0, height / 3])
        out = {}
        quads = {
            "slope": [p(-hl, -hw, 0), p(hl, -hw, height), p(hl, hw, height), p(-hl, hw, 0)],
            "back": [p(hl, -hw, 0), p(hl, hw, 0), p(hl, hw, height), p(hl, -hw, height)],
            "side_l": [p(-hl, -hw, 0), p(hl, -hw, 0), p(hl, -hw, height)],
            "side_r": [p(-hl, hw, 0), p(hl, hw, height), p(hl, hw, 0)],
        }
        for face, pts in quads.items():
            pts = np.asarray(pts)
            out[face] = self.polygon(pts, material, outward=pts.mean(0) - inner, name=f"{name}.{face}",
                                     u_hint=R[:, 0])
        return out

    def cylinder(self, center, axis, radius, half_length, material, *, caps=(True, True), cap_material=None,
                 name="cylinder", cap_sides: int = 20, casts_shadow=True) -> Quadric:
        """A finite cylinder along ``axis`` with optional planar caps (convex polygons circumscribing the disc,
        so no rays slip between cap and side)."""
        axis = _unit(axis)
        R = _frame_from_axis(axis)
        q = Quadric("cylinder", np.asarray(center, np.float64), R, material, radius=radius, half_length=half_length,
                    shadow_group=self.group if casts_shadow else -1, name=name)
        self.quadrics.append(q)
        # an open end lets the camera look inside, so the remaining cap must be visible from both sides
        two_sided = not (caps[0] and caps[1])
        for sign, want in ((1, caps[0]), (-1, caps[1])):
            if want:
                self._disc(q.center + sign * half_length * axis, sign * axis, R, radius, cap_material or material,
                           f"{name}.cap", cap_sides, casts_shadow, one_sided=not two_sided)
        return q

    def cone(self, base_center, axis, r0, r1, length, material, *, caps=(True, True), name="cone",
             cap_sides: int = 20, casts_shadow=True) -> Quadric:
        axis = _unit(axis)
        R = _frame_from_axis(axis)
        q = Quadric("cone", np.asarray(base_center, np.float64), R, material, r0=r0, r1=r1, length=length,
                    shadow_group=self.group if casts_shadow else -1, name=name)
        self.quadrics.append(q)
        two_sided = not (caps[0] and caps[1])
        if caps[0] and r0 > 0.005:
            self._disc(q.center, -axis, R, r0, material, f"{name}.base", cap_sides, casts_shadow,
                       one_sided=not two_sided)
        if caps[1] and r1 > 0.005:
            self._disc(q.center + length * axis, axis, R, r1, material, f"{name}.top", cap_sides, casts_shadow,
                       one_sided=not two_sided)
        return q

    def ellipsoid(self, center, radii, rotation, material, *, name="ellipsoid", casts_shadow=True) -> Quadric:
        q = Quadric("ellipsoid", np.asarray(center, np.float64), np.asarray(rotation, np.float64), material,
                    radii=np.asarray(radii, np.float64), shadow_group=self.group if casts_shadow else -1, name=name)
        self.quadrics.append(q)
        return q

    def _disc(self, center, normal, R, radius, material, name, sides, casts_shadow, one_sided=True):
        rc = radius / np.cos(np.pi / sides)  # circumscribed polygon
        ang = np.arange(sides) * (2 * np.pi / sides)
        pts = center + rc * (np.cos(ang)[:, None] * R[:, 0] + np.sin(ang)[:, None] * R[:, 1])
        self.polygon(pts, material, outward=normal, name=name, u_hint=R[:, 0], casts_shadow=casts_shadow,
                     one_sided=one_sided)


def _frame_from_axis(axis: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is ``axis``."""
    a = _unit(axis)
    helper = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    x = _unit(_cross(helper, a))
    y = _cross(a, x)
    return np.stack([x, y, a], axis=1)
