"""Feature Pyramid Network P3–P7 with Residual Feature Augmentation (RFA) on C5 → P5."""
from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F
from torch import nn


@lru_cache(maxsize=64)
def _adaptive_pool_matrix(n_in: int, n_out: int) -> torch.Tensor:
    """(n_out, n_in) averaging matrix equal to adaptive_avg_pool1d (bins [floor(i·n/m), ceil((i+1)·n/m)))."""
    m = torch.zeros(n_out, n_in)
    for i in range(n_out):
        a = (i * n_in) // n_out
        b = -((-(i + 1) * n_in) // n_out)
        m[i, a:b] = 1.0 / (b - a)
    return m


def adaptive_avg_pool2d_matmul(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """F.adaptive_avg_pool2d as two small matmuls: identical values, and exportable to ONNX for any ratio
    (ONNX's pooling only covers sizes that divide evenly). x (B, C, H, W) -> (B, C, h, w)."""
    # clone: a cached tensor first made under inference_mode could not be saved for backward later
    ph = _adaptive_pool_matrix(x.shape[-2], size[0]).clone().to(x)
    pw = _adaptive_pool_matrix(x.shape[-1], size[1]).clone().to(x)
    return torch.einsum("ih,bchw,jw->bcij", ph, x, pw)


class ResidualFeatureAugmentation(nn.Module):
    """RFA (AugFPN, as PlaneSegNet uses it): context features of C5 at several pooling ratios, fused by Adaptive
    Spatial Fusion into one residual map that is added to the C5 lateral before P5's 3×3 conv.

    Each ratio α pools C5 (S = its spatial size) to α·S (at least 1×1), a 1×1 conv maps it to ``channels``, bilinear
    upsampling brings it back to S. ASF predicts one spatial weight map per context from their concatenation through
    a hidden layer of ``channels // 2`` (the paper halves it), and the weighted sum is the residual.
    """

    def __init__(self, in_channels: int, channels: int, *, ratios=(0.1, 0.2, 0.3)):
        super().__init__()
        self.ratios = tuple(float(r) for r in ratios)
        self.context_convs = nn.ModuleList(nn.Conv2d(in_channels, channels, 1) for _ in self.ratios)
        hidden = max(channels // 2, 1)
        n = len(self.ratios)
        self.fusion = nn.Sequential(
            nn.Conv2d(channels * n, hidden, 1), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, n, 3, padding=1),
        )

    def forward(self, c5: torch.Tensor) -> torch.Tensor:
        """c5 (B, C_in, H, W) -> residual (B, channels, H, W)"""
        h, w = c5.shape[-2:]
        contexts = []
        for ratio, conv in zip(self.ratios, self.context_convs):
            size = (max(1, int(round(h * ratio))), max(1, int(round(w * ratio))))
            ctx = conv(adaptive_avg_pool2d_matmul(c5, size))
            contexts.append(F.interpolate(ctx, size=(h, w), mode="bilinear", align_corners=False))
        weights = torch.sigmoid(self.fusion(torch.cat(contexts, 1)))  # (B, n, H, W), one map per context
        return sum(weights[:, i:i + 1] * ctx for i, ctx in enumerate(contexts))


class FPN(nn.Module):
    """C3, C4, C5 -> P3..P7 (P6, P7 by stride-2 3×3 convs from P5, as YOLACT), all with ``channels`` channels.

    Upsampling uses ``size=`` (not scale_factor) so inputs whose sides are not multiples of 32 work (240 → 30/15/8).
    """

    def __init__(self, in_channels: tuple[int, int, int], channels: int = 256, *, rfa: bool = True,
                 rfa_ratios=(0.1, 0.2, 0.3)):
        super().__init__()
        self.channels = channels
        self.lateral = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.output = nn.ModuleList(nn.Conv2d(channels, channels, 3, padding=1) for _ in in_channels)
        self.downsample = nn.ModuleList(nn.Conv2d(channels, channels, 3, stride=2, padding=1) for _ in range(2))
        self.rfa = ResidualFeatureAugmentation(in_channels[-1], channels, ratios=rfa_ratios) if rfa else None

    def forward(self, c3: torch.Tensor, c4: torch.Tensor, c5: torch.Tensor) -> list[torch.Tensor]:
        """(B, C3, H/8, W/8), (B, C4, H/16, W/16), (B, C5, H/32, W/32) -> [P3, P4, P5, P6, P7]"""
        m5 = self.lateral[2](c5)
        if self.rfa is not None:
            m5 = m5 + self.rfa(c5)
        m4 = self.lateral[1](c4) + F.interpolate(m5, size=c4.shape[-2:], mode="bilinear", align_corners=False)
        m3 = self.lateral[0](c3) + F.interpolate(m4, size=c3.shape[-2:], mode="bilinear", align_corners=False)
        p3, p4, p5 = (F.relu(conv(m)) for conv, m in zip(self.output, (m3, m4, m5)))
        p6 = F.relu(self.downsample[0](p5))
        p7 = F.relu(self.downsample[1](p6))
        return [p3, p4, p5, p6, p7]
