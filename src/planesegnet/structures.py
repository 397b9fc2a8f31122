"""One typed container for plane instances, used by prediction, evaluation and the labeller alike."""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Optional, Union

import numpy as np
import torch

Index = Union[int, slice, torch.Tensor, np.ndarray, list]


def _as_tensor(x, dtype=None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x if dtype is None else x.to(dtype)
    return torch.as_tensor(np.asarray(x), dtype=dtype)


@dataclass(frozen=True)
class Planes:
    """Plane instances of one image.

    Fields (N = number of planes, H×W = image size):
        masks:        (N, H, W) bool
        boxes:        (N, 4) float32, x1 y1 x2 y2 in pixels
        scores:       (N,) float32 (1.0 for ground truth)
        planes:       optional (N, 4) float32, [nx, ny, nz, d] in the camera frame with n·X + d = 0
        coefficients: optional (N, k) float32 mask coefficients (prediction only)

    Index with an int, a slice, an index tensor or a boolean mask: ``planes[planes.scores > 0.5]``.
    """

    masks: torch.Tensor
    boxes: torch.Tensor
    scores: torch.Tensor
    planes: Optional[torch.Tensor] = None
    coefficients: Optional[torch.Tensor] = None

    def __post_init__(self):
        object.__setattr__(self, "masks", _as_tensor(self.masks, torch.bool))
        object.__setattr__(self, "boxes", _as_tensor(self.boxes, torch.float32).reshape(-1, 4))
        object.__setattr__(self, "scores", _as_tensor(self.scores, torch.float32).reshape(-1))
        if self.planes is not None:
            object.__setattr__(self, "planes", _as_tensor(self.planes, torch.float32).reshape(-1, 4))
        if self.coefficients is not None:
            object.__setattr__(self, "coefficients", _as_tensor(self.coefficients, torch.float32))
        n = self.masks.shape[0]
        if self.masks.dim() != 3:
            raise ValueError(f"Planes.masks must be (N, H, W), got {tuple(self.masks.shape)}")
        for name in ("boxes", "scores", "planes", "coefficients"):
            value = getattr(self, name)
            if value is not None and value.shape[0] != n:
                raise ValueError(f"Planes.{name} has {value.shape[0]} rows but there are {n} masks")

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls, height: int, width: int, *, with_planes: bool = False) -> "Planes":
        return cls(
            masks=torch.zeros((0, height, width), dtype=torch.bool),
            boxes=torch.zeros((0, 4)),
            scores=torch.zeros((0,)),
            planes=torch.zeros((0, 4)) if with_planes else None,
        )

    @classmethod
    def from_masks(cls, masks, scores=None, planes=None) -> "Planes":
        """Build from boolean masks; boxes are the tight pixel boxes (x2, y2 exclusive)."""
        masks = _as_tensor(masks, torch.bool)
        n = masks.shape[0]
        scores = torch.ones(n) if scores is None else scores
        return cls(masks=masks, boxes=masks_to_boxes(masks), scores=scores, planes=planes)

    @classmethod
    def from_label_map(cls, labels, planes=None) -> "Planes":
        """Instances k = 1..max of a uint16 label map (0 = non-planar); empty ids are dropped."""
        labels = np.asarray(labels)
        ids = [k for k in np.unique(labels) if k != 0]
        masks = np.stack([labels == k for k in ids]) if ids else np.zeros((0,) + labels.shape, bool)
        if planes is not None:
            planes = np.asarray(planes, dtype=np.float32)[[k - 1 for k in ids]] if ids else np.zeros((0, 4))
        return cls.from_masks(masks, planes=planes)

    # ------------------------------------------------------------------ container protocol
    def __len__(self) -> int:
        return int(self.masks.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W)"""
        return int(self.masks.shape[1]), int(self.masks.shape[2])

    def __getitem__(self, index: Index) -> "Planes":
        if isinstance(index, int):
            index = slice(index, index + 1) if index != -1 else slice(-1, None)
        if isinstance(index, (np.ndarray, list)):
            index = torch.as_tensor(np.asarray(index))
        values = {}
        for f in fields(self):
            value = getattr(self, f.name)
            values[f.name] = None if value is None else value[index]
        return Planes(**values)

    def to(self, device) -> "Planes":
        return replace(self, **{f.name: getattr(self, f.name).to(device)
                                for f in fields(self) if getattr(self, f.name) is not None})

    def sorted(self) -> "Planes":
        """Copy sorted by descending score."""
        return self[torch.argsort(self.scores, descending=True, stable=True)]

    @property
    def areas(self) -> torch.Tensor:
        """(N,) number of mask pixels."""
        return self.masks.flatten(1).sum(1)

    def to_label_map(self) -> np.ndarray:
        """(H, W) uint16: each pixel holds 1 + index of the highest-scoring mask covering it, 0 elsewhere."""
        h, w = self.image_size
        labels = np.zeros((h, w), dtype=np.uint16)
        if len(self) == 0:
            return labels
        order = torch.argsort(self.scores, descending=True, stable=True)
        masks = self.masks.cpu().numpy()
        # paint lowest score first so the highest-scoring mask wins where masks overlap
        for i in reversed(order.tolist()):
            labels[masks[i]] = i + 1
        return labels

    def __repr__(self) -> str:
        h, w = self.image_size
        extra = ", with planes" if self.planes is not None else ""
        return f"Planes(n={len(self)}, image={w}x{h}{extra})"


def masks_to_boxes(masks: torch.Tensor) -> torch.Tensor:
    """(N, H, W) bool -> (N, 4) float xyxy tight boxes, x2/y2 exclusive; all-zero masks give zeros."""
    n = masks.shape[0]
    if n == 0:
        return torch.zeros((0, 4))
    rows = masks.any(2)  # (N, H)
    cols = masks.any(1)  # (N, W)
    h, w = masks.shape[1:]
    ar_h = torch.arange(h)
    ar_w = torch.arange(w)
    big = torch.tensor(1 << 30)
    y1 = torch.where(rows, ar_h, big).min(1).values
    y2 = torch.where(rows, ar_h, -1).max(1).values + 1
    x1 = torch.where(cols, ar_w, big).min(1).values
    x2 = torch.where(cols, ar_w, -1).max(1).values + 1
    boxes = torch.stack([x1, y1, x2, y2], 1).float()
    boxes[~rows.any(1)] = 0
    return boxes
