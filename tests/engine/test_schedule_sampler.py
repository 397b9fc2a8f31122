"""Learning-rate schedule, optimiser groups and the resumable, shardable data order."""
import pytest
import torch

from planesegnet.engine.sampler import EpochBatchSampler
from planesegnet.engine.schedule import build_optimizer, learning_rate


def test_warmup_then_steps():
    kw = dict(base_lr=1e-3, warmup_iters=10, warmup_factor=0.1, steps=(20, 30), gamma=0.1)
    assert learning_rate(0, **kw) == pytest.approx(1e-4)
    assert learning_rate(5, **kw) == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))
    assert learning_rate(10, **kw) == pytest.approx(1e-3)
    assert learning_rate(19, **kw) == pytest.approx(1e-3)
    assert learning_rate(20, **kw) == pytest.approx(1e-4)
    assert learning_rate(35, **kw) == pytest.approx(1e-5)
    assert learning_rate(3, base_lr=0.5) == 0.5


def test_optimizers_and_decay_groups():
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.Conv2d(4, 2, 1))
    for name, cls in (("adam", torch.optim.Adam), ("adamw", torch.optim.AdamW), ("sgd", torch.optim.SGD)):
        opt = build_optimizer(net, name=name, lr=0.1, weight_decay=5e-4)
        assert isinstance(opt, cls)
        decay, no_decay = opt.param_groups
        assert [p.ndim for p in decay["params"]] == [4, 4] and decay["weight_decay"] == 5e-4
        assert [p.ndim for p in no_decay["params"]] == [1, 1] and no_decay["weight_decay"] == 0.0
    with pytest.raises(ValueError, match="expected one of"):
        build_optimizer(net, name="lamb", lr=0.1)


def test_sampler_shards_are_the_single_process_batches():
    single = EpochBatchSampler(11, global_batch_size=4, seed=3)
    shards = [EpochBatchSampler(11, global_batch_size=4, rank=r, world_size=2, seed=3) for r in range(2)]
    assert single.batches_per_epoch == 2 and len(single) == 2  # 11 // 4, the incomplete batch dropped
    for epoch in range(3):
        for s in (single, *shards):
            s.set_epoch(epoch)
        for whole, a, b in zip(single, *shards):
            assert whole == a + b and len(a) == 2
            assert all(e == epoch for e, _ in whole)
    first = [list(single)]
    single.set_epoch(1)
    assert list(single) != first[0]  # a new order each epoch


def test_sampler_resume_skips_batches_and_is_reproducible():
    s = EpochBatchSampler(20, global_batch_size=3, seed=0)
    s.set_epoch(2)
    full = list(s)
    s.set_epoch(2, start_batch=4)
    assert len(s) == 2 and list(s) == full[4:]
    again = EpochBatchSampler(20, global_batch_size=3, seed=0)
    again.set_epoch(2)
    assert list(again) == full
    with pytest.raises(ValueError):
        EpochBatchSampler(10, global_batch_size=3, world_size=2)
