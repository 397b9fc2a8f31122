"""A tiny model overfits 4 synthetic images: mask AP50 >= 90 % on those images (COCOeval via planeseg eval's code).

Run through `planeseg train` in a subprocess with OMP_WAIT_POLICY=PASSIVE: on a CPU shared with other jobs,
OpenMP's default spin-waiting makes these small steps up to ~10x slower (the result is the same either way)."""
import os
import subprocess
import sys

import pytest
from toy_planes import TINY_MODEL, write_toy_dataset

from planesegnet.api import PlaneSegNet

# numerically sensitive: 80 training steps: the trajectory follows every rounding; `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def test_tiny_model_overfits_four_images(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=4, seed=1, planes=(2, 3), layout="columns")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "planesegnet", "train", "planesegnet_lite", "model.backbone.pretrained=imagenet",
           *TINY_MODEL, f"train.data={data}", f"train.val_data={data}", f"train.out={out}", "train.val_every=0",
           "train.batch_size=4", "train.max_iters=80", "train.lr=1e-3", "train.warmup_iters=20",
           "train.augment.enabled=false", "train.workers=0", "train.device=cpu", "train.log_every=20",
           "--no-progress"]
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", PYTHONWARNINGS="ignore")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    validation = PlaneSegNet.from_pretrained(out / "model.safetensors").metadata["validation"]
    assert validation["val_images"] == 4
    assert validation["mask_AP50"] >= 90.0, validation
    assert validation["box_AP50"] >= 90.0, validation
    assert (out / "val_log.csv").is_file() and (out / "model_best.safetensors").is_file()
