"""Reading weight files safely and loading them with a strict, explained key match (shared by the backbones)."""
from __future__ import annotations

import pickle
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Optional

import torch
from torch import nn

from planesegnet.errors import ModelFileError

_SHOWN_KEYS = 5


def read_state_dict(path: str | Path, *, what: str) -> dict[str, torch.Tensor]:
    """The {name: tensor} dict stored in a ``torch.save`` file, read with ``torch.load(weights_only=True)``.

    A checkpoint wrapping its weights as ``{"state_dict": ...}`` or ``{"model": ...}`` is unwrapped, and a
    ``module.`` prefix (DataParallel / DistributedDataParallel) is removed. Never unpickles arbitrary objects.

    Raises:
        ModelFileError naming ``path``: missing file, not a PyTorch file, a pickle that would need unsafe
        loading, or no tensors inside. ``what`` says what the file should be (for the message).
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file ({what} expected)")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "weights only" in str(e).lower() or "weights_only" in str(e).lower():
            raise ModelFileError(f"{path}: holds Python objects that only an unsafe (weights_only=False) load "
                                 f"could read; refusing to unpickle it ({what} expected)") from None
        raise ModelFileError(f"{path}: not a PyTorch checkpoint ({what} expected; torch.load: {e})") from None
    except Exception as e:  # zip/EOF/format errors of a file that is not a torch.save file at all
        detail = (str(e).strip().splitlines() or [""])[0]
        detail = type(e).__name__ + (f": {detail}" if detail else "")
        raise ModelFileError(f"{path}: not a PyTorch checkpoint ({what} expected; torch.load: {detail})") from None
    for wrapper in ("state_dict", "model"):
        if isinstance(obj, Mapping) and isinstance(obj.get(wrapper), Mapping):
            obj = obj[wrapper]
    if not isinstance(obj, Mapping) or not obj or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items()):
        raise ModelFileError(f"{path}: does not hold a state dict of named tensors ({what} expected)")
    state = dict(obj)
    if all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def _few(keys) -> str:
    keys = sorted(keys)
    shown = ", ".join(keys[:_SHOWN_KEYS])
    return shown + (f", ... ({len(keys)} in all)" if len(keys) > _SHOWN_KEYS else "")


def load_strict(model: nn.Module, state: dict[str, torch.Tensor], path: str | Path, *,
                may_be_absent: Optional[Callable[[str], bool]] = None) -> None:
    """``model.load_state_dict(state, strict=True)``, with a ModelFileError naming ``path`` on any mismatch.

    Keys for which ``may_be_absent(key)`` is true are layers the file cannot know (new modules such as the
    deformable convs' offset branches, or ``num_batches_tracked`` of old checkpoints): where the file lacks
    them they keep the model's current values. Every other key must match in name and shape both ways.
    """
    own = model.state_dict()
    state = dict(state)
    if may_be_absent is not None:
        for key, value in own.items():
            if key not in state and may_be_absent(key):
                state[key] = value
    missing = set(own) - set(state)
    unexpected = set(state) - set(own)
    wrong_shape = [f"{k} {tuple(state[k].shape)} (model: {tuple(own[k].shape)})"
                   for k in sorted(set(own) & set(state)) if state[k].shape != own[k].shape]
    problems = []
    if missing:
        problems.append(f"missing keys: {_few(missing)}")
    if unexpected:
        problems.append(f"unexpected keys: {_few(unexpected)}")
    if wrong_shape:
        problems.append(f"wrong shapes: {', '.join(wrong_shape[:_SHOWN_KEYS])}"
                        + (f", ... ({len(wrong_shape)} in all)" if len(wrong_shape) > _SHOWN_KEYS else ""))
    if problems:
        raise ModelFileError(f"{path}: weights do not fit {type(model).__name__}: " + "; ".join(problems))
    model.load_state_dict(state, strict=True)
