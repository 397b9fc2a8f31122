"""Inference-time fusion: the same arithmetic as the trained network in fewer, larger operations.

- **BatchNorm folding.** A frozen (or eval-mode) BatchNorm after a convolution is an affine map per output
  channel, y = s·conv(x) + t; it is folded into the convolution's weight (W·s) and bias (b·s + t). In eager torch
  every BatchNorm is two passes over its activation (multiply, add) plus four tiny ops: EfficientNet-Lite0 has 48
  of them, and folding them measured 44.7 → 26.1 ms for its 320×240 forward with oneDNN capped to AVX2
  (docs/BENCHMARKS.md). onnxruntime folds BatchNorm by itself, so this matters for torch.
- **One prediction conv.** The head's box, class and coefficient convs read the same tower output with the same
  3×3 window: they are one conv with the output channels concatenated (three ops per level become one).

Results equal the unfused network's up to float rounding (a few ulp per layer). The fused copy is for inference
only: its state dict has other keys, so model files are always written from the unfused network
(``PlaneSegNet.save``).
"""
from __future__ import annotations

import copy
from typing import Iterator

import torch
from torch import nn

from .backbones.norm import FrozenBatchNorm2d

_NORMS = (FrozenBatchNorm2d, nn.BatchNorm2d)


def conv_bn_pairs(module: nn.Module) -> Iterator[tuple[nn.Module, str, str]]:
    """(parent, conv attribute, norm attribute) for every convolution directly followed by a BatchNorm that
    ``module``'s backbones declare: EfficientNet-Lite0 (``_conv_stem``/``_bn0``, ``_expand_conv``/``_bn0``,
    ``_depthwise_conv``/``_bn1``, ``_project_conv``/``_bn2``) and ResNet (``convN``/``bnN``, ``downsample.0``/``.1``).
    Only pairs whose norm is a BatchNorm are yielded (a pair already folded has an Identity there)."""
    names = (("_conv_stem", "_bn0"), ("_expand_conv", "_bn0"), ("_depthwise_conv", "_bn1"),
             ("_project_conv", "_bn2"), ("conv1", "bn1"), ("conv2", "bn2"), ("conv3", "bn3"))
    for parent in module.modules():
        for conv_name, bn_name in names:
            if isinstance(getattr(parent, conv_name, None), nn.Module) and isinstance(
                    getattr(parent, bn_name, None), _NORMS):
                yield parent, conv_name, bn_name
        if isinstance(parent, nn.Sequential) and len(parent) == 2 and isinstance(parent[1], _NORMS) \
                and isinstance(parent[0], nn.Conv2d):
            yield parent, "0", "1"


def fold_batchnorm_(conv: nn.Module, bn: nn.Module) -> nn.Module:
    """Fold ``bn`` (frozen or eval-mode BatchNorm over conv's output channels) into ``conv`` in place.

    conv: anything with ``weight`` (O, ...) and ``bias`` (O,) or None that is linear in them (nn.Conv2d, the
    modulated deformable conv). Returns ``conv``, now with a bias.
    """
    with torch.no_grad():
        scale = bn.weight * (bn.running_var + bn.eps).rsqrt()  # (O,)
        shift = bn.bias - bn.running_mean * scale
        conv.weight.mul_(scale.reshape(-1, *([1] * (conv.weight.dim() - 1))))
        if conv.bias is None:
            conv.bias = nn.Parameter(shift.clone())
        else:
            conv.bias.mul_(scale).add_(shift)
    return conv


def fold_batchnorms_(module: nn.Module) -> int:
    """Fold every declared conv → BatchNorm pair inside ``module`` in place; the norms become Identity.
    Returns the number of pairs folded."""
    pairs = list(conv_bn_pairs(module))
    for parent, conv_name, bn_name in pairs:  # attribute names; a Sequential's children are "0", "1", ...
        fold_batchnorm_(getattr(parent, conv_name), getattr(parent, bn_name))
        setattr(parent, bn_name, nn.Identity())
    return len(pairs)


def fuse_for_inference(network: nn.Module) -> nn.Module:
    """An eval-mode copy of ``network`` (a PlaneSegModel) with BatchNorms folded and the head's prediction convs
    merged; ``network`` itself is unchanged. Same inputs, same outputs (up to rounding)."""
    fused = copy.deepcopy(network).eval()
    fold_batchnorms_(fused)
    head = getattr(fused, "head", None)
    if head is not None and hasattr(head, "merge_prediction_convs"):
        head.merge_prediction_convs()
    for p in fused.parameters():
        p.requires_grad_(False)
    return fused
