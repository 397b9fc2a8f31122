"""ResNet-18/34/50/101 backbones returning C3, C4, C5, with torchvision's module names.

Module names and shapes equal torchvision's ``resnet18/34/50/101`` (v1.5: the stride of a down-sampling
bottleneck sits on its 3×3 ``conv2``), so torchvision ImageNet ``.pth`` files load with a strict key match
(``load_torchvision_resnet``). The classifier (``avgpool``, ``fc``) is not built; its two keys
``fc.weight``/``fc.bias`` in such files are the only ones skipped.

Deformable convolutions (YOLACT++): in each stage listed in ``dcn_stages`` (3, 4, 5 = ``layer2``,
``layer3``, ``layer4``), block i (counted from 0 inside the stage) gets a ``ModulatedDeformConv2d`` as its
3×3 ``conv2`` when ``i % dcn_interval == 0`` — so always the stage's first block, then every
``dcn_interval``-th one. YOLACT++'s ResNet-101 (stages 3, 4, 5, interval 3) thus has DCNs in layer2.{0,3},
layer3.{0,3,...,21}, layer4.0: 11 in all. The deformable conv keeps the name and weight shape of the conv
it replaces; its offset branch ``conv2.conv_offset`` is the only new parameter.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import torch
from torch import nn

from ._checkpoint import load_strict, read_state_dict
from .deform_conv import ModulatedDeformConv2d

# stage number → torchvision layer name
STAGE_LAYERS = {2: "layer1", 3: "layer2", 4: "layer3", 5: "layer4"}
DCN_STAGES = (3, 4, 5)


def _conv3x3(in_channels: int, out_channels: int, *, stride: int = 1,
             deformable: bool = False) -> Union[nn.Conv2d, ModulatedDeformConv2d]:
    if deformable:
        return ModulatedDeformConv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
    return nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3×3 convs (stride on conv1) + identity or 1×1 projection shortcut; ResNet-18/34."""

    expansion = 1

    def __init__(self, in_channels: int, planes: int, *, stride: int = 1,
                 downsample: Optional[nn.Module] = None, deformable: bool = False):
        super().__init__()
        self.conv1 = _conv3x3(in_channels, planes, stride=stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(planes, planes, deformable=deformable)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1×1 reduce, 3×3 (stride here, torchvision v1.5), 1×1 expand ×4, + shortcut; ResNet-50/101."""

    expansion = 4

    def __init__(self, in_channels: int, planes: int, *, stride: int = 1,
                 downsample: Optional[nn.Module] = None, deformable: bool = False):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = _conv3x3(planes, planes, stride=stride, deformable=deformable)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """ResNet trunk (no classifier) returning (C3, C4, C5).

    Args:
        block: BasicBlock or Bottleneck.
        layers: blocks per stage, e.g. (3, 4, 23, 3) for ResNet-101.
        dcn_stages: stages (among 3, 4, 5) with deformable 3×3 convs; see the module docstring.
        dcn_interval: every ``dcn_interval``-th block of those stages (i % interval == 0) is deformable.
        zero_init_residual: start each block's last BN at γ = 0 (the block starts as the identity); helps
            training from scratch, irrelevant when ImageNet weights are loaded.

    Shapes: (B, 3, H, W) → C3 (B, 128·e, H/8, W/8), C4 (B, 256·e, H/16, W/16), C5 (B, 512·e, H/32, W/32),
    e = block.expansion, each division rounded up as conv arithmetic with padding does (H = 550 → 69, 35, 18).
    ``forward_with_c2`` adds C2 (B, 64·e, H/4, W/4) in front.
    """

    def __init__(self, block: type, layers: tuple, *, dcn_stages: tuple = (), dcn_interval: int = 3,
                 zero_init_residual: bool = False):
        super().__init__()
        dcn_stages = tuple(int(s) for s in dcn_stages)
        bad = [s for s in dcn_stages if s not in DCN_STAGES]
        if bad:
            raise ValueError(f"dcn_stages {dcn_stages}: stages must be among {DCN_STAGES} "
                             f"(3 = layer2/C3, 4 = layer3/C4, 5 = layer4/C5)")
        if dcn_interval < 1:
            raise ValueError(f"dcn_interval must be >= 1, got {dcn_interval}")
        self.in_channels = 64
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        widths = (64, 128, 256, 512)
        for stage, (planes, blocks) in enumerate(zip(widths, layers), start=2):
            stride = 1 if stage == 2 else 2
            interval = dcn_interval if stage in dcn_stages else 0
            setattr(self, STAGE_LAYERS[stage], self._make_layer(block, planes, blocks, stride=stride,
                                                                dcn_interval=interval))
        self.out_channels = tuple(w * block.expansion for w in widths[1:])
        self.c2_channels = widths[0] * block.expansion
        self._init_weights(zero_init_residual)

    def _make_layer(self, block: type, planes: int, blocks: int, *, stride: int,
                    dcn_interval: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.in_channels != planes * block.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(self.in_channels, planes * block.expansion, 1, stride=stride, bias=False),
                nn.BatchNorm2d(planes * block.expansion),
            )
        layers = []
        for i in range(blocks):
            deformable = dcn_interval > 0 and i % dcn_interval == 0
            layers.append(block(self.in_channels, planes, stride=stride if i == 0 else 1,
                                downsample=downsample if i == 0 else None, deformable=deformable))
            self.in_channels = planes * block.expansion
        return nn.Sequential(*layers)

    def _init_weights(self, zero_init_residual: bool) -> None:
        # torchvision's initialisation, so a from-scratch network trains as torchvision's would.
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, ModulatedDeformConv2d)):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for m in self.modules():
            if isinstance(m, ModulatedDeformConv2d):
                m.reset_offset()  # the loop above also re-initialised the offset branch (an nn.Conv2d)
            if zero_init_residual:
                if isinstance(m, Bottleneck):
                    nn.init.zeros_(m.bn3.weight)
                elif isinstance(m, BasicBlock):
                    nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, 3, H, W) ImageNet-normalised → (C3, C4, C5), see the class docstring."""
        return self.forward_with_c2(x)[1:]

    def forward_with_c2(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(B, 3, H, W) → (C2, C3, C4, C5): C2 (B, 64·e, H/4, W/4) as well, the output of ``layer1``."""
        c2 = self.layer1(self.maxpool(self.relu(self.bn1(self.conv1(x)))))
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        return c2, c3, c4, c5


RESNET_SPECS = {
    "resnet18": (BasicBlock, (2, 2, 2, 2)),
    "resnet34": (BasicBlock, (3, 4, 6, 3)),
    "resnet50": (Bottleneck, (3, 4, 6, 3)),
    "resnet101": (Bottleneck, (3, 4, 23, 3)),
}


def resnet(name: str, *, dcn_stages: tuple = (), dcn_interval: int = 3,
           zero_init_residual: bool = False) -> ResNet:
    """A randomly initialised ResNet trunk by torchvision name (resnet18 | resnet34 | resnet50 | resnet101)."""
    if name not in RESNET_SPECS:
        raise ValueError(f"unknown ResNet {name!r} (valid: {', '.join(RESNET_SPECS)})")
    block, layers = RESNET_SPECS[name]
    return ResNet(block, layers, dcn_stages=dcn_stages, dcn_interval=dcn_interval,
                  zero_init_residual=zero_init_residual)


def load_torchvision_resnet(model: ResNet, path: Union[str, Path]) -> ResNet:
    """Load a torchvision-format ResNet ``.pth`` (e.g. ``resnet101-63fe2227.pth``) into ``model``, strictly.

    Read with ``torch.load(weights_only=True, map_location="cpu")``. The classifier keys ``fc.weight`` and
    ``fc.bias`` are dropped; every other key must match the model in name and shape, both ways, except the
    deformable convs' new ``conv_offset`` branches (kept at their zero initialisation) and the
    ``num_batches_tracked`` buffers that checkpoints older than PyTorch 0.4.1 lack. Works for trainable and
    frozen BatchNorm alike (same keys). Returns ``model``.

    Raises:
        ModelFileError naming ``path``: not a checkpoint, a pickle needing unsafe loading, or a key/shape
        mismatch (listing a few missing / unexpected keys).
    """
    state = read_state_dict(path, what="a torchvision ResNet checkpoint")
    state.pop("fc.weight", None)
    state.pop("fc.bias", None)
    load_strict(model, state, path,
                may_be_absent=lambda key: ".conv_offset." in key or key.endswith("num_batches_tracked"))
    return model
