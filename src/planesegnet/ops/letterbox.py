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


def letterbox_resize(rgb: np.ndarray, input_height: int, input_width: int) -> tuple[np.ndarray, Letterbox]:
    """(H, W, 3) uint8 -> the image resized to (resized_height, resized_width, 3) uint8 (no padding; ``rgb``
    itself when no resizing is needed) and the Letterbox."""
    h, w = rgb.shape[:2]
    lb = Letterbox.fit(h, w, input_height, input_width)
    if (lb.resized_height, lb.resized_width) == (h, w):
        return rgb, lb
    shrink = lb.resized_width < w
    resized = cv2.resize(rgb, (lb.resized_width, lb.resized_height),
                         interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return resized, lb


def letterbox_image(rgb: np.ndarray, input_height: int, input_width: int) -> tuple[np.ndarray, Letterbox]:
    """(H, W, 3) uint8 -> (input_height, input_width, 3) uint8 and the Letterbox; padding is left black here and
    becomes zero after normalisation in ``to_input_tensor`` (it is filled with the mean colour)."""
    resized, lb = letterbox_resize(rgb, input_height, input_width)
    out = np.zeros((input_height, input_width, 3), dtype=np.uint8)
    out[:lb.resized_height, :lb.resized_width] = resized
    return out, lb


def normalisation_lut(mean, std) -> np.ndarray:
    """(1, 256, 3) float32: entry [0, v, c] = (v - mean[c]) / std[c], computed in float32 exactly as torch computes
    ``(x.float() - mean) / std`` (one correctly rounded subtraction and division), so a look-up gives the same
    bits as the arithmetic."""
    v = np.arange(256, dtype=np.float32)[:, None]
    return ((v - np.asarray(mean, dtype=np.float32)) / np.asarray(std, dtype=np.float32)).reshape(1, 256, 3)


def normalise_into(out: np.ndarray, image: np.ndarray, lb: Letterbox, lut: np.ndarray, *, layout: str) -> None:
    """Write the normalised resized region of one letterboxed uint8 ``image`` (Hin, Win, 3) into ``out`` (zeros:
    the padding stays exactly 0 = the mean colour): ``out`` is (Hin, Win, 3) for layout "nhwc", (3, Hin, Win)
    for "nchw". One cv2.LUT pass over the pixels (~4x cheaper than float arithmetic on the whole input)."""
    rh, rw = lb.resized_height, lb.resized_width
    values = cv2.LUT(np.ascontiguousarray(image[:rh, :rw]), lut)  # (rh, rw, 3) float32
    if layout == "nhwc":
        out[:rh, :rw] = values
    else:
        out[:, :rh, :rw] = values.transpose(2, 0, 1)


def to_input_tensor(images, lbs, mean, std, *, size=None, channels_last: bool = True) -> torch.Tensor:
    """uint8 images, each letterboxed (B, H, W, 3) or only resized (``letterbox_resize``; then ``size`` = (H, W)
    of the input) -> (B, 3, H, W) float normalised; the padding is set to exactly 0 (mean).

    channels_last (the torch runtime's layout) is a view of an NHWC array, no copy; channels_last=False gives a
    dense NCHW tensor (what onnxruntime reads). Same values either way, bit for bit those of
    ``(x.float() - mean) / std`` (``normalisation_lut``)."""
    h, w = size if size is not None else images.shape[1:3]
    lut = normalisation_lut(mean, std)
    layout = "nhwc" if channels_last else "nchw"
    out = np.zeros((len(lbs), h, w, 3) if channels_last else (len(lbs), 3, h, w), dtype=np.float32)
    for i, (image, lb) in enumerate(zip(images, lbs)):
        normalise_into(out[i], image, lb, lut, layout=layout)
    x = torch.from_numpy(out)
    return x.permute(0, 3, 1, 2) if channels_last else x  # channels_last: NHWC strides
