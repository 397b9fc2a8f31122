"""Modulated deformable convolution (DCNv2, Zhu et al. 2019) in plain PyTorch, no compiled extension.

Each of the K = kh·kw kernel taps of each output pixel samples the input at its regular position plus a
learned offset (Δy, Δx), by bilinear interpolation with zeros outside the image, and multiplies the sample
by a learned modulation scalar before the usual weighted sum. The samples of all taps are gathered with one
``F.grid_sample`` call into an im2col tensor (B, C·K, H_out, W_out), which a 1×1 convolution with the weight
flattened to (O, C·K) reduces:
no Python loop over pixels or taps, and it runs wherever grid_sample runs (CPU, CUDA, ONNX opset ≥ 16).

Layout conventions (those of torchvision.ops.deform_conv2d, so offsets are interchangeable):
- taps are numbered k = i·kw + j for kernel row i, column j (row-major, like the weight's last two dims);
- ``offset[:, 2k]`` is Δy and ``offset[:, 2k + 1]`` is Δx of tap k, in input pixels;
- ``mask[:, k]`` multiplies the sample of tap k.
"""
from __future__ import annotations

import math
from typing import Optional, Union

import torch
import torch.nn.functional as F
from torch import nn

IntPair = Union[int, tuple]


def _pair(value: IntPair, name: str) -> tuple[int, int]:
    if isinstance(value, int):
        return value, value
    pair = tuple(int(v) for v in value)
    if len(pair) != 2:
        raise ValueError(f"{name} must be an int or a pair of ints, got {value!r}")
    return pair  # type: ignore[return-value]


def deform_conv2d(
    x: torch.Tensor,
    offset: torch.Tensor,
    mask: Optional[torch.Tensor],
    weight: torch.Tensor,
    bias: Optional[torch.Tensor] = None,
    stride: IntPair = 1,
    padding: IntPair = 0,
    dilation: IntPair = 1,
) -> torch.Tensor:
    """Modulated deformable 2-D convolution.

    With ``offset = 0`` and ``mask = 1`` this is exactly ``F.conv2d(x, weight, bias, stride, padding, dilation)``.

    Args:
        x: (B, C, H, W) input.
        offset: (B, 2·K, H_out, W_out) sampling offsets in input pixels, (Δy, Δx) pairs per tap (module docstring).
        mask: (B, K, H_out, W_out) modulation scalars, or None for 1 (DCNv1).
        weight: (O, C, kh, kw), K = kh·kw. Grouped convolution is not supported.
        bias: (O,) or None.
        stride, padding, dilation: as for ``F.conv2d`` (int or (h, w)); padding is zero padding.

    Returns:
        (B, O, H_out, W_out) with H_out = ⌊(H + 2·pad_h − dil_h·(kh − 1) − 1) / stride_h⌋ + 1 (same for W);
        channels_last when x is channels_last.
    """
    stride_h, stride_w = _pair(stride, "stride")
    pad_h, pad_w = _pair(padding, "padding")
    dil_h, dil_w = _pair(dilation, "dilation")
    if x.dim() != 4:
        raise ValueError(f"deform_conv2d: x must be (B, C, H, W), got shape {tuple(x.shape)}")
    batch, channels, height, width = x.shape
    out_channels, weight_channels, kernel_h, kernel_w = weight.shape
    if weight_channels != channels:
        raise ValueError(f"deform_conv2d: weight {tuple(weight.shape)} does not match {channels} input channels "
                         "(grouped convolution is not supported)")
    taps = kernel_h * kernel_w
    out_h = (height + 2 * pad_h - dil_h * (kernel_h - 1) - 1) // stride_h + 1
    out_w = (width + 2 * pad_w - dil_w * (kernel_w - 1) - 1) // stride_w + 1
    if out_h <= 0 or out_w <= 0:
        raise ValueError(f"deform_conv2d: input {height}x{width} is too small for kernel {kernel_h}x{kernel_w}")
    if tuple(offset.shape) != (batch, 2 * taps, out_h, out_w):
        raise ValueError(f"deform_conv2d: offset must be {(batch, 2 * taps, out_h, out_w)}, "
                         f"got {tuple(offset.shape)}")
    if mask is not None and tuple(mask.shape) != (batch, taps, out_h, out_w):
        raise ValueError(f"deform_conv2d: mask must be {(batch, taps, out_h, out_w)}, got {tuple(mask.shape)}")

    # Regular sampling positions of tap (i, j) for output pixel (r, c): (r·s − p + i·d, c·s − p + j·d).
    factory = dict(device=x.device, dtype=offset.dtype)
    tap_y = (torch.arange(kernel_h, **factory) * dil_h).repeat_interleave(kernel_w)  # (K,)
    tap_x = (torch.arange(kernel_w, **factory) * dil_w).repeat(kernel_h)  # (K,)
    row_y = torch.arange(out_h, **factory) * stride_h - pad_h  # (H_out,)
    col_x = torch.arange(out_w, **factory) * stride_w - pad_w  # (W_out,)
    base_y = tap_y.reshape(taps, 1, 1) + row_y.reshape(1, out_h, 1)  # (K, H_out, 1)
    base_x = tap_x.reshape(taps, 1, 1) + col_x.reshape(1, 1, out_w)  # (K, 1, W_out)

    # (B, 2K, H_out, W_out) → (B, K, 2, H_out, W_out): channel 2k is Δy of tap k, 2k + 1 its Δx.
    offset = offset.reshape(batch, taps, 2, out_h, out_w)
    sample_y = base_y + offset[:, :, 0]  # (B, K, H_out, W_out), input pixel rows
    sample_x = base_x + offset[:, :, 1]
    # grid_sample with align_corners=False puts pixel centre i at normalised (2i + 1) / size − 1; its zero
    # padding drops each of the four bilinear corners that falls outside, as DCN does.
    grid = torch.stack(((2 * sample_x + 1) / width - 1, (2 * sample_y + 1) / height - 1), dim=-1)
    grid = grid.reshape(batch, taps * out_h, out_w, 2).to(x.dtype)  # taps stacked along the grid's rows
    samples = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    # grid_sample returns (B, C, K·H_out, W_out) contiguous whatever x's format, so this view is free:
    # (B, C, K·H_out, W_out) → (B, C·K, H_out, W_out), channel c·K + k = tap k of input channel c.
    columns = samples.reshape(batch, channels * taps, out_h, out_w)
    if mask is not None:
        columns = (samples * mask.reshape(batch, 1, taps * out_h, out_w).to(x.dtype)).reshape(
            batch, channels * taps, out_h, out_w)
    # The reduction over (c, k) is a 1×1 convolution with the weight flattened to (O, C·K) in the same order;
    # oneDNN runs that about twice as fast as torch.matmul on the im2col matrix.
    out = F.conv2d(columns, weight.reshape(out_channels, channels * taps, 1, 1), bias)
    if x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous():
        out = out.contiguous(memory_format=torch.channels_last)
    return out


class ModulatedDeformConv2d(nn.Module):
    """DCNv2 layer: a regular conv predicts the offsets and modulation, ``deform_conv2d`` applies them.

    Drop-in for the ``nn.Conv2d`` it replaces: ``weight`` (O, C, k, k) and ``bias`` have that conv's names and
    shapes, so a checkpoint of the plain network still loads (e.g. torchvision's ``layer3.0.conv2.weight``); the
    sub-module ``conv_offset`` is new. ``conv_offset`` (C → 3·K channels, same kernel, stride, padding, dilation)
    outputs 2·K offsets (first 2·K channels, layout of ``deform_conv2d``) and K modulation logits.

    Modulation is ``mask_scale · sigmoid(logit)``. ``conv_offset`` starts at zero, so at initialisation the offsets
    are 0 and the modulation is ``mask_scale / 2``. The default ``mask_scale = 2`` makes that 1: a freshly built
    layer computes exactly the plain convolution with its (pretrained) weight, and training starts from the
    pretrained network's function. ``mask_scale = 1`` is the original DCNv2 (modulation 0.5 at start, in (0, 1)).

    Args:
        in_channels, out_channels, kernel_size, stride, padding, dilation: as for ``nn.Conv2d``.
        bias: whether the main convolution has a bias.
        mask_scale: upper bound of the modulation.

    Shapes: (B, in_channels, H, W) → (B, out_channels, H_out, W_out), H_out as for ``nn.Conv2d``.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntPair = 3, *, stride: IntPair = 1,
                 padding: IntPair = 1, dilation: IntPair = 1, bias: bool = False, mask_scale: float = 2.0):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = _pair(kernel_size, "kernel_size")
        self.stride = _pair(stride, "stride")
        self.padding = _pair(padding, "padding")
        self.dilation = _pair(dilation, "dilation")
        self.mask_scale = float(mask_scale)
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, *self.kernel_size))
        if bias:
            self.bias = nn.Parameter(torch.empty(out_channels))
        else:
            self.register_parameter("bias", None)
        taps = self.kernel_size[0] * self.kernel_size[1]
        self.conv_offset = nn.Conv2d(in_channels, 3 * taps, self.kernel_size, stride=self.stride,
                                     padding=self.padding, dilation=self.dilation, bias=True)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Main weight as nn.Conv2d initialises it; offsets/modulation to the identity-like start.
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        if self.bias is not None:
            fan_in = self.weight.shape[1] * self.kernel_size[0] * self.kernel_size[1]
            nn.init.uniform_(self.bias, -1 / math.sqrt(fan_in), 1 / math.sqrt(fan_in))
        self.reset_offset()

    def reset_offset(self) -> None:
        """Zero the offset/modulation conv: offsets 0, modulation mask_scale / 2."""
        nn.init.zeros_(self.conv_offset.weight)
        nn.init.zeros_(self.conv_offset.bias)

    def offsets_and_mask(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, H, W) → offset (B, 2K, H_out, W_out), mask (B, K, H_out, W_out)."""
        taps = self.kernel_size[0] * self.kernel_size[1]
        raw = self.conv_offset(x)
        return raw[:, : 2 * taps], self.mask_scale * torch.sigmoid(raw[:, 2 * taps:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        offset, mask = self.offsets_and_mask(x)
        return deform_conv2d(x, offset, mask, self.weight, self.bias, self.stride, self.padding, self.dilation)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"padding={self.padding}, dilation={self.dilation}, bias={self.bias is not None}, "
                f"mask_scale={self.mask_scale}")
