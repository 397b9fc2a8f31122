"""FrozenBatchNorm2d: BatchNorm with fixed statistics and affine parameters.

Detection networks are trained with a few images per device, far too few for batch statistics, so the
ImageNet statistics and affine of the pretrained backbone are kept as they are (Detectron, YOLACT).
"""
from __future__ import annotations

import torch
from torch import nn


class FrozenBatchNorm2d(nn.Module):
    """y = (x − running_mean) / sqrt(running_var + eps) · weight + bias, with everything fixed.

    All four tensors are buffers, not parameters: no optimiser sees them, no gradient is computed for them,
    and ``train()``/``eval()`` change nothing. The state-dict keys are those of ``nn.BatchNorm2d``
    (``weight``, ``bias``, ``running_mean``, ``running_var``, ``num_batches_tracked``), so the same checkpoint
    loads into a frozen or a trainable network.

    Args:
        num_features: C, channels of the (B, C, H, W) input.
        eps: added to the variance; keep the eps of the BatchNorm2d it replaces (1e-5 ResNet, 1e-3 Lite0).
    """

    def __init__(self, num_features: int, eps: float = 1e-5):
        super().__init__()
        self.num_features = num_features
        self.eps = eps
        self.register_buffer("weight", torch.ones(num_features))
        self.register_buffer("bias", torch.zeros(num_features))
        self.register_buffer("running_mean", torch.zeros(num_features))
        self.register_buffer("running_var", torch.ones(num_features))
        # Unused, kept only so that state-dict keys equal those of nn.BatchNorm2d.
        self.register_buffer("num_batches_tracked", torch.tensor(0, dtype=torch.long))

    @classmethod
    def from_batchnorm(cls, bn: nn.BatchNorm2d) -> "FrozenBatchNorm2d":
        """A frozen copy of ``bn``'s current statistics and affine (a BN without affine gets weight 1, bias 0)."""
        frozen = cls(bn.num_features, eps=bn.eps)
        with torch.no_grad():
            if bn.affine:
                frozen.weight.copy_(bn.weight)
                frozen.bias.copy_(bn.bias)
            if bn.track_running_stats:
                frozen.running_mean.copy_(bn.running_mean)
                frozen.running_var.copy_(bn.running_var)
                frozen.num_batches_tracked.copy_(bn.num_batches_tracked)
        source = bn.running_mean if bn.running_mean is not None else bn.weight
        return frozen if source is None else frozen.to(source.device)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):
        # Checkpoints written before PyTorch 0.4.1 lack num_batches_tracked; nn.BatchNorm2d accepts them too.
        key = prefix + "num_batches_tracked"
        if key not in state_dict:
            state_dict[key] = self.num_batches_tracked.clone()
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) → (B, C, H, W); keeps x's memory format (channels_last stays channels_last)."""
        scale = self.weight * (self.running_var + self.eps).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale.reshape(1, -1, 1, 1) + shift.reshape(1, -1, 1, 1)

    def extra_repr(self) -> str:
        return f"{self.num_features}, eps={self.eps}"


def freeze_batchnorm(module: nn.Module) -> nn.Module:
    """Replace every nn.BatchNorm2d inside ``module`` (or ``module`` itself) by a FrozenBatchNorm2d copy.

    Returns the converted module (``module`` itself unless it is a BatchNorm2d); modules are changed in place.
    """
    if isinstance(module, nn.BatchNorm2d):
        return FrozenBatchNorm2d.from_batchnorm(module)
    for name, child in module.named_children():
        converted = freeze_batchnorm(child)
        if converted is not child:
            setattr(module, name, converted)
    return module
