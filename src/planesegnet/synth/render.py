"""Vectorised ray casting of a synthetic scene: exact depth, plane instance labels, shading and shadows.

Planar polygons are cast in screen space: a plane's inverse depth is an affine function of the pixel
(1/z = A·c + B·r + E), so a convex polygon needs only per-row column spans (from its projected edges)
and one affine image inside its bounding box; this *is* ray casting through pixel centres, just without
per-pixel divisions. Curved solids (ellipsoid, cylinder, cone) are intersected analytically inside
their projected bounding box. A z-buffer on inverse depth keeps the nearest hit.

Pixel (row r, column c) samples the ray through the image point (c, r), OpenCV convention (integer
pixel centres): X = z · ((c - cx)/fx, (r - cy)/fy, 1).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .scene import Camera, Quadric, Scene, Surface

NEAR_M = 0.02  # geometric near plane; the simulated sensor's minimum range is separate (sensor.py)
_EDGE_TOL_PX = 1e-4  # polygons grow by this much so faces sharing an edge leave no gap between them


@dataclass
class Raster:
    """Result of :func:`rasterize`.

    inv_depth (H, W) float32: 1/z of the nearest hit, 0 where no hit.
    element (H, W) int32: index of the hit element, -1 where no hit.
    element_surface (E,) int32: surface index of each element (-1 for curved solids).
    element_quadric (E,) int32: quadric index of each element (-1 for polygons).
    """

    inv_depth: np.ndarray
    element: np.ndarray
    element_surface: np.ndarray
    element_quadric: np.ndarray


class _Caster:
    """Z-buffered casting of polygons and solids for one camera."""

    def __init__(self, cam: Camera):
        self.cam = cam
        self.W, self.H = cam.width, cam.height
        self.inv_depth = np.zeros((self.H, self.W), np.float32)
        self.element = np.full((self.H, self.W), -1, np.int32)
        self.x_tilde = (np.arange(self.W, dtype=np.float64) - cam.cx) / cam.fx  # ray direction x per column
        self.y_tilde = (np.arange(self.H, dtype=np.float64) - cam.cy) / cam.fy  # ray direction y per row

    # ------------------------------------------------------------------ polygons
    def polygon(self, verts_c: np.ndarray, n_c: np.ndarray, d_c: float, eid: int) -> None:
        """Cast one convex polygon (m, 3) camera frame lying on n_c·X + d_c = 0."""
        cam = self.cam
        if verts_c[:, 2].min() < NEAR_M:
            verts_c = _clip_near(verts_c)
            if len(verts_c) < 3:
                return
        z = verts_c[:, 2]
        xs = cam.fx * verts_c[:, 0] / z + cam.cx
        ys = cam.fy * verts_c[:, 1] / z + cam.cy
        c_lo = max(0, int(np.ceil(xs.min() - 1e-6)))
        c_hi = min(self.W - 1, int(np.floor(xs.max() + 1e-6)))
        r_lo = max(0, int(np.ceil(ys.min() - 1e-6)))
        r_hi = min(self.H - 1, int(np.floor(ys.max() + 1e-6)))
        if c_lo > c_hi or r_lo > r_hi:
            return
        x2, y2 = np.concatenate([xs[1:], xs[:1]]), np.concatenate([ys[1:], ys[:1]])
        area2 = float(np.sum(xs * y2 - x2 * ys))
        if abs(area2) < 1e-9:
            return  # seen edge-on
        sign = 1.0 if area2 > 0 else -1.0
        rows = np.arange(r_lo, r_hi + 1, dtype=np.float64)
        lo = np.full(rows.shape, float(c_lo))
        hi = np.full(rows.shape, float(c_hi))
        # inside ⇔ for every edge p→q: sign·cross(q - p, pixel - p) ≥ -tol·|q - p|; solved per row for the column
        for i in range(len(xs)):
            dx, dy = x2[i] - xs[i], y2[i] - ys[i]
            length = np.hypot(dx, dy)
            if length < 1e-12:
                continue
            a = -sign * dy
            rhs = -_EDGE_TOL_PX * length - sign * (dx * (rows - ys[i]) + dy * xs[i])
            if a > 1e-12:
                np.maximum(lo, rhs / a, out=lo)
            elif a < -1e-12:
                np.minimum(hi, rhs / a, out=hi)
            else:
                hi[rhs > 0] = -1.0
        span_lo = np.ceil(lo).astype(np.int64)
        span_hi = np.floor(hi).astype(np.int64)
        ok = span_hi >= span_lo
        if not ok.any():
            return
        first, last = np.flatnonzero(ok)[[0, -1]]
        span_lo, span_hi, rows, ok = span_lo[first:last + 1], span_hi[first:last + 1], rows[first:last + 1], \
            ok[first:last + 1]
        c0 = int(span_lo[ok].min())
        c1 = int(span_hi[ok].max()) + 1
        r0 = r_lo + int(first)
        r1 = r0 + len(rows)
        cols = np.arange(c0, c1)
        inside = (cols[None, :] >= span_lo[:, None]) & (cols[None, :] <= span_hi[:, None])
        # 1/z = -(n·dir)/d with dir = (x~, y~, 1): affine in the pixel coordinates
        A = -n_c[0] / d_c
        B = -n_c[1] / d_c
        E = -n_c[2] / d_c
        w = np.add.outer((B * self.y_tilde[r0:r1] + E).astype(np.float32),
                         (A * self.x_tilde[c0:c1]).astype(np.float32))
        wsub = self.inv_depth[r0:r1, c0:c1]
        vis = inside & (w > wsub)
        np.copyto(wsub, w, where=vis)
        np.copyto(self.element[r0:r1, c0:c1], eid, where=vis)

    # ------------------------------------------------------------------ curved solids
    def quadric(self, q: Quadric, eid: int) -> None:
        cam = self.cam
        box = _screen_box(cam, cam.to_camera(q.bounding_corners()))
        if box is None:
            return
        r0, r1, c0, c1 = box
        t = _quadric_hits(q, cam, self.x_tilde[c0:c1], self.y_tilde[r0:r1])
        with np.errstate(divide="ignore"):
            w = (1.0 / t).astype(np.float32)  # t = inf (miss) -> 0
        wsub = self.inv_depth[r0:r1, c0:c1]
        vis = w > wsub
        np.copyto(wsub, w, where=vis)
        np.copyto(self.element[r0:r1, c0:c1], eid, where=vis)


def _clip_near(verts: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of a convex polygon (m, 3) to z ≥ NEAR_M."""
    out = []
    m = len(verts)
    for i in range(m):
        p, q = verts[i], verts[(i + 1) % m]
        p_in, q_in = p[2] >= NEAR_M, q[2] >= NEAR_M
        if p_in:
            out.append(p)
        if p_in != q_in:
            s = (NEAR_M - p[2]) / (q[2] - p[2])
            out.append(p + s * (q - p))
    return np.asarray(out) if out else np.zeros((0, 3))


def _screen_box(cam: Camera, pts_c: np.ndarray):
    """Pixel window (r0, r1, c0, c1) covering the convex hull of camera-frame points, or None if off-screen."""
    z = pts_c[:, 2]
    front, back = pts_c[z >= NEAR_M], pts_c[z < NEAR_M]
    if len(front) == 0:
        return None
    if len(back):
        # points where segments between front and back points cross the near plane bound the clipped hull
        f, b = front[:, None, :], back[None, :, :]
        s = (NEAR_M - f[..., 2]) / (b[..., 2] - f[..., 2])
        front = np.concatenate([front, (f + s[..., None] * (b - f)).reshape(-1, 3)])
    xs = cam.fx * front[:, 0] / front[:, 2] + cam.cx
    ys = cam.fy * front[:, 1] / front[:, 2] + cam.cy
    c0 = max(0, int(np.floor(xs.min())))
    c1 = min(cam.width, int(np.ceil(xs.max())) + 1)
    r0 = max(0, int(np.floor(ys.min())))
    r1 = min(cam.height, int(np.ceil(ys.max())) + 1)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def _quadric_local(q: Quadric, cam: Camera):
    """Rotation camera->local (3, 3) and the camera centre in local coordinates (3,)."""
    rot_c = cam.rotation.T @ q.rotation  # columns: local axes in the camera frame
    center_c = cam.to_camera(q.center[None])[0]
    return rot_c, rot_c.T @ center_c


def _quadric_hits(q: Quadric, cam: Camera, x_tilde: np.ndarray, y_tilde: np.ndarray) -> np.ndarray:
    """Ray parameter t (= depth z) of the first hit for the rays of a pixel window, inf where missed.

    x_tilde (w,), y_tilde (h,) -> (h, w) float64. In local coordinates a ray is y(t) = t·d - p.
    """
    rot_c, p = _quadric_local(q, cam)
    d = [np.add.outer(rot_c[1, i] * y_tilde + rot_c[2, i], rot_c[0, i] * x_tilde) for i in range(3)]
    return _solve_quadric(q, d, -p, t_min=NEAR_M, t_max=np.inf)


def _solve_quadric(q: Quadric, d, o, *, t_min: float, t_max: float) -> np.ndarray:
    """First root in (t_min, t_max) of the local ray o + t·d against quadric ``q``; inf where none.

    d: three arrays (any equal shape) or (3,) vectors; o: three arrays or (3,) (local origin).
    """
    if q.kind == "ellipsoid":
        r = q.radii
        d0, d1, d2 = d[0] / r[0], d[1] / r[1], d[2] / r[2]
        o0, o1, o2 = o[0] / r[0], o[1] / r[1], o[2] / r[2]
        A = d0 * d0 + d1 * d1 + d2 * d2
        B = d0 * o0 + d1 * o1 + d2 * o2
        C = o0 * o0 + o1 * o1 + o2 * o2 - 1.0
        disc = B * B - A * C
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.sqrt(disc)
            t1 = (-B - sq) / A
            t2 = (-B + sq) / A
        ok1 = (disc >= 0) & (t1 > t_min) & (t1 < t_max)
        ok2 = (disc >= 0) & (t2 > t_min) & (t2 < t_max)
        return np.where(ok1, t1, np.where(ok2, t2, np.inf))
    if q.kind == "cylinder":
        A = d[0] * d[0] + d[1] * d[1]
        B = d[0] * o[0] + d[1] * o[1]
        C = o[0] * o[0] + o[1] * o[1] - q.radius ** 2
        disc = B * B - A * C
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.sqrt(disc)
            t1 = (-B - sq) / A
            t2 = (-B + sq) / A
            ok1 = (disc >= 0) & (t1 > t_min) & (t1 < t_max) & (np.abs(o[2] + t1 * d[2]) <= q.half_length)
            ok2 = (disc >= 0) & (t2 > t_min) & (t2 < t_max) & (np.abs(o[2] + t2 * d[2]) <= q.half_length)
        return np.where(ok1, t1, np.where(ok2, t2, np.inf))
    # cone frustum: radius rho(s) = r0 + k·s along the axis s ∈ [0, length]
    k = (q.r1 - q.r0) / q.length
    g = q.r0 + k * o[2]
    kd = k * d[2]
    A = d[0] * d[0] + d[1] * d[1] - kd * kd
    B = d[0] * o[0] + d[1] * o[1] - g * kd
    C = o[0] * o[0] + o[1] * o[1] - g * g
    disc = B * B - A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(disc)
        ta = (-B - sq) / A
        tb = (-B + sq) / A
        best = np.full(np.broadcast(A, B).shape, np.inf)
        for t in (ta, tb):
            s = o[2] + t * d[2]
            ok = (disc >= 0) & (t > t_min) & (t < t_max) & (s >= 0) & (s <= q.length) & (g + t * kd >= 0)
            best = np.where(ok & (t < best), t, best)
    return best


def quadric_normals(q: Quadric, local: np.ndarray) -> np.ndarray:
    """Outward normals (n, 3) in local coordinates at local points (n, 3) on the solid."""
    if q.kind == "ellipsoid":
        n = local / (q.radii ** 2)
    elif q.kind == "cylinder":
        n = local.copy()
        n[:, 2] = 0.0
    else:
        k = (q.r1 - q.r0) / q.length
        rho = q.r0 + k * local[:, 2]
        n = local.copy()
        n[:, 2] = -k * rho
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def quadric_uv(q: Quadric, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Texture coordinates (metres) on a solid: angle × radius around the axis, and height along it."""
    ang = np.arctan2(local[:, 1], local[:, 0])
    if q.kind == "ellipsoid":
        r = float(np.mean(q.radii))
        return ang * r, np.arcsin(np.clip(local[:, 2] / q.radii[2], -1, 1)) * r
    r = q.radius if q.kind == "cylinder" else 0.5 * (q.r0 + q.r1)
    return ang * r, local[:, 2]


# ---------------------------------------------------------------------------------------------- cast
@dataclass
class CameraGeometry:
    """Per-camera plane parameters of each surface (camera frame, oriented so d ≥ 0) and visibility."""

    planes: np.ndarray  # (S, 4) float64 [nx, ny, nz, d] camera frame, d >= 0
    culled: np.ndarray  # (S,) bool: back-facing one-sided surface or seen edge-on


def camera_geometry(scene: Scene, cam: Camera) -> CameraGeometry:
    S = len(scene.surfaces)
    planes = np.zeros((S, 4))
    culled = np.zeros(S, bool)
    for i, s in enumerate(scene.surfaces):
        n_c, d_c = cam.plane_to_camera(s.normal, s.offset)
        if abs(d_c) < 1e-9 or (s.one_sided and d_c <= 0):
            culled[i] = True
        if d_c < 0:
            n_c, d_c = -n_c, -d_c
        planes[i, :3], planes[i, 3] = n_c, d_c
    return CameraGeometry(planes=planes, culled=culled)


def rasterize(scene: Scene, cam: Camera, geom: CameraGeometry | None = None) -> Raster:
    """Nearest hit per pixel for every polygon of every surface and every solid."""
    geom = geom or camera_geometry(scene, cam)
    caster = _Caster(cam)
    elem_surface, elem_quadric = [], []
    for si, s in enumerate(scene.surfaces):
        if geom.culled[si]:
            continue
        n_c, d_c = geom.planes[si, :3], geom.planes[si, 3]
        for poly_w in s.world_polygons():
            caster.polygon(cam.to_camera(poly_w), n_c, d_c, len(elem_surface))
            elem_surface.append(si)
            elem_quadric.append(-1)
    for qi, q in enumerate(scene.quadrics):
        caster.quadric(q, len(elem_surface))
        elem_surface.append(-1)
        elem_quadric.append(qi)
    return Raster(inv_depth=caster.inv_depth, element=caster.element,
                  element_surface=np.asarray(elem_surface, np.int32).reshape(-1),
                  element_quadric=np.asarray(elem_quadric, np.int32).reshape(-1))


# ---------------------------------------------------------------------------------------------- shading
@dataclass
class Shading:
    """Per-pixel outputs of :func:`shade` (flattened H·W)."""

    linear_rgb: np.ndarray  # (H, W, 3) float32, linear radiance before exposure
    normals: np.ndarray  # (H, W, 3) float32 camera frame, facing the camera
    ir_dropout: np.ndarray  # (H, W) float32 per-pixel material depth-loss probability
    emissive: np.ndarray  # (H, W) bool
    shadow: np.ndarray = field(default=None)  # (H, W) float32, 1 = lit


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.power(np.clip(c, 0.0, 1.0), 2.2, dtype=np.float32)


def shade(scene: Scene, cam: Camera, raster: Raster, geom: CameraGeometry, depth: np.ndarray,
          rng: np.random.Generator) -> Shading:
    """Albedo from the surfaces' textures, Lambert + Blinn-Phong shading with a shadowed point light."""
    H, W = depth.shape
    n_pix = H * W
    S, Q = len(scene.surfaces), len(scene.quadrics)
    x_t = ((np.arange(W, dtype=np.float32) - cam.cx) / cam.fx)[None, :]
    y_t = ((np.arange(H, dtype=np.float32) - cam.cy) / cam.fy)[:, None]
    X = np.empty((H, W, 3), np.float32)
    X[..., 0] = depth * x_t
    X[..., 1] = depth * y_t
    X[..., 2] = depth
    X = X.reshape(n_pix, 3)

    # one key per surface and per solid, plus a key for "no hit"; pixels grouped by key for texturing
    key_of_elem = np.where(raster.element_surface >= 0, raster.element_surface, S + raster.element_quadric)
    key = np.where(raster.element >= 0, key_of_elem[np.maximum(raster.element, 0)] if len(key_of_elem) else 0,
                   S + Q).ravel()
    order = np.argsort(key, kind="stable")
    counts = np.bincount(key, minlength=S + Q + 1)
    starts = np.concatenate([[0], np.cumsum(counts)])

    albedo = np.zeros((n_pix, 3), np.float32)
    normals = np.zeros((n_pix, 3), np.float32)
    spec_w = np.zeros(S + Q + 1, np.float32)
    shin = np.ones(S + Q + 1, np.float32)
    irdrop = np.zeros(S + Q + 1, np.float32)
    emissive = np.zeros(S + Q + 1, bool)
    for k in np.flatnonzero(counts[:S + Q]):
        pix = order[starts[k]:starts[k + 1]]
        Xk = X[pix].astype(np.float64)
        if k < S:
            s: Surface = scene.surfaces[k]
            origin_c = cam.to_camera(s.origin[None])[0]
            rel = Xk - origin_c
            u = rel @ cam.direction_to_camera(s.axis_u)
            v = rel @ cam.direction_to_camera(s.axis_v)
            # metres of surface seen by one pixel: r / f across the ray, stretched by 1/cos(slant); on the
            # plane |n·X| = d, so footprint = r² / (f·d)
            footprint = np.minimum(np.sum(Xk * Xk, axis=1) / (cam.fx * max(geom.planes[k, 3], 1e-6)), 10.0)
            alb = s.material.albedo(u, v, scene.bank, footprint)
            for decal in s.decals:
                decal.apply(u, v, alb, scene.bank, footprint)
            normals[pix] = geom.planes[k, :3]
            mat = s.material
        else:
            q: Quadric = scene.quadrics[k - S]
            rot_c, p = _quadric_local(q, cam)
            local = Xk @ rot_c - p
            n_local = quadric_normals(q, local)
            n_c = n_local @ rot_c.T
            flip = np.sum(n_c * Xk, axis=1) > 0  # inner wall of an open cylinder: face the camera
            n_c[flip] *= -1
            normals[pix] = n_c
            u, v = quadric_uv(q, local)
            footprint = np.minimum(np.sum(Xk * Xk, axis=1) / (cam.fx * np.maximum(np.abs(np.sum(n_c * Xk, axis=1)),
                                                                                  1e-6)), 10.0)
            alb = q.material.albedo(u, v, scene.bank, footprint)
            mat = q.material
        albedo[pix] = alb
        spec_w[k], shin[k], irdrop[k], emissive[k] = mat.specular, mat.shininess, mat.ir_dropout, mat.emissive

    light = scene.light
    L = cam.to_camera(light.position[None])[0].astype(np.float32)
    up_c = cam.direction_to_camera(np.array([0.0, 0.0, 1.0])).astype(np.float32)
    lvec = L[None, :] - X
    dist2 = np.sum(lvec * lvec, axis=1)
    dist = np.sqrt(dist2) + 1e-9
    ldir = lvec / dist[:, None]
    ndl = np.sum(normals * ldir, axis=1)
    emissive_px = emissive[key]
    hit = key < S + Q

    receivers = hit & ~emissive_px
    # shadow rays cost the most: above ~320x240 trace them on every other pixel and interpolate (the
    # penumbra is smoothed anyway); the cost per frame then stays roughly that of a 320x240 frame
    stride = 2 if n_pix > 160_000 else 1
    if stride == 1:
        shadow = shadow_factor(scene, cam, X, normals, ndl, L, up_c, receivers, rng).reshape(H, W)
    else:
        sub = (slice(None, None, stride), slice(None, None, stride))
        Xs = X.reshape(H, W, 3)[sub]
        hs, ws = Xs.shape[:2]
        shadow = shadow_factor(scene, cam, Xs.reshape(-1, 3), normals.reshape(H, W, 3)[sub].reshape(-1, 3),
                               ndl.reshape(H, W)[sub].ravel(), L, up_c, receivers.reshape(H, W)[sub].ravel(),
                               rng).reshape(hs, ws)
        shadow = cv2.resize(shadow, (W, H), interpolation=cv2.INTER_LINEAR)
    if light.radius_m > 0.02:
        shadow = cv2.GaussianBlur(shadow, (5, 5), 1.0)  # smooths the per-pixel jittered penumbra samples
    shadow = shadow.ravel()

    falloff = light.power / (1.0 + dist2 / light.falloff_m ** 2)
    diffuse = np.clip(ndl, 0.0, None) * shadow * falloff
    view = -X / (np.linalg.norm(X, axis=1, keepdims=True) + 1e-9)
    half = ldir + view
    half /= np.linalg.norm(half, axis=1, keepdims=True) + 1e-9
    ndh = np.clip(np.sum(normals * half, axis=1), 0.0, 1.0)
    spec = spec_w[key] * np.power(ndh, shin[key]) * shadow * falloff * (ndl > 0)
    up_dot = normals @ up_c
    ambient = light.ambient * (0.8 + 0.2 * up_dot)  # hemispheric: up-facing surfaces see more bounce light
    fill_dir_c = cam.direction_to_camera(light.fill_direction).astype(np.float32)
    fill = light.fill * np.clip(-(normals @ fill_dir_c), 0.0, None)

    lin_albedo = _srgb_to_linear(albedo)
    rgb = lin_albedo * (ambient[:, None] * light.ambient_color[None, :].astype(np.float32)
                        + diffuse[:, None] * light.color[None, :].astype(np.float32)
                        + fill[:, None] * light.fill_color[None, :].astype(np.float32))
    rgb += spec[:, None] * light.color[None, :].astype(np.float32)
    if emissive_px.any():
        rgb[emissive_px] = lin_albedo[emissive_px] * 4.0
    rgb[~hit] = 0.0
    return Shading(linear_rgb=rgb.reshape(H, W, 3).astype(np.float32), normals=normals.reshape(H, W, 3),
                   ir_dropout=irdrop[key].reshape(H, W), emissive=emissive_px.reshape(H, W),
                   shadow=shadow.reshape(H, W))


# ---------------------------------------------------------------------------------------------- shadows
_SHADOW_GRID = 48  # cells per side of each cube-map face used to bucket receiver pixels by light direction
_NEAR_LIGHT_M = 0.02  # occluder parts closer than this to the light (along a cube axis) are ignored


def _cube_coordinates(D: np.ndarray, axes: np.ndarray):
    """Directions (n, 3) -> (face (n,) in 0..5, major component m (n,), face coordinates s, t (n,) in [-1, 1])."""
    comps = D @ axes  # (n, 3) components along the cube axes
    k = np.argmax(np.abs(comps), axis=1)
    rows = np.arange(len(D))
    major = comps[rows, k]
    face = 2 * k + (major < 0)
    m = np.abs(major)
    other = np.array([[1, 2], [0, 2], [0, 1]])[k]
    s = comps[rows, other[:, 0]] / m
    t = comps[rows, other[:, 1]] / m
    return face, m, s, t


def _occluder_face_boxes(V: np.ndarray, axes: np.ndarray, light_radius_m: float):
    """Per cube face, the box of face coordinates covered by the convex hull of points V (n, 3) relative to
    the light: yields (face, m_min, s0, s1, t0, t1). Points nearer the light than _NEAR_LIGHT_M along the
    face axis are cut off (where the hull crosses that plane, the crossing points bound it).

    A lamp of radius r moves the light by up to r along the two horizontal cube axes; seen from the moved
    light, the occluder is the hull shifted the other way, so the hull of the ±r-shifted copies bounds it.
    """
    comps = V @ axes
    if light_radius_m > 0:
        shifts = light_radius_m * np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
        comps = (comps[None, :, :] + shifts[:, None, :]).reshape(-1, 3)
    for face in range(6):
        k, sign = face // 2, (1.0 if face % 2 == 0 else -1.0)
        m = sign * comps[:, k]
        keep = m >= _NEAR_LIGHT_M
        if not keep.any():
            continue
        pts, mm = comps[keep], m[keep]
        if not keep.all():
            out, m_out = comps[~keep], m[~keep]
            frac = (mm[:, None] - _NEAR_LIGHT_M) / (mm[:, None] - m_out[None, :])
            cross = pts[:, None, :] + frac[..., None] * (out[None, :, :] - pts[:, None, :])
            pts = np.concatenate([pts, cross.reshape(-1, 3)])
            mm = np.concatenate([mm, np.full(cross.shape[0] * cross.shape[1], _NEAR_LIGHT_M)])
        i, j = [(1, 2), (0, 2), (0, 1)][k]
        s, t = pts[:, i] / mm, pts[:, j] / mm
        m_min = float(mm.min())
        pad = 1e-3
        s0, s1, t0, t1 = s.min() - pad, s.max() + pad, t.min() - pad, t.max() + pad
        if s0 > 1 or s1 < -1 or t0 > 1 or t1 < -1:
            continue
        yield face, m_min, max(s0, -1.0), min(s1, 1.0), max(t0, -1.0), min(t1, 1.0)


def shadow_factor(scene: Scene, cam: Camera, X: np.ndarray, normals: np.ndarray, ndl: np.ndarray, L: np.ndarray,
                  up_c: np.ndarray, receivers: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N,) float32: 0 where the segment from the point to the (jittered) light hits an occluder, else 1.

    Receivers are bucketed by their direction from the light on a cube map; each occluder (a light-facing
    furniture face or a curved solid) tests only the receivers in the cells its own directions cover,
    so the exact segment tests run on a small fraction of the pixels.
    """
    n = X.shape[0]
    result = np.ones(n, np.float32)
    if scene.n_shadow_groups == 0:
        return result
    light = scene.light
    e1 = np.cross(up_c, np.array([1.0, 0.0, 0.0], np.float32))
    if np.linalg.norm(e1) < 1e-3:
        e1 = np.cross(up_c, np.array([0.0, 1.0, 0.0], np.float32))
    e1 = (e1 / np.linalg.norm(e1)).astype(np.float32)
    e2 = np.cross(up_c, e1).astype(np.float32)
    axes = np.stack([e1, e2, -up_c], axis=1).astype(np.float64)  # cube axes (columns): two horizontal, down
    idx = np.flatnonzero(receivers & (ndl > 0))
    if len(idx) == 0:
        return result
    Xr = X[idx]
    # soft shadows: every pixel sees its own random point of the disc-shaped lamp
    radius = light.radius_m * np.sqrt(rng.random(len(idx), dtype=np.float32))
    ang = rng.random(len(idx), dtype=np.float32) * np.float32(2 * np.pi)
    Lj = L[None, :] + (radius * np.cos(ang))[:, None] * e1[None, :] + (radius * np.sin(ang))[:, None] * e2[None, :]
    G = _SHADOW_GRID
    face, m_rec, s_rec, t_rec = _cube_coordinates((Xr - Lj).astype(np.float64), axes)
    gs = np.minimum(((s_rec + 1.0) * (G / 2)).astype(np.int64), G - 1)
    gt = np.minimum(((t_rec + 1.0) * (G / 2)).astype(np.int64), G - 1)
    cell = (face * G + gt) * G + gs
    order = np.argsort(cell, kind="stable")
    sorted_cell = cell[order]
    shadowed = np.zeros(len(idx), bool)

    # occluders: light-facing faces of furniture (a segment through a closed solid must enter through
    # one of them) and curved solids
    occluders = []
    for s in scene.surfaces:
        if s.shadow_group < 0:
            continue
        n_c, d_c = cam.plane_to_camera(s.normal, s.offset)
        if s.one_sided and float(n_c @ L) + d_c <= 0:
            continue
        occluders.append((s, np.concatenate(s.world_polygons())))
    for q in scene.quadrics:
        if q.shadow_group >= 0:
            occluders.append((q, q.bounding_corners()))
    for occ, verts_w in occluders:
        V = (cam.to_camera(verts_w) - L[None, :]).astype(np.float64)
        parts = []
        for f, m_min, s0, s1, t0, t1 in _occluder_face_boxes(V, axes, light.radius_m):
            gs0, gs1 = (min(int((c + 1.0) * (G / 2)), G - 1) for c in (s0, s1))
            gt0, gt1 = (min(int((c + 1.0) * (G / 2)), G - 1) for c in (t0, t1))
            rows = (f * G + np.arange(gt0, gt1 + 1)) * G
            begin = np.searchsorted(sorted_cell, rows + gs0, side="left")
            end = np.searchsorted(sorted_cell, rows + gs1, side="right")
            for b_, e_ in zip(begin, end):
                if e_ > b_:
                    part = order[b_:e_]
                    parts.append(part[m_rec[part] > m_min])  # only receivers farther out than the occluder
        if not parts:
            continue
        cand = np.concatenate(parts) if len(parts) > 1 else parts[0]
        cand = cand[~shadowed[cand]]
        if len(cand) == 0:
            continue
        Xc = Xr[cand].astype(np.float64)
        D = Lj[cand].astype(np.float64) - Xc
        if isinstance(occ, Surface):
            hit = _segment_hits_surface(occ, cam, Xc, D)
        else:
            rot_c, p = _quadric_local(occ, cam)
            t = _solve_quadric(occ, (D @ rot_c).T, (Xc @ rot_c - p).T, t_min=1e-3, t_max=1.0)
            hit = np.isfinite(t)
        shadowed[cand[hit]] = True
    result[idx[shadowed]] = 0.0
    return result


def _segment_hits_surface(s: Surface, cam: Camera, X: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(n,) bool: segments X + s·D, s ∈ (0, 1), cross one of the surface's polygons (camera frame)."""
    n_c, d_c = cam.plane_to_camera(s.normal, s.offset)
    fx = X @ n_c + d_c
    fl = fx + D @ n_c
    cross = (fx * fl < 0) & (np.abs(fx) > 1e-4)  # ignore the receiver's own plane
    out = np.zeros(len(X), bool)
    sel = np.flatnonzero(cross)
    if len(sel) == 0:
        return out
    t = fx[sel] / (fx[sel] - fl[sel])
    P = X[sel] + t[:, None] * D[sel]
    rel = P - cam.to_camera(s.origin[None])[0]
    u = rel @ cam.direction_to_camera(s.axis_u)
    v = rel @ cam.direction_to_camera(s.axis_v)
    inside_any = np.zeros(len(sel), bool)
    for poly in s.polygons:
        inside = np.ones(len(sel), bool)
        q = np.concatenate([poly[1:], poly[:1]])
        for (x0, y0), (x1, y1) in zip(poly, q):
            inside &= (x1 - x0) * (v - y0) - (y1 - y0) * (u - x0) >= 0
        inside_any |= inside
    out[sel] = inside_any
    return out


# ---------------------------------------------------------------------------------------------- frames
@dataclass
class SynthFrame:
    """One rendered RGB-D frame with exact plane ground truth.

    rgb          (H, W, 3) uint8
    depth        (H, W) float32 metres, simulated sensor (noise, holes); 0 = missing
    depth_clean  (H, W) float32 metres, exact depth of every pixel (0 only where nothing was hit)
    labels       (H, W) uint16: 0 = non-planar or unlabelled, k = instance k (1..K)
    planes       (K, 4) float32 [nx, ny, nz, d] camera frame (OpenCV axes), n·X + d = 0, |n| = 1, d ≥ 0;
                 row k-1 belongs to label k
    intrinsics   {"fx", "fy", "cx", "cy"} pixels; pixel (r, c) sees X = z·((c-cx)/fx, (r-cy)/fy, 1)
    seed         the seed that reproduces this frame: render_scene(seed, W, H, focal_px=fx)
    normals      (H, W, 3) float32 camera-frame unit normals facing the camera
    part_names   (K,) what each instance is ("floor", "cabinet.front", ...)
    camera_pose  (4, 4) float64 world-from-camera (world: z up, metres)
    photos       the photo files of its photo textures (``photo_textures``), one per textured material
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_clean: np.ndarray
    labels: np.ndarray
    planes: np.ndarray
    intrinsics: dict
    seed: int
    normals: np.ndarray
    part_names: list
    camera_pose: np.ndarray
    room_kind: str = ""
    photos: list = field(default_factory=list)

    @property
    def height(self) -> int:
        return int(self.labels.shape[0])

    @property
    def width(self) -> int:
        return int(self.labels.shape[1])

    def to_planes(self):
        """Ground truth as a :class:`planesegnet.structures.Planes` (imports torch)."""
        from ..structures import Planes

        return Planes.from_label_map(self.labels, planes=self.planes) if len(self.planes) else \
            Planes.empty(self.height, self.width, with_planes=True)


def default_min_instance_pixels(width: int, height: int) -> int:
    """Smallest instance kept: 0.05 % of the image, at least 20 pixels."""
    return max(20, int(np.ceil(0.0005 * width * height)))


def _preview_score(scene: Scene, cam: Camera) -> tuple[bool, float]:
    """Cheap low-resolution cast to reject poses that show only one wall or stare at something up close."""
    pw, ph = max(32, cam.width // 8), max(24, cam.height // 8)
    s = pw / cam.width
    small = Camera(pw, ph, cam.fx * s, cam.fy * s, (cam.cx + 0.5) * s - 0.5, (cam.cy + 0.5) * s - 0.5,
                   cam.rotation, cam.position)
    r = rasterize(scene, small)
    hit = r.element >= 0
    if not hit.any():
        return False, -1e9
    surf = np.where(hit, r.element_surface[np.maximum(r.element, 0)], -2)
    furniture_px = np.zeros(hit.shape, bool)
    groups = np.array([sf.shadow_group for sf in scene.surfaces] + [-1])
    furniture_px |= (surf >= 0) & (groups[np.where(surf >= 0, surf, len(scene.surfaces))] >= 0)
    furniture_px |= hit & (surf == -1)
    counts = np.bincount(surf[surf >= 0].ravel(), minlength=len(scene.surfaces))
    frac = counts / surf.size
    n_big = int((frac >= 0.01).sum())
    max_frac = float(frac.max()) if len(frac) else 1.0
    depth = 1.0 / np.maximum(r.inv_depth[hit], 1e-6)
    median = float(np.median(depth))
    furn = float(furniture_px.mean())
    score = min(n_big, 12) + 10 * min(furn, 0.4) - 10 * max(max_frac - 0.45, 0) - 10 * (median < 1.0)
    ok = n_big >= 5 and max_frac <= 0.55 and median >= 1.0 and furn >= 0.08
    return ok, score


def render_scene(seed: int, width: int, height: int, *, focal_px: float | None = None,
                 min_instance_pixels: int | None = None, timings: dict | None = None,
                 photo_textures=None, photo_fraction: float = 0.5, merge_coplanar: bool = False,
                 camera_poses: str = "room") -> SynthFrame:
    """Render synthetic indoor frame number ``seed`` at ``width`` × ``height`` pixels.

    The frame is a pure function of (seed, width, height, focal_px): the scene layout, textures, light,
    camera pose and sensor noise all come from ``np.random.default_rng(seed)``. ``focal_px`` = fx = fy;
    None draws 0.9·W·U(0.88, 1.12) from the seed. The principal point is the image centre (W/2, H/2).
    Planar instances with fewer than ``min_instance_pixels`` pixels (default: 0.05 % of the image,
    at least 20) are labelled 0. ``timings``, if given, receives seconds per stage.

    ``photo_textures`` (a :class:`planesegnet.synth.photo.PhotoBank` or a folder of photos): each material of the
    walls, floors, cabinet fronts and table tops gets a crop of one of its photos with probability
    ``photo_fraction`` (``photo.apply_photo_textures``), drawn from a generator of its own: the frame's depth,
    labels and planes are those without photos, only ``rgb`` changes.

    ``merge_coplanar``: coplanar surfaces that touch in the image (a row of cabinet doors, drawer fronts) are one
    instance, as the depth labeller sees them (``planesegnet.synth.coplanar``); the image and depth are unchanged.

    ``camera_poses``: the distribution of camera pitch and roll, ``"room"`` or ``"handheld"``
    (``planesegnet.synth.layout.camera``).
    """
    import time

    if width < 8 or height < 8:
        raise ValueError(f"image size {width}x{height} is too small (need at least 8x8)")
    t0 = time.perf_counter()
    from .layout import build_scene, sample_camera_pose
    from .sensor import ColorCamera, DepthSensor

    rng = np.random.default_rng(int(seed))
    scene, room, targets = build_scene(rng)
    if photo_textures is not None:
        from .photo import PhotoBank, apply_photo_textures, photo_rng

        bank = photo_textures if isinstance(photo_textures, PhotoBank) else PhotoBank(photo_textures)
        photos = [t.source for t in apply_photo_textures(scene, bank, photo_rng(seed), photo_fraction)]
    else:
        photos = []
    focal_rng = rng.uniform(0.88, 1.12)  # always drawn, so focal_px does not shift the other draws
    fx = float(focal_px) if focal_px is not None else 0.9 * width * focal_rng
    cx, cy = width / 2.0, height / 2.0
    best = None
    for _attempt in range(10):
        pos, rot = sample_camera_pose(rng, room, targets, camera_poses)
        cam = Camera(width, height, fx, fx, cx, cy, rot, pos)
        ok, score = _preview_score(scene, cam)
        if best is None or score > best[0]:
            best = (score, cam)
        if ok:
            break
    cam = best[1]
    t1 = time.perf_counter()

    geom = camera_geometry(scene, cam)
    raster = rasterize(scene, cam, geom)
    hit = raster.element >= 0
    with np.errstate(divide="ignore"):
        depth_clean = np.where(hit, 1.0 / np.where(hit, raster.inv_depth, 1.0), 0.0).astype(np.float32)
    t2 = time.perf_counter()

    shading = shade(scene, cam, raster, geom, depth_clean, rng)
    t3 = time.perf_counter()
    rgb = ColorCamera.random(rng).apply(shading.linear_rgb, rng)
    depth = DepthSensor.random(rng).apply(depth_clean, shading.normals, shading.ir_dropout, fx=cam.fx, fy=cam.fy,
                                          cx=cam.cx, cy=cam.cy, rng=rng, bank=scene.bank)
    t4 = time.perf_counter()

    # instances: visible surfaces large enough, biggest first
    min_px = default_min_instance_pixels(width, height) if min_instance_pixels is None else int(min_instance_pixels)
    surf = np.where(hit, raster.element_surface[np.maximum(raster.element, 0)] if len(raster.element_surface)
                    else -1, -1)
    counts = np.bincount(surf[surf >= 0].ravel(), minlength=len(scene.surfaces))
    rep = np.arange(len(scene.surfaces))  # the surface whose plane and name an instance gets
    if merge_coplanar:
        from .coplanar import merge_coplanar_surfaces, merge_settings

        group = merge_coplanar_surfaces(surf, geom.planes, **merge_settings(width))
        surf = np.where(surf >= 0, group[np.maximum(surf, 0)], surf)
        for g in np.unique(group[group != np.arange(len(group))]):
            members = np.flatnonzero(group == g)
            rep[g] = members[np.argmax(counts[members])]
        counts = np.bincount(group, weights=counts, minlength=len(scene.surfaces)).astype(np.int64)
    keep = np.flatnonzero(counts >= max(min_px, 1))
    keep = keep[np.argsort(-counts[keep], kind="stable")]
    lut = np.zeros(len(scene.surfaces) + 1, np.uint16)
    lut[keep] = np.arange(1, len(keep) + 1, dtype=np.uint16)
    labels = lut[np.where(surf >= 0, surf, len(scene.surfaces))]
    planes = geom.planes[rep[keep]].astype(np.float32).reshape(-1, 4)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = cam.rotation, cam.position
    t5 = time.perf_counter()
    if timings is not None:
        for k, v in (("scene", t1 - t0), ("cast", t2 - t1), ("shade", t3 - t2), ("sensor", t4 - t3),
                     ("labels", t5 - t4), ("total", t5 - t0)):
            timings[k] = timings.get(k, 0.0) + v
    return SynthFrame(rgb=rgb, depth=depth, depth_clean=depth_clean, labels=labels, planes=planes,
                      intrinsics=cam.intrinsics, seed=int(seed), normals=shading.normals,
                      part_names=[scene.surfaces[i].name for i in rep[keep]], camera_pose=pose,
                      room_kind=scene.info.get("room", ""), photos=photos)
