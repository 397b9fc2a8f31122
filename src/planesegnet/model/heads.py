"""ProtoNet, the shared prediction head, and YOLACT's auxiliary semantic head."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv_tower(in_channels: int, channels: int, num_convs: int) -> tuple[nn.Sequential, int]:
    """``num_convs`` × (3×3 conv + ReLU) -> (the Sequential, its output channels); empty for 0 convs."""
    layers = []
    c = in_channels
    for _ in range(num_convs):
        layers += [nn.Conv2d(c, channels, 3, padding=1), nn.ReLU(inplace=True)]
        c = channels
    return nn.Sequential(*layers), c


class ProtoNet(nn.Module):
    """P3 -> k prototype masks (ReLU), at stride 8, or 4 with ``upsample`` (YOLACT: 3 convs, ×2, 1 conv, 1×1 to k).

    ``post_channels``: width of the stride-4 3×3 conv after the upsampling (default ``channels``, as YOLACT). A
    narrower one is preceded by a 1×1 reduction at stride 8 (``reduce``), so the upsampling and the stride-4 conv
    both run at the narrow width: at 48 of 96 channels the stride-4 part costs a quarter of the FLOPs.

    ``skip_channels``: the channels of the backbone's stride-4 features C2; a 1×1 conv (``skip``) projects them to
    the upsampled width and adds them before the stride-4 conv, so the prototypes see the image at stride 4 and not
    only P3 upsampled. It starts at zero (weights and bias): the network's outputs are unchanged until it learns.

    forward: (B, C, H3, W3)[, C2 (B, skip_channels, H2, W2)] -> (B, Hp, Wp, k)   (channels last: rows of P in
    M = σ(P Cᵀ)); Hp, Wp = 2·H3, 2·W3 with upsample (C2, ⌈H/4⌉ a row or column fewer for some sizes, is padded)
    """

    def __init__(self, in_channels: int, *, channels: int = 256, num_convs: int = 3, num_prototypes: int = 32,
                 upsample: bool = True, post_channels: int | None = None, skip_channels: int | None = None):
        super().__init__()
        self.pre, c = conv_tower(in_channels, channels, num_convs)
        self.upsample = upsample
        post_channels = channels if post_channels is None else post_channels
        self.reduce = None
        if upsample and post_channels != c:
            self.reduce = nn.Sequential(nn.Conv2d(c, post_channels, 1), nn.ReLU(inplace=True))
        self.post = nn.Sequential(nn.Conv2d(post_channels, post_channels, 3, padding=1),
                                  nn.ReLU(inplace=True)) if upsample else None
        self.project = nn.Conv2d(post_channels if upsample else c, num_prototypes, 1)
        self.stride_factor = 2 if upsample else 1
        self.skip = None
        if skip_channels is not None:
            if not upsample:
                raise ValueError("protonet.skip_c2 needs protonet.upsample: the stride-4 features join the "
                                 "upsampled ones")
            self.skip = nn.Conv2d(skip_channels, post_channels, 1)
            self.zero_skip()

    def zero_skip(self) -> None:
        """Start the C2 projection at zero, so that the prototypes are those of P3 alone."""
        nn.init.zeros_(self.skip.weight)
        nn.init.zeros_(self.skip.bias)

    def forward(self, p3: torch.Tensor, c2: torch.Tensor | None = None) -> torch.Tensor:
        x = self.pre(p3)
        if self.upsample:
            if self.reduce is not None:
                x = self.reduce(x)
            x = F.interpolate(x, size=(x.shape[-2] * 2, x.shape[-1] * 2), mode="bilinear", align_corners=False)
            if self.skip is not None:
                if c2 is None:
                    raise ValueError("this ProtoNet has a C2 skip (protonet.skip_c2): pass the backbone's C2")
                s = self.skip(c2)
                pad_h, pad_w = x.shape[-2] - s.shape[-2], x.shape[-1] - s.shape[-1]
                if pad_h or pad_w:  # ⌈H/4⌉ can be one less than 2·⌈H/8⌉
                    s = F.pad(s, (0, pad_w, 0, pad_h))
                x = x + s
            x = self.post(x)
        x = F.relu(self.project(x))
        return x.permute(0, 2, 3, 1)  # (B, k, Hp, Wp) -> (B, Hp, Wp, k)


class PredictionHead(nn.Module):
    """Shared across P3..P7: a 3×3 tower, then 3×3 convs to box deltas (4), class logits (C + 1, background first)
    and mask coefficients (k, tanh) for each of ``num_anchors`` anchors per location.

    forward: list of (B, C_fpn, H_l, W_l) -> box (B, A, 4), class (B, A, C+1), coefficients (B, A, k),
    with A = Σ_l H_l·W_l·num_anchors, ordered level, row, column, anchor (as generate_anchors).
    """

    def __init__(self, in_channels: int, *, channels: int = 256, num_convs: int = 1, num_anchors: int = 9,
                 num_classes: int = 1, num_prototypes: int = 32):
        super().__init__()
        self.tower, c = conv_tower(in_channels, channels, num_convs)
        self.num_anchors, self.num_classes, self.num_prototypes = num_anchors, num_classes, num_prototypes
        self.box = nn.Conv2d(c, num_anchors * 4, 3, padding=1)
        self.cls = nn.Conv2d(c, num_anchors * (num_classes + 1), 3, padding=1)
        self.coef = nn.Conv2d(c, num_anchors * num_prototypes, 3, padding=1)
        self.merged = None  # one conv for box + class + coefficients, made by merge_prediction_convs()

    def merge_prediction_convs(self) -> None:
        """Inference only: replace the box, class and coefficient convs by one conv with their output channels
        concatenated (same window, same input: the same numbers in one op per level instead of three). The
        three convs stay (the state dict is unchanged) but are no longer run; ``forward`` splits the output."""
        convs = (self.box, self.cls, self.coef)
        merged = nn.Conv2d(self.box.in_channels, sum(c.out_channels for c in convs), 3, padding=1)
        with torch.no_grad():
            merged.weight.copy_(torch.cat([c.weight for c in convs]))
            merged.bias.copy_(torch.cat([c.bias for c in convs]))
        self.merged = merged.to(device=self.box.weight.device, memory_format=torch.channels_last)

    @staticmethod
    def _flatten(x: torch.Tensor, per_anchor: int) -> torch.Tensor:
        b = x.shape[0]
        # (B, A·K, H, W) -> (B, H, W, A·K) -> (B, H·W·A, K)
        return x.permute(0, 2, 3, 1).reshape(b, -1, per_anchor)

    def forward(self, features: list[torch.Tensor]):
        boxes, classes, coefs = [], [], []
        a = self.num_anchors
        for f in features:
            x = self.tower(f)
            if self.merged is None:
                box, cls, coef = self.box(x), self.cls(x), self.coef(x)
            else:
                # (B, A·(4 + C+1 + k), H, W) -> the three blocks of channels, in the order they were concatenated
                box, cls, coef = self.merged(x).split([a * 4, a * (self.num_classes + 1), a * self.num_prototypes], 1)
            boxes.append(self._flatten(box, 4))
            classes.append(self._flatten(cls, self.num_classes + 1))
            coefs.append(self._flatten(coef, self.num_prototypes))
        return torch.cat(boxes, 1), torch.cat(classes, 1), torch.tanh(torch.cat(coefs, 1))


class SemanticHead(nn.Module):
    """1×1 conv on P3 -> per-class logits (B, C, H3, W3); YOLACT's auxiliary loss, used in training only."""

    def __init__(self, in_channels: int, num_classes: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, num_classes, 1)

    def forward(self, p3: torch.Tensor) -> torch.Tensor:
        return self.conv(p3)
