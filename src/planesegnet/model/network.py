"""The PlaneSegNet network: backbone -> FPN (+RFA) -> ProtoNet + shared heads. Post-processing is in
planesegnet.ops.postprocess; this module is only the differentiable part."""
from __future__ import annotations

from typing import NamedTuple, Optional

import torch
from torch import nn

from ..config import ModelConfig
from .anchors import cached_anchors
from .fpn import FPN
from .heads import PredictionHead, ProtoNet, SemanticHead
from .maskiou import MaskIoUHead


class NetworkOutput(NamedTuple):
    """Raw outputs for a batch. A = number of anchors, k = number of prototypes.

    box_deltas (B, A, 4), class_logits (B, A, C+1) (index 0 = background), coefficients (B, A, k) in [-1, 1],
    prototypes (B, Hp, Wp, k) >= 0, semantic_logits (B, C, H3, W3) or None (training only).
    """
    box_deltas: torch.Tensor
    class_logits: torch.Tensor
    coefficients: torch.Tensor
    prototypes: torch.Tensor
    semantic_logits: Optional[torch.Tensor] = None


class PlaneSegModel(nn.Module):
    """Single-stage plane instance segmenter (YOLACT++ family with RFA). Build it with ``build_model(cfg)``;
    sub-modules may be passed in directly.

    forward(images (B, 3, H, W) normalised) -> NetworkOutput
    """

    def __init__(self, *, backbone: nn.Module, fpn: FPN, protonet: ProtoNet, head: PredictionHead,
                 semantic_head: Optional[SemanticHead] = None, maskiou: Optional[nn.Module] = None,
                 anchor_sizes=(24, 48, 96, 192, 384),
                 scales_per_octave: int = 3, aspect_ratios=(1.0, 0.5, 2.0), anchor_reference: int = 550):
        super().__init__()
        self.backbone, self.fpn, self.protonet, self.head = backbone, fpn, protonet, head
        self.semantic_head = semantic_head
        self.maskiou = maskiou  # MaskIoUHead or None: run by post-processing and the loss, not by forward
        self.anchor_sizes = tuple(anchor_sizes)
        self.scales_per_octave = scales_per_octave
        self.aspect_ratios = tuple(aspect_ratios)
        self.anchor_reference = anchor_reference
        # prototype stride in input pixels: P3 is stride 8, ProtoNet may upsample ×2
        self.proto_stride = 8 // protonet.stride_factor

    def trunk(self, images: torch.Tensor) -> tuple[Optional[torch.Tensor], list[torch.Tensor]]:
        """images (B, 3, H, W) -> (C2 for ProtoNet's skip, or None when it has none; [C3, C4, C5])"""
        if self.protonet.skip is None:
            return None, list(self.backbone(images))
        c2, *c345 = self.backbone.forward_with_c2(images)
        return c2, c345

    def features(self, images: torch.Tensor) -> tuple[list[torch.Tensor], Optional[torch.Tensor]]:
        """images (B, 3, H, W) -> ([P3..P7], C2 for ProtoNet's skip or None when it has none)"""
        c2, c345 = self.trunk(images)
        return self.fpn(*c345), c2

    def forward(self, images: torch.Tensor) -> NetworkOutput:
        pyramid, c2 = self.features(images)
        box, cls, coef = self.head(pyramid)
        proto = self.protonet(pyramid[0], c2)
        semantic = self.semantic_head(pyramid[0]) if (self.training and self.semantic_head is not None) else None
        return NetworkOutput(box, cls, coef, proto, semantic)

    def feature_sizes(self, height: int, width: int) -> list[tuple[int, int]]:
        """Spatial sizes of P3..P7 for an input size (conv arithmetic of stride-2 layers with padding)."""
        sizes = []
        h, w = height, width
        for _ in range(3):  # stem/stages down to stride 8
            h, w = (h + 1) // 2, (w + 1) // 2
        for _ in range(5):
            sizes.append((h, w))
            h, w = (h + 1) // 2, (w + 1) // 2
        return sizes

    def anchors(self, height: int, width: int, device=None) -> torch.Tensor:
        """(A, 4) cx, cy, w, h anchors in input pixels for an input of height × width."""
        a = cached_anchors(self.feature_sizes(height, width), image_size=(height, width), sizes=self.anchor_sizes,
                           scales_per_octave=self.scales_per_octave, aspect_ratios=self.aspect_ratios,
                           reference=self.anchor_reference)
        return a if device is None else a.to(device)

    @property
    def num_anchors_per_location(self) -> int:
        return self.scales_per_octave * len(self.aspect_ratios)


def _init_new_layers(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def build_model(cfg: ModelConfig) -> PlaneSegModel:
    """The one builder from a ModelConfig to modules."""
    from .backbones import build_backbone

    backbone = build_backbone(cfg.backbone)
    h = cfg.head
    num_anchors = h.scales_per_octave * len(h.aspect_ratios)
    fpn = FPN(tuple(backbone.out_channels), cfg.fpn.channels, rfa=cfg.fpn.rfa, rfa_ratios=cfg.fpn.rfa_ratios)
    protonet = ProtoNet(cfg.fpn.channels, channels=cfg.protonet.channels, num_convs=cfg.protonet.num_convs,
                        num_prototypes=cfg.protonet.num_prototypes, upsample=cfg.protonet.upsample,
                        post_channels=cfg.protonet.post_channels,
                        skip_channels=backbone.c2_channels if cfg.protonet.skip_c2 else None)
    head = PredictionHead(cfg.fpn.channels, channels=h.channels, num_convs=h.num_convs, num_anchors=num_anchors,
                          num_classes=cfg.num_classes, num_prototypes=cfg.protonet.num_prototypes)
    semantic = SemanticHead(cfg.fpn.channels, cfg.num_classes) if cfg.semantic_head else None
    maskiou = MaskIoUHead() if cfg.maskiou_head else None
    for m in (fpn, protonet, head, semantic):
        if m is not None:
            _init_new_layers(m)
    with torch.no_grad():
        # prediction layers start small (as RetinaNet) so early outputs are near the anchors and near-uniform
        for conv in (head.box, head.cls, head.coef):
            nn.init.normal_(conv.weight, std=0.01)
        # background prior: start with a plane confidence of ~1 % so the many easy negatives don't dominate
        head.cls.bias.view(num_anchors, cfg.num_classes + 1)[:, 0] = 4.6
    if protonet.skip is not None:
        protonet.zero_skip()  # _init_new_layers drew it like the others
    return PlaneSegModel(backbone=backbone, fpn=fpn, protonet=protonet, head=head, semantic_head=semantic,
                         maskiou=maskiou,
                         anchor_sizes=h.anchor_sizes, scales_per_octave=h.scales_per_octave,
                         aspect_ratios=h.aspect_ratios, anchor_reference=h.anchor_reference)
