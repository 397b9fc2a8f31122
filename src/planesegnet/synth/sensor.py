"""Sensor models: a structured-light (Kinect-like) depth camera and a consumer RGB camera.

Depth noise is applied in disparity space, which is where a structured-light sensor measures: with
disparity δ = f·b / z and noise σ_δ, depth noise is σ_z ≈ z² σ_δ / (f·b), about 1.5 mm·z² for a Kinect
(f ≈ 580 px at 640 px width, b = 7.5 cm, σ_δ ≈ 0.07 px), and quantising δ to 1/8 px gives the familiar
depth steps that grow with z². Holes come from grazing angles, the projector's occlusion shadow beside
foreground objects, depth edges, dark / glossy materials, random blobs and speckle, and the range limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .textures import NoiseBank

_NATIVE_WIDTH = 640.0  # disparity quantisation happens at the sensor's native resolution


@dataclass
class DepthSensor:
    baseline_m: float = 0.075
    disparity_sigma_px: float = 0.07
    correlated_sigma_px: float = 0.03
    subpixel: float = 8.0  # disparity steps per pixel; 0 = no quantisation (time-of-flight like)
    projector_side: int = 1  # +1: projector right of the camera
    shadow_drop: float = 0.9
    grazing_start_deg: float = 76.0
    edge_drop: float = 0.6
    edge_radius_px: int = 1
    speckle: float = 0.002
    blob_threshold: float = 2.2
    min_range_m: float = 0.45
    max_range_m: float = 8.0

    @classmethod
    def random(cls, rng: np.random.Generator) -> "DepthSensor":
        return cls(
            baseline_m=rng.uniform(0.05, 0.08),
            disparity_sigma_px=rng.uniform(0.03, 0.12),
            correlated_sigma_px=rng.uniform(0.0, 0.05),
            subpixel=float(rng.choice([0.0, 8.0, 8.0, 16.0])),
            projector_side=int(rng.choice([-1, 1])),
            shadow_drop=rng.uniform(0.6, 1.0),
            grazing_start_deg=rng.uniform(76.0, 84.0),
            edge_drop=rng.uniform(0.2, 0.9),
            edge_radius_px=int(rng.choice([0, 1, 1, 2])),
            speckle=rng.uniform(0.0, 0.006),
            blob_threshold=rng.uniform(2.6, 4.5),
            min_range_m=rng.uniform(0.35, 0.55),
            max_range_m=rng.uniform(7.0, 8.5),
        )

    def apply(self, depth: np.ndarray, normals: np.ndarray, ir_dropout: np.ndarray, *, fx: float, cx: float,
              cy: float, fy: float, rng: np.random.Generator, bank: NoiseBank) -> np.ndarray:
        """Clean depth (H, W) metres (0 = no surface), camera-frame normals (H, W, 3), per-pixel material
        dropout probability (H, W) -> noisy depth (H, W) float32 metres, 0 = missing."""
        H, W = depth.shape
        valid = depth > 0
        z = np.where(valid, depth, 1.0).astype(np.float32)
        scale = _NATIVE_WIDTH / W  # this image's pixels -> native sensor pixels
        fb = fx * scale * self.baseline_m
        disp = fb / z
        disp = disp + rng.standard_normal((H, W), dtype=np.float32) * self.disparity_sigma_px
        if self.correlated_sigma_px > 0:
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            disp += self.correlated_sigma_px * bank.sample(0, xx * (scale / 6.0) + 17.0, yy * (scale / 6.0) + 5.0)
        if self.subpixel > 0:
            disp = np.round(disp * self.subpixel) / self.subpixel
        noisy = np.where(disp > 1e-3, fb / np.maximum(disp, 1e-3), 0.0).astype(np.float32)

        drop = ~valid | (depth < self.min_range_m) | (depth > self.max_range_m)
        # grazing angles: the projected pattern smears out
        x_t = ((np.arange(W, dtype=np.float32) - cx) / fx)[None, :]
        y_t = ((np.arange(H, dtype=np.float32) - cy) / fy)[:, None]
        norm = np.sqrt(x_t * x_t + y_t * y_t + 1.0)
        cos_view = np.abs(normals[..., 0] * x_t + normals[..., 1] * y_t + normals[..., 2]) / norm
        angle = np.degrees(np.arccos(np.clip(cos_view, 0.0, 1.0)))
        p_graze = np.clip((angle - self.grazing_start_deg) / 6.0, 0.0, 1.0)
        drop |= rng.random((H, W), dtype=np.float32) < p_graze
        # projector occlusion shadow: the projector cannot see background just beside a nearer object
        col = np.arange(W, dtype=np.float32)[None, :]
        xp = col - self.projector_side * (fb / scale) / z  # column of each point as seen by the projector
        if self.projector_side > 0:
            reach = np.minimum.accumulate(xp[:, ::-1], axis=1)[:, ::-1]
            ahead = np.concatenate([reach[:, 1:], np.full((H, 1), np.inf, np.float32)], axis=1)
            shadow = xp >= ahead - 0.05
        else:
            reach = np.maximum.accumulate(xp, axis=1)
            behind = np.concatenate([np.full((H, 1), -np.inf, np.float32), reach[:, :-1]], axis=1)
            shadow = xp <= behind + 0.05
        drop |= shadow & (rng.random((H, W), dtype=np.float32) < self.shadow_drop)
        # depth discontinuities: mixed pixels are invalidated by the sensor's own filtering
        rel = np.zeros((H, W), bool)
        jump_x = np.abs(np.diff(z, axis=1)) > 0.04 * np.minimum(z[:, 1:], z[:, :-1])
        jump_y = np.abs(np.diff(z, axis=0)) > 0.04 * np.minimum(z[1:, :], z[:-1, :])
        rel[:, 1:] |= jump_x
        rel[:, :-1] |= jump_x
        rel[1:, :] |= jump_y
        rel[:-1, :] |= jump_y
        if self.edge_radius_px > 0:
            k = 2 * self.edge_radius_px + 1
            rel = cv2.dilate(rel.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
        drop |= rel & (rng.random((H, W), dtype=np.float32) < self.edge_drop)
        # dark or glossy materials return patchy depth
        if ir_dropout.max() > 0:
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            patch = 0.5 + 0.25 * bank.sample(1, xx * (scale / 4.0) + 91.0, yy * (scale / 4.0) + 33.0)
            drop |= patch < ir_dropout
        # random blobs (IR interference, sunlight) and speckle
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        blobs = bank.sample(1, xx * (scale / 5.0) + 151.0, yy * (scale / 5.0) + 77.0)
        drop |= blobs > self.blob_threshold
        if self.speckle > 0:
            drop |= rng.random((H, W), dtype=np.float32) < self.speckle
        noisy[drop] = 0.0
        return noisy


@dataclass
class ColorCamera:
    exposure: float = 0.9  # 97th-percentile luminance maps to this
    white_balance: tuple = (1.0, 1.0, 1.0)
    vignetting: float = 0.2
    blur_sigma_px: float = 0.5
    noise_sigma: float = 1.5 / 255
    gamma: float = 2.2

    @classmethod
    def random(cls, rng: np.random.Generator) -> "ColorCamera":
        return cls(
            exposure=rng.uniform(0.7, 1.1),
            white_balance=tuple(1.0 + rng.normal(0.0, 0.04, 3)),
            vignetting=rng.uniform(0.0, 0.35),
            blur_sigma_px=rng.uniform(0.3, 0.9),
            noise_sigma=rng.uniform(0.5, 4.0) / 255,
            gamma=rng.uniform(2.0, 2.4),
        )

    def apply(self, linear_rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) float32 linear radiance -> (H, W, 3) uint8 sRGB-like image."""
        H, W, _ = linear_rgb.shape
        lum = linear_rgb[::3, ::3] @ np.array([0.2126, 0.7152, 0.0722], np.float32)
        key = float(np.percentile(lum, 97)) + 1e-6
        img = linear_rgb * (self.exposure / key)
        img = img * np.asarray(self.white_balance, np.float32)[None, None, :]
        if self.vignetting > 0:
            yy = (np.arange(H, dtype=np.float32) - H / 2) / (H / 2)
            xx = (np.arange(W, dtype=np.float32) - W / 2) / (W / 2)
            r2 = (xx[None, :] ** 2 + yy[:, None] ** 2) / 2.0
            img = img * (1.0 - self.vignetting * r2)[..., None]
        img = np.power(np.clip(img, 0.0, 1.0), 1.0 / self.gamma, dtype=np.float32)
        if self.blur_sigma_px > 0.25:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        noise = rng.standard_normal(img.shape, dtype=np.float32) * self.noise_sigma
        img = img + noise * (0.5 + np.sqrt(img))
        return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
