"""Letterboxing an image to the network input and mapping results back, exactly."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch


@dataclass(frozen=True)
class Letterbox:
    """How an (height × width) image was placed in the (input_height × input_width) network input:
    resized to (resized_height × resized_width) at the top-left, the rest padded with the mean colour.
    An original pixel centre x + 0.5 sits at input coordinate (x + 0.5) · scale_x."""
    height: int
    width: int
    input_height: int
    input_width: int
    resized_height: int
    resized_width: int

    @classmethod
    def fit(cls, height: int, width: int, input_height: int, input_width: int) -> "Letterbox":
        s = min(input_width / width, input_height / height)
        rw = min(input_width, max(1, int(round(width * s))))
        rh = min(input_height, max(1, int(round(height * s))))
        return cls(height, width, input_height, input_width, rh, rw)

    @property
    def scale_x(self) -> float:
        return self.resized_width / self.width

    @property
    def scale_y(self) -> float:
        return self.resized_height / self.height

    def boxes_to_image(self, boxes: torch.Tensor) -> torch.Tensor:
        """(N, 4) xyxy input pixels -> original image pixels, clipped to the image."""
        scale = boxes.new_tensor([self.scale_x, self.scale_y, self.scale_x, self.scale_y])
        out = boxes / scale
        out[:, 0::2] = out[:, 0::2].clamp(0, self.width)
        out[:, 1::2] = out[:, 1::2].clamp(0, self.height)
        return out

    def boxes_to_input(self, boxes: torch.Tensor) -> torch.Tensor:
        scale = boxes.new_tensor([self.scale_x, self.scale_y, self.scale_x, self.scale_y])
        return boxes * scale


def letterbox_image(rgb: np.ndarray, input_height: int, input_width: int) -> tuple[np.ndarray, Letterbox]:
    """(H, W, 3) uint8 -> (input_height, input_width, 3) uint8 and the Letterbox; padding is left black here and
    becomes zero after normalisation in ``to_input_tensor`` (it is filled with the mean colour)."""
    h, w = rgb.shape[:2]
    lb = Letterbox.fit(h, w, input_height, input_width)
    if (lb.resized_height, lb.resized_width) == (h, w):
        resized = rgb
    else:
        shrink = lb.resized_width < w
        resized = cv2.resize(rgb, (lb.resized_width, lb.resized_height),
                             interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    out = np.zeros((input_height, input_width, 3), dtype=np.uint8)
    out[:lb.resized_height, :lb.resized_width] = resized
    return out, lb


def to_input_tensor(images: np.ndarray, lbs, mean, std) -> torch.Tensor:
    """(B, H, W, 3) uint8 letterboxed -> (B, 3, H, W) float normalised; the padding is set to exactly 0 (mean)."""
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
    x = (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)
    for i, lb in enumerate(lbs):
        x[i, :, lb.resized_height:, :] = 0
        x[i, :, :, lb.resized_width:] = 0
    return x.contiguous(memory_format=torch.channels_last)
