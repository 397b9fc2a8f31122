"""Analytic RGB-D scenes for the labeller tests: planes (infinite or rectangles), spheres and cylinders
ray-cast in a few lines of numpy, with exact instance labels and Kinect-like noise σ = b·z²."""
from __future__ import annotations

import numpy as np
import pytest


def pitch(normal, offset, degrees):
    """Rotate the plane n·X + d = 0 about the camera x axis (a camera pitched down by ``degrees``)."""
    a = np.radians(degrees)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return R @ np.asarray(normal, float), float(offset), R


class Scene:
    """Ray-cast scene in the camera frame (OpenCV axes). Label k = k-th planar primitive added; curved ones 0."""

    def __init__(self, width=160, height=120, focal=150.0):
        self.w, self.h, self.f = width, height, focal
        self.K = {"fx": focal, "fy": focal, "cx": (width - 1) / 2, "cy": (height - 1) / 2}
        u, v = np.meshgrid(np.arange(width), np.arange(height))
        self.rays = np.stack([(u - self.K["cx"]) / focal, (v - self.K["cy"]) / focal, np.ones((height, width))], -1)
        self.t = np.full((height, width), np.inf)
        self.labels = np.zeros((height, width), np.uint16)
        self.planes = []

    def _hit(self, t, planar, plane=None):
        hit = np.isfinite(t) & (t > 0.05) & (t < self.t)
        self.t[hit] = t[hit]
        if planar:
            n, d = plane
            if d < 0:
                n, d = -n, -d
            self.planes.append(np.r_[n, d])
            self.labels[hit] = len(self.planes)
        else:
            self.labels[hit] = 0
        return self

    def plane(self, normal, offset, *, center=None, half_extents=None, axes=None):
        """n·X + offset = 0; optionally only the rectangle center ± half_extents along two in-plane axes."""
        n = np.asarray(normal, float)
        n, offset = n / np.linalg.norm(n), offset / np.linalg.norm(n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -offset / (self.rays @ n)
        if center is not None:
            X = self.rays * t[..., None]
            q = X - np.asarray(center, float)
            for ax, half in zip(axes, half_extents):
                t = np.where(np.abs(q @ np.asarray(ax, float)) <= half, t, np.inf)
        return self._hit(t, True, (n, float(offset)))

    def sphere(self, center, radius):
        c = np.asarray(center, float)
        a = (self.rays ** 2).sum(-1)
        b = -2 * (self.rays @ c)
        disc = b * b - 4 * a * (c @ c - radius ** 2)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        return self._hit(np.where(disc > 0, t, np.inf), False)

    def cylinder(self, center, radius, axis=(0, 1, 0), half_length=1.0):
        c, ax = np.asarray(center, float), np.asarray(axis, float) / np.linalg.norm(axis)
        d_perp = self.rays - (self.rays @ ax)[..., None] * ax
        o_perp = -c - (-c @ ax) * ax
        a = (d_perp ** 2).sum(-1)
        b = 2 * (d_perp @ o_perp)
        disc = b * b - 4 * a * (o_perp @ o_perp - radius ** 2)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        along = (self.rays * t[..., None] - c) @ ax
        return self._hit(np.where((disc > 0) & (np.abs(along) <= half_length), t, np.inf), False)

    def render(self, *, noise_per_m=0.0015, seed=0):
        """-> (depth (H, W) float32 m with noise σ = 0.001 + b z², labels (H, W) uint16, planes (K, 4))."""
        rng = np.random.default_rng(seed)
        z = np.where(np.isfinite(self.t), self.t, 0.0)  # rays have z = 1, so t is the depth
        noisy = z + rng.standard_normal(z.shape) * (0.001 + noise_per_m * z * z) * (noise_per_m > 0)
        noisy[z == 0] = 0
        return noisy.astype(np.float32), self.labels.copy(), np.array(self.planes, np.float32).reshape(-1, 4)


@pytest.fixture
def scene():
    return Scene


def best_iou(gt_mask, pred_labels, valid):
    """Highest IoU of a ground-truth mask with any predicted instance, and that instance's id."""
    best, best_id = 0.0, 0
    for k in np.unique(pred_labels[gt_mask & valid]):
        if k == 0:
            continue
        pm = (pred_labels == k) & valid
        inter = (pm & gt_mask & valid).sum()
        iou = inter / ((pm | (gt_mask & valid)).sum())
        if iou > best:
            best, best_id = iou, int(k)
    return best, best_id


@pytest.fixture
def iou_of():
    return best_iou


@pytest.fixture(name="pitch")
def pitch_fixture():
    return pitch
