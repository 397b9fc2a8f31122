"""Optimisers (Adam as the paper, AdamW, SGD) and the warm-up + step learning-rate schedule.

The schedule is a pure function of the iteration, so resuming needs nothing but the iteration number.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

OPTIMIZERS = ("adam", "adamw", "sgd")


def learning_rate(step: int, *, base_lr: float, warmup_iters: int = 0, warmup_factor: float = 0.001,
                  steps: Sequence[int] = (), gamma: float = 0.1) -> float:
    """lr at iteration ``step`` (0-based): base_lr · gamma^(number of ``steps`` <= step), multiplied during the
    first ``warmup_iters`` iterations by a factor rising linearly from ``warmup_factor`` to 1."""
    lr = base_lr * gamma ** sum(1 for s in steps if step >= s)
    if warmup_iters > 0 and step < warmup_iters:
        lr *= warmup_factor + (1.0 - warmup_factor) * step / warmup_iters
    return lr


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """Trainable parameters in two groups: weights (ndim > 1) with ``weight_decay``, biases and other 1-D
    parameters without (decaying a bias only shifts activations)."""
    decay, no_decay = [], []
    for _, p in model.named_parameters():
        if p.requires_grad:
            (decay if p.ndim > 1 else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    return groups


def build_optimizer(model: nn.Module, *, name: str, lr: float, momentum: float = 0.9,
                    weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """adam (the paper; L2 weight decay as torch.optim.Adam), adamw (decoupled decay) or sgd (with momentum)."""
    classes = {"adam": (torch.optim.Adam, {}), "adamw": (torch.optim.AdamW, {}),
               "sgd": (torch.optim.SGD, {"momentum": momentum})}
    if name not in classes:
        raise ValueError(f"train.optimizer={name!r}: expected one of {', '.join(OPTIMIZERS)}")
    cls, extra = classes[name]
    groups = parameter_groups(model, weight_decay)
    try:
        # the fused kernels update every tensor in one pass: the per-parameter loop costs ~60 ms a step on CPU
        return cls(groups, lr=lr, fused=True, **extra)
    except (RuntimeError, ValueError, TypeError):  # a device or dtype without fused kernels
        return cls(groups, lr=lr, foreach=True, **extra)
