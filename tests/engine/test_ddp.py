"""Two gloo processes under torchrun (127.0.0.1 only) learn what one process learns from the same global batch."""
import os
import socket
import subprocess
import sys

import pytest
import torch
from toy_planes import TINY_MODEL, tiny_config, write_toy_dataset

from planesegnet.engine.trainer import Trainer
from planesegnet.model.checkpoint import read_model_file
from planesegnet.model.network import build_model

# numerically sensitive: two processes vs one: float32 sums in another order; `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_ddp_matches_single_process(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=4, seed=7)
    # SGD: the update is linear in the gradient, so the comparison is not blurred by Adam's normalisation
    common = ["train.batch_size=4", "train.max_iters=3", "train.optimizer=sgd", "train.lr=0.02",
              "train.log_every=1"]
    # one thread, as each torchrun process below: kernels then sum in the same order, and what is left is DDP's
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        single = Trainer(tiny_config(data, tmp_path / "single", *common, pretrained="imagenet"), progress=False,
                         log=lambda m: None).train()
    finally:
        torch.set_num_threads(threads)

    env = dict(os.environ, OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE", GLOO_SOCKET_IFNAME="lo",
               PYTHONWARNINGS="ignore")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes=1", "--nproc_per_node=2",
           "--master_addr=127.0.0.1", f"--master_port={_free_port()}", "-m", "planesegnet", "train",
           "planesegnet_lite", "model.backbone.pretrained=imagenet", *TINY_MODEL, f"train.data={data}",
           f"train.out={tmp_path / 'ddp'}", "train.workers=0", "train.warmup_iters=0", "train.device=cpu",
           "train.tensorboard=false", *common, "--no-progress"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]

    _, w_single, _ = read_model_file(single.model_path)
    _, w_ddp, meta = read_model_file(tmp_path / "ddp" / "model.safetensors")
    assert meta["processes"] == 2 and meta["iterations"] == 3
    worst, key = max((float((w_single[k] - w_ddp[k]).abs().max()), k) for k in w_single)
    torch.manual_seed(0)  # the trainer's initialisation (train.seed = 0)
    w_init = build_model(tiny_config(data, tmp_path, pretrained="imagenet").model).state_dict()
    moved = max(float((w_single[k] - w_init[k]).abs().max()) for k in w_single if w_single[k].is_floating_point())
    # What differs is only the order of float32 sums: batch 4 in one process vs 2 + 2 averaged by all-reduce, and
    # the kernels oneDNN picks for each batch size (AVX2 or AVX-512). That moves weights by a small fraction of the
    # largest update, also in tensors whose gradient is a near-cancelling sum (measured: 5e-4 of it with AVX-512
    # kernels, 2e-5 with the AVX2 cap). Any DDP error (gradients summed instead of averaged, a shard missing or
    # seen twice) changes the updates by tens of percent. 1 % of the largest update lies between the two.
    assert worst < 0.01 * moved, f"DDP weights differ from the single process by up to {worst} ({key}), " \
                                 f"the largest update is {moved}"
    # the comparison is not vacuous: three steps moved the head far more than that from its initialisation
    assert float((w_single["head.cls.weight"] - w_init["head.cls.weight"]).abs().max()) > 100 * max(worst, 1e-7)
