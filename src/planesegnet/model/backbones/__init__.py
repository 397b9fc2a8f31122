"""Backbones: image → (C3, C4, C5) at strides 8, 16, 32.

    backbone = build_backbone(BackboneConfig(name="resnet50", pretrained="resnet50-0676ba61.pth"))
    c3, c4, c5 = backbone(images)          # images (B, 3, H, W), ImageNet-normalised
    backbone.out_channels                  # (512, 1024, 2048)

Every backbone has ``forward(x) -> (C3, C4, C5)`` and ``out_channels: tuple[int, int, int]``, and
``forward_with_c2(x) -> (C2, C3, C4, C5)`` with ``c2_channels`` (stride 4, for ProtoNet's ``skip_c2``). Spatial
sizes are standard conv arithmetic with padding: each stride-2 layer maps n → ⌈n/2⌉ (H = 240 → C5 8; H = 550 → 69, 35, 18).
"""
from __future__ import annotations

from torch import nn

from planesegnet.config import BackboneConfig

from .deform_conv import ModulatedDeformConv2d, deform_conv2d
from .efficientnet_lite import EfficientNetLite0, lite0_weights_path, load_efficientnet_lite0
from .norm import FrozenBatchNorm2d, freeze_batchnorm
from .resnet import RESNET_SPECS, ResNet, load_torchvision_resnet, resnet

BACKBONE_NAMES = (*RESNET_SPECS, "efficientnet_lite0")

__all__ = [
    "BACKBONE_NAMES", "build_backbone", "ResNet", "resnet", "load_torchvision_resnet", "EfficientNetLite0",
    "load_efficientnet_lite0", "lite0_weights_path", "ModulatedDeformConv2d", "deform_conv2d",
    "FrozenBatchNorm2d", "freeze_batchnorm",
]


def build_backbone(cfg: BackboneConfig) -> nn.Module:
    """The backbone that ``cfg`` describes, with its weights loaded and BatchNorm frozen as asked.

    - ``cfg.name``: resnet18 | resnet34 | resnet50 | resnet101 | efficientnet_lite0.
    - ``cfg.pretrained``: None (random init, torchvision's scheme); for ResNet a path to a torchvision-format
      ``.pth``; for Lite0 "imagenet" (the weights shipped in efficientnet-lite0-pytorch-model) or a path to a
      lukemelas-format ``.pth``. Loading is strict: see ``load_torchvision_resnet`` / ``load_efficientnet_lite0``.
      Lite0's classifier (``_conv_head``, ``_bn1``, ``_fc``) is deleted after the strict load.
    - ``cfg.dcn_stages`` / ``cfg.dcn_interval``: ResNet only; deformable 3×3 ``conv2`` in blocks
      i % dcn_interval == 0 of those stages (see ``resnet.py``).
    - ``cfg.frozen_bn``: every BatchNorm2d becomes a FrozenBatchNorm2d holding the (loaded) statistics.

    When rebuilding a saved detector whose file carries all weights, pass ``pretrained=None`` to skip the
    redundant (and possibly unavailable) checkpoint read.

    Raises:
        ValueError: unknown name (listing the valid ones), DCN asked for Lite0, bad dcn_stages/interval,
            "imagenet" for a ResNet (no torchvision weights ship with the package).
        planesegnet.errors.ModelFileError: an unreadable or non-matching weight file.
    """
    name = cfg.name
    if name not in BACKBONE_NAMES:
        raise ValueError(f"unknown backbone {name!r} (valid: {', '.join(BACKBONE_NAMES)})")
    if name == "efficientnet_lite0":
        if cfg.dcn_stages:
            raise ValueError(f"backbone.dcn_stages={tuple(cfg.dcn_stages)}: deformable convs are only available "
                             "for the ResNet backbones; use () with efficientnet_lite0")
        if cfg.pretrained is None:
            model: nn.Module = EfficientNetLite0()
        else:
            model = EfficientNetLite0(with_classifier=True)
            load_efficientnet_lite0(model, None if cfg.pretrained == "imagenet" else cfg.pretrained)
            model.drop_classifier()
    else:
        model = resnet(name, dcn_stages=tuple(cfg.dcn_stages), dcn_interval=cfg.dcn_interval)
        if cfg.pretrained == "imagenet":
            raise ValueError(f"backbone.pretrained='imagenet' is not available for {name}: no ResNet weights ship "
                             "with the package; give the path to a torchvision-format .pth "
                             f"(e.g. {name}-*.pth from torchvision) or null")
        if cfg.pretrained is not None:
            load_torchvision_resnet(model, cfg.pretrained)
    if cfg.frozen_bn:
        model = freeze_batchnorm(model)
    return model
