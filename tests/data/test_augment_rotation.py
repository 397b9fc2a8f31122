"""In-plane rotation (a camera rolled about its optical axis): masks, image, depth and plane equations agree."""
import math
from dataclasses import replace

import numpy as np
import pytest

from planesegnet.data.augment import (Geometry, PlaneSample, augment_sample, sample_geometry, tight_boxes,
                                      warp_sample)

from .test_augment import COLOURS, GEOMETRY_ONLY, scene


def _preimage(geometry: Geometry, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """source coordinates of output points (continuous)"""
    m = geometry.affine()
    inv = np.linalg.inv(m[:, :2])
    pts = np.stack([u - m[0, 2], v - m[1, 2]], axis=-1) @ inv.T
    return pts[..., 0], pts[..., 1]


@pytest.mark.parametrize("angle_deg,mirror", [(25.0, False), (-40.0, True), (90.0, False)])
def test_rotated_masks_are_the_rotated_rectangles(angle_deg, mirror):
    src = scene()
    sx = -1.0 if mirror else 1.0
    geometry = Geometry(sx, 1.0, 160.0 if mirror else 0.0, 0.0, 120, 160, angle=math.radians(angle_deg),
                        cx=80.0, cy=60.0)
    out = warp_sample(src, geometry, min_instance_area_px=1)
    v, u = np.mgrid[0:120, 0:160] + 0.5
    x, y = _preimage(geometry, u, v)
    kept = 0
    for k in range(len(out)):
        # which source rectangle: the plane's colour in the warped image
        colour = np.median(out.image[out.masks[k]], axis=0)
        idx = int(np.argmin([np.abs(colour - c).sum() for c in COLOURS]))
        x1, y1, x2, y2 = src.boxes[idx]
        margin = np.minimum.reduce([x - x1, x2 - x, y - y1, y2 - y])  # > 0 inside the source rectangle
        assert out.masks[k][margin > 1.0].all() and not out.masks[k][margin < -1.0].any()
        assert (out.image[margin > 1.0] == COLOURS[idx]).all()
        assert (out.depth[margin > 1.0] == 1.0 + idx).all()
        kept += 1
    assert kept >= 2
    assert np.array_equal(out.boxes, tight_boxes(out.masks))
    # normals: the mirror negates x, then (x, y) turns by R(angle)
    n = np.array([-0.6 if mirror else 0.6, 0.0])
    expected = geometry.rotation @ n
    assert np.allclose(out.planes[:, :2], expected, atol=1e-6) and np.allclose(out.planes[:, 2:], [-0.8, 1.0])


def _plane_residuals(depth, labels, planes, fx, fy, cx, cy, erode=1):
    """|n·X + d| / z of every pixel with depth, for the plane its label names (labels 1..K, pixels well inside).
    Intrinsics in the renderer's (OpenCV's) convention: pixel (i, j) is the ray through (j, i)."""
    import cv2

    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]].astype(np.float64)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    out = []
    for k in range(1, planes.shape[0] + 1):
        m = cv2.erode((labels == k).astype(np.uint8), np.ones((3, 3), np.uint8), iterations=erode) > 0
        m &= depth > 0
        if m.sum() < 10:
            continue
        n, d = planes[k - 1, :3].astype(np.float64), float(planes[k - 1, 3])
        z = depth[m].astype(np.float64)
        out.append(np.abs(z * (rays[m] @ n) + d) / z)
    return out


@pytest.mark.parametrize("angle_deg,mirror", [(90.0, False), (90.0, True), (-30.0, False)])
def test_rotation_about_the_principal_point_keeps_every_plane_equation(angle_deg, mirror):
    # a synthetic frame with exact depth and planes; rolling the camera about its optical axis must leave
    # n'·X' + d = 0 for every pixel of the warped masks, back-projected with the same intrinsics
    from planesegnet.synth import render_scene

    frame = render_scene(11, 64, 64)
    fx, fy, cx, cy = (frame.intrinsics[k] for k in ("fx", "fy", "cx", "cy"))
    assert (cx, cy) == (32.0, 32.0)
    k = int(frame.labels.max())
    masks = np.stack([frame.labels == i for i in range(1, k + 1)])
    sample = PlaneSample(image=frame.rgb, masks=masks, boxes=tight_boxes(masks), labels=np.ones(k, np.int64),
                         planes=frame.planes[:k].astype(np.float32), depth=frame.depth_clean.astype(np.float32))
    assert max(r.max() for r in _plane_residuals(frame.depth_clean, frame.labels, frame.planes, fx, fy, cx, cy)) \
        < 1e-3  # the frame itself: exact up to float32 depth
    # the principal point (32, 32) in OpenCV's pixel-centre convention is (32.5, 32.5) in augment's continuous one;
    # a mirror u = 65 - x keeps it in place
    geometry = Geometry(-1.0 if mirror else 1.0, 1.0, 65.0 if mirror else 0.0, 0.0, 64, 64,
                        angle=math.radians(angle_deg), cx=32.5, cy=32.5)
    out = warp_sample(sample, geometry)
    labels = np.zeros((64, 64), np.int32)
    for i, m in enumerate(out.masks):
        labels[m] = i + 1
    residuals = _plane_residuals(out.depth, labels, out.planes, fx, fy, cx, cy, erode=2)
    assert len(residuals) >= 3
    # the test can fail: the planes' unturned normals do not fit the turned depth
    unturned = out.planes.copy()
    unturned[:, :2] = unturned[:, :2] @ geometry.rotation.astype(np.float32)  # R^T undone: the same planes
    unturned = _plane_residuals(out.depth, labels, unturned, fx, fy, cx, cy, erode=2)
    assert max(r.max() for r in unturned) > 0.05
    worst = max(r.max() for r in residuals)
    if angle_deg % 90 == 0:  # pixel centres land on pixel centres: exact
        assert worst < 1e-3
    else:
        # nearest-neighbour depth comes from a source pixel up to √2/2 px from the exact preimage: the ray moves
        # by at most that many pixels, so |n·ΔX| / z ≤ (√2/2) / f; against the wrong normal it would be ~|sin|
        assert worst <= math.sqrt(0.5) / min(fx, fy) + 1e-3

def test_rotation_is_drawn_only_when_configured():
    src = scene()
    boxes = src.boxes.astype(float)
    plain = [sample_geometry(np.random.default_rng(s), height=120, width=160, boxes=boxes, input_size=(96, 128),
                             cfg=GEOMETRY_ONLY) for s in range(30)]
    off = replace(GEOMETRY_ONLY, rotate=0.0, rotate_max_deg=45.0)
    assert plain == [sample_geometry(np.random.default_rng(s), height=120, width=160, boxes=boxes,
                                     input_size=(96, 128), cfg=off) for s in range(30)]
    assert all(g.angle == 0.0 for g in plain)
    on = replace(GEOMETRY_ONLY, rotate=0.5, rotate_max_deg=20.0)
    turned = [sample_geometry(np.random.default_rng(s), height=120, width=160, boxes=boxes, input_size=(96, 128),
                              cfg=on) for s in range(30)]
    angles = np.degrees([g.angle for g in turned])
    assert 5 <= np.count_nonzero(angles) <= 25 and np.abs(angles).max() <= 20.0
    for g, p in zip(turned, plain):  # the rotation is drawn after the rest: the axis-aligned part is unchanged
        assert (g.sx, g.sy, g.tx, g.ty) == (p.sx, p.sy, p.tx, p.ty)


@pytest.mark.parametrize("seed", range(12))
def test_augment_with_rotation_keeps_samples_consistent(seed):
    src = scene()
    cfg = replace(GEOMETRY_ONLY, rotate=1.0, rotate_max_deg=35.0)
    out = augment_sample(src, np.random.default_rng(seed), cfg=cfg, input_size=(96, 128), min_instance_area_px=16)
    assert np.array_equal(out.boxes, tight_boxes(out.masks))
    assert set(np.unique(out.depth)).issubset({0.0, 9.0, 1.0, 2.0, 3.0, 4.0})
    # every normal is (±0.6, 0) turned by one angle, |n| stays 1
    assert np.allclose(np.linalg.norm(out.planes[:, :3], axis=1), 1.0, atol=1e-6)
    if len(out):
        assert np.allclose(np.abs(out.planes[:, 0] + 1j * out.planes[:, 1]), 0.6, atol=1e-6)
    x1, y1, x2, y2 = out.content
    assert 0 <= x1 < x2 <= 128 and 0 <= y1 < y2 <= 96
