"""Process-group set-up for several training processes (torchrun), and the few collectives the trainer needs.

    ctx = init_distributed("auto")      # reads RANK / WORLD_SIZE / LOCAL_RANK set by torchrun; 1 process otherwise
    ...
    shutdown(ctx)

Backend: NCCL when training on CUDA, gloo on CPU. Under torchrun the rendezvous address comes from its
environment (MASTER_ADDR / MASTER_PORT); tests pass ``init_method="tcp://127.0.0.1:PORT"`` explicitly.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Optional

import torch
import torch.distributed as dist

from ..errors import PlaneSegError


@dataclass(frozen=True)
class DistContext:
    """Where this process sits: rank of world_size processes, its device. world_size 1 = no process group."""
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """auto | cpu | cuda | cuda:N -> torch.device ("cuda" under torchrun means this process's local GPU)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise PlaneSegError(f"train.device={name}: CUDA is not available in this PyTorch build / machine")
        if name == "cuda":
            name = f"cuda:{local_rank % torch.cuda.device_count()}"
    elif name != "cpu":
        raise PlaneSegError(f"train.device={name!r}: expected auto, cpu, cuda or cuda:N")
    return torch.device(name)


def init_distributed(device: str = "auto", *, rank: Optional[int] = None, world_size: Optional[int] = None,
                     init_method: Optional[str] = None, timeout_s: float = 1800.0) -> DistContext:
    """Join the process group torchrun describes (or the one given), or return a single-process context."""
    env = os.environ
    rank = int(env.get("RANK", 0)) if rank is None else rank
    world_size = int(env.get("WORLD_SIZE", 1)) if world_size is None else world_size
    local_rank = int(env.get("LOCAL_RANK", rank))
    dev = resolve_device(device, local_rank)
    if world_size <= 1:
        return DistContext(0, 1, 0, dev)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend, init_method=init_method or "env://", rank=rank, world_size=world_size,
                                timeout=timedelta(seconds=timeout_s))
    return DistContext(rank, world_size, local_rank, dev)


def shutdown(ctx: DistContext) -> None:
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_sum(t: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Sum over processes (in place; returned for convenience). A no-op for one process."""
    if ctx.distributed:
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


def broadcast_object(obj, ctx: DistContext):
    """rank 0's ``obj`` on every process."""
    if not ctx.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]
