"""Shared fixtures. Real third-party frames live in ../shared/data/real (never copied into the repo);
tests that need them skip cleanly where that folder is absent."""
from __future__ import annotations

import os
from pathlib import Path

# Passive OpenMP waiting: where several processes share few cores, spinning threads make small torch steps
# 10x slower (measured); must be set before torch is imported, and is inherited by subprocess tests.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get("PLANESEG_REAL_DATA", REPO.parent / "shared" / "data" / "real"))

torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture(scope="session")
def real_data() -> Path:
    """../shared/data/real, or skip."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real data folder {REAL_DATA} is absent")
    return REAL_DATA


def real_dir(name: str) -> Path:
    """One folder of ../shared/data/real, or skip."""
    p = REAL_DATA / name
    if not p.is_dir():
        pytest.skip(f"real data folder {p} is absent")
    return p


def planeseg(*args, check: bool = True, timeout: int = 300):
    """Run ``python -m planesegnet ARGS`` in a subprocess; with check, fail with its output on a non-zero exit."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "planesegnet", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"exit {proc.returncode}\nstdout:{proc.stdout}\nstderr:{proc.stderr}")
    return proc


def save_tiny_model(tmp_path_factory, overrides) -> Path:
    """A randomly initialised lite model with ``overrides`` saved as a model file (seeded)."""
    from planesegnet import PlaneSegNet

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    PlaneSegNet.from_pretrained("planesegnet_lite", overrides=overrides).save(path)
    return path
