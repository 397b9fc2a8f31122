"""Model files: safetensors weights with the full model config as JSON metadata, so one file rebuilds the network.
Nothing is ever unpickled."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import torch

from ..config import ModelConfig, from_dict, to_dict
from ..errors import ModelFileError
from ..utils.io import atomic_path

FORMAT = "planesegnet-model/1"


def save_model_file(path, state_dict: dict, cfg: ModelConfig, *, metadata: dict | None = None) -> Path:
    """Write weights + config atomically. Extra metadata values must be JSON-serialisable."""
    from safetensors.torch import save_file

    meta = {"format": FORMAT, "config": json.dumps(to_dict(cfg))}
    for k, v in (metadata or {}).items():
        meta[k] = v if isinstance(v, str) else json.dumps(v)
    tensors = {k: v.detach().contiguous().cpu() for k, v in state_dict.items()}
    path = Path(path)
    with atomic_path(path) as tmp:
        mode = tmp.stat().st_mode
        save_file(tensors, str(tmp), metadata=meta)
        tmp.chmod(mode)  # save_file re-creates the file; keep the usual permissions
    return path


def _read_header(path: Path) -> dict:
    """The safetensors JSON header, checked by hand first so that a wrong file gives a clear message."""
    if not path.exists():
        raise ModelFileError(f"{path}: no such model file")
    if path.is_dir():
        raise ModelFileError(f"{path}: is a directory, not a model file")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) < 8:
            raise ModelFileError(f"{path}: not a PlaneSegNet model file (too short: {size} bytes)")
        (n,) = struct.unpack("<Q", head)
        if n <= 0 or n > min(size - 8, 100_000_000):
            kind = " (it looks like a pickle / torch .pth file; those are never loaded)" if head[:1] in (b"\x80", b"PK") else ""
            raise ModelFileError(f"{path}: not a PlaneSegNet model file (no safetensors header){kind}")
        try:
            header = json.loads(f.read(n))
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ModelFileError(f"{path}: not a PlaneSegNet model file (corrupt safetensors header)") from None
    meta = header.get("__metadata__") or {}
    if meta.get("format") != FORMAT or "config" not in meta:
        raise ModelFileError(f"{path}: a safetensors file, but not a PlaneSegNet model file (no embedded config)")
    return meta


def read_model_file(path) -> tuple[ModelConfig, dict, dict]:
    """-> (ModelConfig, state_dict, metadata). Raises ModelFileError naming the file on anything wrong."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    meta = _read_header(path)
    try:
        cfg = from_dict(ModelConfig, json.loads(meta["config"]), "model")
    except (ValueError, TypeError, json.JSONDecodeError) as e:
        raise ModelFileError(f"{path}: embedded config is invalid ({e})") from None
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise ModelFileError(f"{path}: corrupt weights ({e})") from None
    extra = {}
    for k, v in meta.items():
        if k in ("format", "config"):
            continue
        try:
            extra[k] = json.loads(v)
        except json.JSONDecodeError:
            extra[k] = v
    return cfg, state, extra


def load_state_strict(model: torch.nn.Module, state: dict, path) -> None:
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ModelFileError(f"{path}: weights do not fit the embedded config "
                             f"(missing {list(missing)[:3]}, unexpected {list(unexpected)[:3]})")
