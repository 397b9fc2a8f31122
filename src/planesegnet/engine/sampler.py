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


class MixtureBatchSampler(EpochBatchSampler):
    """Batches of ``(epoch, source, index, draw)`` keys for ``data.mixture.MixtureDataset``: several datasets
    drawn by weight.

    Each sample's dataset is drawn independently with probability weights[s] / sum(weights) (not in proportion to
    the datasets' sizes); within a dataset the images come in random permutations, one after another, so every
    image is seen once before any is seen again. An epoch is ``sum(sizes)`` draws; the draws of epoch e are a pure
    function of (seed, e), so, as for ``EpochBatchSampler``, every process computes the same global sequence and
    takes its disjoint slice of each global batch, and ``set_epoch(e, start_batch=k)`` resumes exactly.
    ``draw`` is the sample's position in its epoch (it makes a repeated image's augmentation differ).
    """

    def __init__(self, sizes, weights, *, global_batch_size: int, rank: int = 0, world_size: int = 1,
                 seed: int = 0):
        sizes = [int(n) for n in sizes]
        w = np.asarray(weights, dtype=np.float64)
        if len(sizes) != len(w) or not sizes:
            raise ValueError(f"{len(sizes)} dataset sizes for {len(w)} weights")
        if not np.isfinite(w).all() or (w < 0).any() or not w.sum() > 0:
            raise ValueError(f"weights must be finite, >= 0 and not all 0, got {w.tolist()}")
        empty = [k for k, n in enumerate(sizes) if n <= 0 and w[k] > 0]
        if empty:
            raise ValueError(f"dataset {empty[0]} has weight {w[empty[0]]:g} but no images")
        super().__init__(sum(sizes), global_batch_size=global_batch_size, rank=rank, world_size=world_size,
                         seed=seed, shuffle=True)
        self.sizes = sizes
        self.probabilities = w / w.sum()
        self._epoch_counts: dict[int, np.ndarray] = {}
        self._last_draws: tuple = (None, None)  # (epoch, draws): the log asks for the current epoch's often

    def draws(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        """(num_items,) dataset of each position of ``epoch``, (num_items,) image index within that dataset."""
        if self._last_draws[0] == epoch:
            return self._last_draws[1]
        rng = np.random.default_rng([self.seed, int(epoch), 0x4D1C])
        sources = rng.choice(len(self.sizes), size=self.num_items, p=self.probabilities)
        index = np.zeros(self.num_items, dtype=np.int64)
        for s, size in enumerate(self.sizes):
            at = np.flatnonzero(sources == s)
            if at.size:
                rounds = -(-at.size // size)  # ceil: enough permutations for every draw of this dataset
                index[at] = np.concatenate([rng.permutation(size) for _ in range(rounds)])[:at.size]
        self._last_draws = (int(epoch), (sources, index))
        return sources, index

    def __iter__(self) -> Iterator[list]:
        sources, index = self.draws(self.epoch)
        for b in range(self.start_batch, self.batches_per_epoch):
            lo = b * self.global_batch_size + self.rank * self.per_process
            yield [(self.epoch, int(sources[p]), int(index[p]), p) for p in range(lo, lo + self.per_process)]

    def drawn_counts(self, steps: int) -> np.ndarray:
        """(S,) samples drawn from each dataset by all processes together in the first ``steps`` global batches
        of a run (the same number on every process; a resumed run recomputes it)."""
        counts = np.zeros(len(self.sizes), dtype=np.int64)
        bpe = self.batches_per_epoch
        if bpe == 0:
            return counts
        full_epochs, rest = divmod(int(steps), bpe)
        for e in range(full_epochs):
            if e not in self._epoch_counts:
                self._epoch_counts[e] = self._counts(e, bpe)
            counts += self._epoch_counts[e]
        if rest:
            counts += self._counts(full_epochs, rest)
        return counts

    def _counts(self, epoch: int, batches: int) -> np.ndarray:
        sources, _ = self.draws(epoch)
        return np.bincount(sources[:batches * self.global_batch_size], minlength=len(self.sizes))
