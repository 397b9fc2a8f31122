"""The order in which training sees the data: reproducible, shardable over processes, and resumable mid-epoch."""
from __future__ import annotations

from typing import Iterator

import numpy as np


class EpochBatchSampler:
    """Batches of ``(epoch, index)`` keys for ``PlaneDataset`` (the key also seeds each sample's augmentation).

    Each epoch is a permutation of the dataset drawn from (seed, epoch) alone, cut into *global* batches of
    ``global_batch_size`` (an incomplete last one is dropped so every process does the same number of steps).
    Process ``rank`` of ``world_size`` takes the slice [rank·b, (rank+1)·b) of every global batch,
    b = global_batch_size / world_size, so one process with batch 2b sees exactly what two processes with b see.

    ``set_epoch(epoch, start_batch=k)`` makes the next iteration skip the first k batches without loading them
    (resuming mid-epoch). Use as ``DataLoader(dataset, batch_sampler=sampler, ...)``: iteration happens in the
    main process, so set_epoch works with persistent workers too.
    """

    def __init__(self, num_items: int, *, global_batch_size: int, rank: int = 0, world_size: int = 1, seed: int = 0,
                 shuffle: bool = True):
        if global_batch_size < 1 or global_batch_size % world_size:
            raise ValueError(f"batch size {global_batch_size} must be a positive multiple of the number of "
                             f"processes ({world_size})")
        self.num_items = int(num_items)
        self.global_batch_size = int(global_batch_size)
        self.per_process = self.global_batch_size // world_size
        self.rank, self.world_size = int(rank), int(world_size)
        self.seed, self.shuffle = int(seed), bool(shuffle)
        self.epoch, self.start_batch = 0, 0

    @property
    def batches_per_epoch(self) -> int:
        return self.num_items // self.global_batch_size

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        self.epoch, self.start_batch = int(epoch), int(start_batch)

    def order(self, epoch: int) -> np.ndarray:
        """(num_items,) the dataset indices of ``epoch`` in visiting order."""
        if not self.shuffle:
            return np.arange(self.num_items)
        return np.random.default_rng([self.seed, int(epoch), 0x5A3D]).permutation(self.num_items)

    def __len__(self) -> int:
        return max(0, self.batches_per_epoch - self.start_batch)

    def __iter__(self) -> Iterator[list]:
        order = self.order(self.epoch)
        for b in range(self.start_batch, self.batches_per_epoch):
            lo = b * self.global_batch_size + self.rank * self.per_process
            yield [(self.epoch, int(i)) for i in order[lo:lo + self.per_process]]
