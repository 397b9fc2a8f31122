"""Tiny procedural plane datasets for the training tests (and the training benchmark's fallback): a few convex
quadrilaterals with distinct colours and stripes on a noisy background, written as a COCO plane file.

Masks come from the final label map (later planes occlude earlier ones), so they never overlap, as the labeller's.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from planesegnet.data.coco import write_plane_annotations
from planesegnet.utils.io import write_image_atomic


def toy_scene(rng: np.random.Generator, *, width: int, height: int, planes: tuple[int, int] = (1, 4),
              min_side_frac: float = 0.3, layout: str = "random") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> rgb (H, W, 3) uint8, masks (N, H, W) bool, planes (N, 4) float32 (made-up unit normals, d > 0).

    layout "random": quadrilaterals anywhere (they occlude each other); "columns": one per vertical strip of the
    image, so they never touch (an easy set for overfitting tests)."""
    rgb = rng.integers(40, 90, size=(height, width, 3)).astype(np.uint8)
    labels = np.zeros((height, width), np.int32)
    n = int(rng.integers(planes[0], planes[1] + 1))
    for k in range(1, n + 1):
        if layout == "columns":
            strip = width / n
            w = rng.uniform(0.6, 0.8) * strip
            h = rng.uniform(0.5, 0.9) * height
            x0 = (k - 1) * strip + rng.uniform(0.1 * strip, strip - w - 0.1 * strip)
            y0 = rng.uniform(0.05 * height, 0.95 * height - h)
        else:
            w = rng.uniform(min_side_frac, 0.7) * width
            h = rng.uniform(min_side_frac, 0.7) * height
            x0 = rng.uniform(0, width - w)
            y0 = rng.uniform(0, height - h)
        jitter = rng.uniform(-0.12, 0.12, size=(4, 2)) * [w, h] * (0.5 if layout == "columns" else 1.0)
        quad = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]]) + jitter
        region = np.zeros((height, width), np.uint8)
        cv2.fillConvexPoly(region, np.round(quad * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
        labels[region > 0] = k
        colour = rng.integers(110, 255, size=3)
        period = int(rng.integers(4, 12))
        yy, xx = np.mgrid[0:height, 0:width]
        stripes = (((xx + yy * rng.integers(0, 2)) // period) % 2).astype(np.float32)
        texture = colour[None, None, :] * (0.8 + 0.2 * stripes[..., None])
        rgb[region > 0] = np.clip(texture[region > 0], 0, 255).astype(np.uint8)
    ids = [k for k in range(1, n + 1) if (labels == k).sum() >= 30]
    masks = np.stack([labels == k for k in ids]) if ids else np.zeros((0, height, width), bool)
    normals = rng.normal(size=(len(ids), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    plane_params = np.concatenate([normals, rng.uniform(0.5, 3.0, size=(len(ids), 1))], axis=1).astype(np.float32)
    return rgb, masks, plane_params


def write_toy_dataset(out_dir, *, count: int, seed: int = 0, width: int = 128, height: int = 96,
                      planes: tuple[int, int] = (1, 4), empty: tuple = (), layout: str = "random") -> Path:
    """Write DIR/rgb/<stem>.png and DIR/annotations.json (planeseg synth's layout); images whose index is in
    ``empty`` have no planes. Returns DIR."""
    out = Path(out_dir)
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    images, masks, params = [], [], []
    for i in range(count):
        rgb, m, p = toy_scene(rng, width=width, height=height, planes=(0, 0) if i in empty else planes,
                              layout=layout)
        name = f"rgb/{i:06d}.png"
        write_image_atomic(out / name, rgb)
        images.append({"id": i + 1, "file_name": name, "width": width, "height": height})
        masks.append(m)
        params.append(p)
    write_plane_annotations(out / "annotations.json", images, masks, planes=params)
    return out


#: a tiny PlaneSegNet-Lite for tests: 128 × 96 input, 32-channel FPN / ProtoNet / head
TINY_MODEL = ["model.input.width=128", "model.input.height=96", "model.fpn.channels=32",
              "model.protonet.channels=32", "model.head.channels=32"]


def tiny_config(data, out, *extra, pretrained: str = "null"):
    """load_config of the tiny lite model training on ``data`` into ``out`` (one process, no workers, no warm-up
    so that a few steps move the weights); ``extra``: more key=value overrides."""
    from planesegnet.config import load_config

    return load_config("planesegnet_lite", [f"model.backbone.pretrained={pretrained}", *TINY_MODEL,
                                            f"train.data={data}", f"train.out={out}", "train.workers=0",
                                            "train.warmup_iters=0", "train.device=cpu", "train.tensorboard=false",
                                            *extra])
