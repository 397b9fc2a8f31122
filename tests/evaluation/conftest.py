"""Builders for tiny hand-made COCO ground truth and results (masks are rectangles or given arrays)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planesegnet.utils import rle


def rect_mask(height: int, width: int, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    """(H, W) bool, True on rows y0:y1 and columns x0:x1."""
    mask = np.zeros((height, width), dtype=bool)
    mask[y0:y1, x0:x1] = True
    return mask


def tight_bbox(mask: np.ndarray) -> list[float]:
    ys, xs = np.nonzero(mask)
    return [float(xs.min()), float(ys.min()), float(xs.max() + 1 - xs.min()), float(ys.max() + 1 - ys.min())]


def annotation(image_id: int, mask: np.ndarray, **extra) -> dict:
    return {"image_id": image_id, "category_id": 1, "segmentation": rle.encode(mask), "bbox": tight_bbox(mask),
            "area": int(mask.sum()), "iscrowd": 0, **extra}


def result(image_id: int, mask: np.ndarray, score: float) -> dict:
    return {"image_id": image_id, "category_id": 1, "segmentation": rle.encode(mask), "bbox": tight_bbox(mask),
            "score": score}


def dataset(images, annotations) -> dict:
    """images: [(id, height, width)]"""
    return {"images": [{"id": i, "file_name": f"rgb/{i:03d}.png", "height": h, "width": w} for i, h, w in images],
            "categories": [{"id": 1, "name": "plane"}],
            "annotations": [dict(a, id=k + 1) for k, a in enumerate(annotations)]}


@pytest.fixture
def coco():
    return SimpleNamespace(rect_mask=rect_mask, tight_bbox=tight_bbox, annotation=annotation, result=result,
                           dataset=dataset)
