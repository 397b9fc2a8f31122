"""Modulated deformable convolution: equals conv2d at zero offsets, integer shifts, bilinear semantics against a
per-pixel reference written independently here, gradients, and the module's identity start."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from planesegnet.model.backbones.deform_conv import ModulatedDeformConv2d, deform_conv2d

# numerically sensitive: deformable conv (grid_sample + matmul) vs conv2d and float64; `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def _out_size(n: int, kernel: int, stride: int, padding: int, dilation: int) -> int:
    return (n + 2 * padding - dilation * (kernel - 1) - 1) // stride + 1


EPS = torch.finfo(torch.float32).eps


def _rounding_bound(x: torch.Tensor, weight: torch.Tensor, bias=None) -> float:
    """How far two float32 evaluations of one (deformable) convolution of x may differ, whatever kernels run them.

    Each output is a sum of K = C·kh·kw products and the bias, and each sample is a convex combination of pixels
    times a mask <= 1, so |sample| <= max|x|. A float32 sum of K terms, in any order, is within K·u·Σ|terms| of
    the exact value (u = EPS / 2, to first order), hence two evaluations (oneDNN's conv2d; grid_sample + a matmul
    here; AVX2 or AVX-512 kernels) differ by at most K·EPS·(max_o Σ|w_o|·max|x| + max|b|). A fixed atol read off
    one machine could be tighter than what another CPU's summation order gives; a wrong tap or a misplaced sample
    is off by O(0.1–1), far above this (~1e-4 here)."""
    k = weight[0].numel() + 1
    scale = float(weight.abs().flatten(1).sum(1).max()) * float(x.abs().max())
    return k * EPS * (scale + (float(bias.abs().max()) if bias is not None else 0.0))


def _inputs(gen: torch.Generator, *, batch=2, channels=5, height=11, width=13, out_channels=7, kernel=3,
            dtype=torch.float32):
    x = torch.randn(batch, channels, height, width, generator=gen, dtype=dtype)
    # Unit-scale outputs, as in a trained network, so that absolute tolerances mean something.
    weight = torch.randn(out_channels, channels, kernel, kernel, generator=gen, dtype=dtype)
    weight /= math.sqrt(channels * kernel * kernel)
    bias = torch.randn(out_channels, generator=gen, dtype=dtype)
    return x, weight, bias


@pytest.mark.parametrize("stride,padding,dilation", [
    (1, 1, 1), (2, 1, 1), (1, 0, 1), (1, 2, 2), (2, 3, 2), ((2, 1), (1, 0), (1, 2)),
])
@pytest.mark.parametrize("channels_last", [False, True])
def test_zero_offset_unit_mask_equals_conv2d(stride, padding, dilation, channels_last):
    gen = torch.Generator().manual_seed(0)
    x, weight, bias = _inputs(gen)
    expected = F.conv2d(x, weight, bias, stride, padding, dilation)
    batch, _, out_h, out_w = expected.shape
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    out = deform_conv2d(x, torch.zeros(batch, 18, out_h, out_w), torch.ones(batch, 9, out_h, out_w),
                        weight, bias, stride, padding, dilation)
    bound = _rounding_bound(x, weight, bias)
    torch.testing.assert_close(out, expected, atol=bound, rtol=0)
    assert out.is_contiguous(memory_format=torch.channels_last) == channels_last
    # mask None means unit modulation (DCNv1)
    out_v1 = deform_conv2d(x, torch.zeros(batch, 18, out_h, out_w), None, weight, bias, stride, padding, dilation)
    torch.testing.assert_close(out_v1, expected, atol=bound, rtol=0)


@pytest.mark.parametrize("shift_y,shift_x", [(0, 1), (-1, 0), (2, -1)])
@pytest.mark.parametrize("stride", [1, 2])
def test_integer_offset_is_conv_of_shifted_input(shift_y, shift_x, stride):
    # Sampling every tap at (row + dy, col + dx) is an ordinary conv of the input padded by p − d before and
    # p + d after (negative padding crops) — pixels that the shift brings in from outside are zeros.
    gen = torch.Generator().manual_seed(1)
    x, weight, bias = _inputs(gen)
    padding = 1
    shifted = F.pad(x, (padding - shift_x, padding + shift_x, padding - shift_y, padding + shift_y))
    expected = F.conv2d(shifted, weight, bias, stride)
    batch, _, out_h, out_w = expected.shape
    assert (out_h, out_w) == (_out_size(11, 3, stride, padding, 1), _out_size(13, 3, stride, padding, 1))
    offset = torch.zeros(batch, 9, 2, out_h, out_w)
    offset[:, :, 0] = shift_y
    offset[:, :, 1] = shift_x
    out = deform_conv2d(x, offset.reshape(batch, 18, out_h, out_w), torch.ones(batch, 9, out_h, out_w),
                        weight, bias, stride, padding, 1)
    torch.testing.assert_close(out, expected, atol=_rounding_bound(x, weight, bias), rtol=0)


def test_half_pixel_offset_averages_the_neighbours_and_mask_scales():
    # Bilinear sampling halfway between two columns is their mean (zeros outside), and the op is linear in the
    # samples, so the output is the mean of the two integer-shift outputs; a constant mask c scales the
    # bias-free output by c.
    gen = torch.Generator().manual_seed(2)
    x, weight, _ = _inputs(gen)
    batch, out_h, out_w = 2, 11, 13
    ones = torch.ones(batch, 9, out_h, out_w)

    def shifted(dx: float, mask: torch.Tensor) -> torch.Tensor:
        offset = torch.zeros(batch, 9, 2, out_h, out_w)
        offset[:, :, 1] = dx
        return deform_conv2d(x, offset.reshape(batch, 18, out_h, out_w), mask, weight, None, 1, 1, 1)

    # three evaluations on the left and right together: twice the two-evaluation bound covers them
    bound = 2 * _rounding_bound(x, weight)
    torch.testing.assert_close(shifted(0.5, ones), 0.5 * (shifted(0.0, ones) + shifted(1.0, ones)),
                               atol=bound, rtol=0)
    torch.testing.assert_close(shifted(0.25, 0.3 * ones), 0.3 * shifted(0.25, ones), atol=bound, rtol=0)


def test_mask_selects_taps():
    # Only the centre tap modulated on: a 1×1 conv with the centre weights.
    gen = torch.Generator().manual_seed(3)
    x, weight, bias = _inputs(gen)
    mask = torch.zeros(2, 9, 11, 13)
    mask[:, 4] = 1.0
    out = deform_conv2d(x, torch.zeros(2, 18, 11, 13), mask, weight, bias, 1, 1, 1)
    expected = F.conv2d(x, weight[:, :, 1:2, 1:2], bias)
    torch.testing.assert_close(out, expected, atol=_rounding_bound(x, weight, bias), rtol=0)


def _reference_deform_conv(x, offset, mask, weight, bias, stride, padding, dilation):
    """Per-pixel loops straight from the DCNv2 definition (tiny inputs only)."""
    x, offset, mask, weight = (t.double().numpy() for t in (x, offset, mask, weight))
    batch, channels, height, width = x.shape
    out_channels, _, kernel_h, kernel_w = weight.shape
    out_h = _out_size(height, kernel_h, stride, padding, dilation)
    out_w = _out_size(width, kernel_w, stride, padding, dilation)

    def pixel(b, c, y, xx):
        return x[b, c, y, xx] if 0 <= y < height and 0 <= xx < width else 0.0

    def bilinear(b, c, y, xx):
        y0, x0 = math.floor(y), math.floor(xx)
        ly, lx = y - y0, xx - x0
        return ((1 - ly) * (1 - lx) * pixel(b, c, y0, x0) + (1 - ly) * lx * pixel(b, c, y0, x0 + 1)
                + ly * (1 - lx) * pixel(b, c, y0 + 1, x0) + ly * lx * pixel(b, c, y0 + 1, x0 + 1))

    out = np.zeros((batch, out_channels, out_h, out_w))
    for b in range(batch):
        for r in range(out_h):
            for col in range(out_w):
                for i in range(kernel_h):
                    for j in range(kernel_w):
                        k = i * kernel_w + j
                        y = r * stride - padding + i * dilation + offset[b, 2 * k, r, col]
                        xx = col * stride - padding + j * dilation + offset[b, 2 * k + 1, r, col]
                        samples = np.array([bilinear(b, c, y, xx) for c in range(channels)])
                        out[b, :, r, col] += mask[b, k, r, col] * weight[:, :, i, j] @ samples
    return torch.from_numpy(out + bias.double().numpy()[None, :, None, None])


@pytest.mark.parametrize("stride,padding,dilation", [(1, 1, 1), (2, 2, 2)])
def test_random_offsets_match_per_pixel_reference(stride, padding, dilation):
    gen = torch.Generator().manual_seed(4)
    x, weight, bias = _inputs(gen, batch=1, channels=2, height=6, width=7, out_channels=3)
    out_h, out_w = _out_size(6, 3, stride, padding, dilation), _out_size(7, 3, stride, padding, dilation)
    # Offsets up to ±3 px: many taps land between pixels and some fully or partly outside the image.
    offset = (torch.rand(1, 18, out_h, out_w, generator=gen) - 0.5) * 6
    mask = torch.rand(1, 9, out_h, out_w, generator=gen)
    out = deform_conv2d(x, offset, mask, weight, bias, stride, padding, dilation)
    expected = _reference_deform_conv(x, offset, mask, weight, bias, stride, padding, dilation)
    # float32 against an exact (float64) reference: half the two-evaluation bound, plus the bilinear weights'
    # own roundings (a few per sample), so the full bound covers it
    torch.testing.assert_close(out.double(), expected, atol=_rounding_bound(x, weight, bias), rtol=0)


def test_gradcheck():
    gen = torch.Generator().manual_seed(5)
    x, weight, bias = _inputs(gen, batch=1, channels=2, height=5, width=5, out_channels=2, dtype=torch.float64)
    # Fractional offsets keep every sample away from the kinks of bilinear interpolation at integer positions.
    offset = (torch.rand(1, 18, 5, 5, generator=gen, dtype=torch.float64) * 0.8 + 0.1) * torch.where(
        torch.rand(1, 18, 5, 5, generator=gen, dtype=torch.float64) > 0.5, 1.0, -1.0)
    mask = torch.rand(1, 9, 5, 5, generator=gen, dtype=torch.float64)
    inputs = tuple(t.requires_grad_() for t in (x, offset, mask, weight, bias))
    assert torch.autograd.gradcheck(lambda *a: deform_conv2d(*a, 1, 1, 1), inputs, eps=1e-6, atol=1e-5)


def test_shape_errors():
    x = torch.randn(1, 4, 8, 8)
    weight = torch.randn(6, 4, 3, 3)
    with pytest.raises(ValueError, match="offset must be"):
        deform_conv2d(x, torch.zeros(1, 9, 8, 8), None, weight, None, 1, 1, 1)
    with pytest.raises(ValueError, match="mask must be"):
        deform_conv2d(x, torch.zeros(1, 18, 8, 8), torch.ones(1, 9, 4, 4), weight, None, 1, 1, 1)
    with pytest.raises(ValueError, match="grouped"):
        deform_conv2d(x, torch.zeros(1, 18, 8, 8), None, torch.randn(6, 2, 3, 3), None, 1, 1, 1)


@pytest.mark.parametrize("stride", [1, 2])
def test_module_starts_as_the_plain_conv_and_learns_offsets(stride):
    torch.manual_seed(6)
    layer = ModulatedDeformConv2d(4, 6, 3, stride=stride, padding=1)
    x = torch.randn(2, 4, 9, 10)
    expected = F.conv2d(x, layer.weight, None, stride, 1)
    out = layer(x)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)
    offset, mask = layer.offsets_and_mask(x)
    assert offset.shape == (2, 18) + expected.shape[2:] and not offset.any()
    torch.testing.assert_close(mask, torch.ones_like(mask))
    # The zero-initialised offset branch still gets a gradient, so offsets can be learned.
    out.square().sum().backward()
    assert layer.conv_offset.weight.grad is not None and layer.conv_offset.weight.grad.abs().sum() > 0
    assert layer.weight.grad.abs().sum() > 0
    # Original DCNv2 modulation: sigmoid(0) = 0.5 at the start.
    original = ModulatedDeformConv2d(4, 6, 3, stride=stride, padding=1, mask_scale=1.0)
    with torch.no_grad():
        original.weight.copy_(layer.weight)
    torch.testing.assert_close(original(x), 0.5 * expected, atol=1e-5, rtol=1e-5)
