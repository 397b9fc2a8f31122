"""Batches of training items: stacked images and one typed ``Targets`` per image (never packed into columns)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import torch

from .coco import SkippedItem, TrainItem


@dataclass(frozen=True)
class Targets:
    """Ground truth of one image at network-input resolution. G = number of planes, H × W = input size.

    boxes (G, 4) float32 xyxy input pixels (tight boxes of the masks); labels (G,) int64 in 1..C;
    masks (G, H, W) bool; planes (G, 4) float32 [nx, ny, nz, d] (NaN rows where unknown); ignore (H, W) bool, the
    image's ignore regions (iscrowd), or None where it has none; mask_ignore (H, W) bool, the ignore pixels of the
    mask loss where they differ from ``ignore`` (kinds of region that are background for masks), else None.
    """
    boxes: torch.Tensor
    labels: torch.Tensor
    masks: torch.Tensor
    planes: torch.Tensor
    ignore: Optional[torch.Tensor] = None
    mask_ignore: Optional[torch.Tensor] = None

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def _map(self, fn) -> "Targets":
        return Targets(*(None if t is None else fn(t) for t in (self.boxes, self.labels, self.masks, self.planes,
                                                                 self.ignore, self.mask_ignore)))

    def to(self, device, non_blocking: bool = False) -> "Targets":
        return self._map(lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> "Targets":
        return self._map(lambda t: t.pin_memory())


@dataclass
class Batch:
    """images (B, 3, H, W) float32 normalised, channels_last; targets: B Targets; skipped: messages of the items
    left out because their image could not be read (the batch is that much smaller)."""
    images: torch.Tensor
    targets: list
    image_ids: list
    skipped: list = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def to(self, device, non_blocking: bool = False) -> "Batch":
        return Batch(self.images.to(device, non_blocking=non_blocking),
                     [t.to(device, non_blocking=non_blocking) for t in self.targets], self.image_ids, self.skipped)

    def pin_memory(self) -> "Batch":
        # DataLoader(pin_memory=True) calls this on custom batch types
        return Batch(self.images.pin_memory(), [t.pin_memory() for t in self.targets], self.image_ids, self.skipped)


def collate(items: Sequence[Union[TrainItem, SkippedItem]], *, input_size: Optional[tuple[int, int]] = None
            ) -> Batch:
    """TrainItems -> Batch; SkippedItems are left out and listed in ``Batch.skipped``. ``input_size`` (H, W) gives
    the shape of an empty batch (every item skipped)."""
    kept = [it for it in items if isinstance(it, TrainItem)]
    skipped = [f"{it.file_name}: {it.message}" for it in items if isinstance(it, SkippedItem)]
    if kept:
        images = torch.stack([it.image for it in kept])
    else:
        h, w = input_size if input_size is not None else (0, 0)
        images = torch.zeros((0, 3, h, w))
    return Batch(images=images.contiguous(memory_format=torch.channels_last),
                 targets=[Targets(it.boxes, it.labels, it.masks, it.planes, it.ignore, it.mask_ignore)
                          for it in kept],
                 image_ids=[it.image_id for it in kept], skipped=skipped)
