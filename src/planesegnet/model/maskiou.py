"""YOLACT++'s mask re-scoring head: predicts the IoU of a detection's mask with the plane it found, from the mask
alone, so that the final score (class probability × predicted IoU) ranks good masks above good boxes with bad
masks.

YOLACT++ runs a small FCN on each full-resolution mask. Here the mask is first resampled inside its box to a
fixed S × S grid (``crop_resample``): the head then costs the same for a floor and a picture frame, ~1 MFLOP per
detection at S = 32, and it sees the mask's shape at a resolution that does not depend on the plane's size.
The box's aspect ratio and size, which that resampling hides, are two more inputs of the last layer.

Training (losses.maskiou_loss): the input is the *detached* predicted mask of a positive anchor (cropped by its
ground-truth box, as the mask loss crops it), the target the IoU of that binarised mask with the ground truth at
prototype resolution. The gradient reaches only this head.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def crop_resample(probs: torch.Tensor, boxes: torch.Tensor, *, size: int = 32) -> torch.Tensor:
    """Each mask resampled inside its box to size × size (bilinear, samples at the centres of a size × size grid
    over the box; outside the mask grid counts as 0).

    probs (N, Hp, Wp) in [0, 1], boxes (N, 4) xyxy in the masks' pixel units -> (N, 1, size, size).
    """
    n, hp, wp = probs.shape
    if n == 0:
        return probs.new_zeros((0, 1, size, size))
    t = (torch.arange(size, device=probs.device, dtype=probs.dtype) + 0.5) / size  # (S,) in (0, 1)
    x = boxes[:, 0:1] + (boxes[:, 2:3] - boxes[:, 0:1]) * t[None]  # (N, S) pixel coordinates
    y = boxes[:, 1:2] + (boxes[:, 3:4] - boxes[:, 1:2]) * t[None]
    # pixel coordinate c (pixel i covers [i, i+1)) -> grid_sample's [-1, 1] with align_corners=False: 2c/W - 1
    gx = (2.0 * x / wp - 1.0)[:, None, :].expand(n, size, size)
    gy = (2.0 * y / hp - 1.0)[:, :, None].expand(n, size, size)
    grid = torch.stack([gx, gy], dim=-1)  # (N, S, S, 2)
    return F.grid_sample(probs[:, None], grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def box_shape_features(boxes: torch.Tensor, grid_size: tuple[int, int]) -> torch.Tensor:
    """(N, 4) xyxy in prototype pixels -> (N, 2): log aspect ratio (w / h) and log of the box's share of the grid."""
    hp, wp = grid_size
    w = (boxes[:, 2] - boxes[:, 0]).clamp(min=1e-3)
    h = (boxes[:, 3] - boxes[:, 1]).clamp(min=1e-3)
    return torch.stack([torch.log(w / h), torch.log(w * h / float(hp * wp))], dim=1)


class MaskIoUHead(nn.Module):
    """Resampled mask (N, 1, S, S) + box features (N, 2) -> predicted mask IoU (N,) in [0, 1].

    Three 3×3 stride-2 convs (16, 32, 64 channels, ReLU), global max pooling, a linear layer over the pooled
    features and the two box features, sigmoid.
    """

    def __init__(self, *, size: int = 32, channels: tuple = (16, 32, 64)):
        super().__init__()
        self.size = size
        layers, c = [], 1
        for out in channels:
            layers += [nn.Conv2d(c, out, 3, stride=2, padding=1), nn.ReLU(inplace=True)]
            c = out
        self.convs = nn.Sequential(*layers)
        self.fc = nn.Linear(c + 2, 1)

    def forward(self, masks: torch.Tensor, box_features: torch.Tensor) -> torch.Tensor:
        x = self.convs(masks).amax(dim=(2, 3))  # (N, C)
        return torch.sigmoid(self.fc(torch.cat([x, box_features.to(x.dtype)], dim=1))).squeeze(1)

    def inputs(self, logits: torch.Tensor, boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What the head reads for masks σ(logits) (N, Hp, Wp) cropped by boxes (N, 4) in prototype pixels: the
        resampled crops (N, 1, S, S) and the box-shape features (N, 2)."""
        probs = torch.sigmoid(logits.float())
        return (crop_resample(probs, boxes.float(), size=self.size),
                box_shape_features(boxes.float(), probs.shape[1:]))

    def score(self, logits: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """Predicted IoU of masks σ(logits) (N, Hp, Wp) cropped by boxes (N, 4) in prototype pixels -> (N,)."""
        return self(*self.inputs(logits, boxes))
