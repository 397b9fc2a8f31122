"""train.init: fine-tuning starts from a model file's tensors wherever names and shapes fit."""
import pytest
import torch
from toy_planes import tiny_config, write_toy_dataset

from planesegnet.engine.trainer import Trainer
from planesegnet.errors import PlaneSegError
from planesegnet.model.checkpoint import read_model_file

QUIET = dict(progress=False, log=lambda m: None)


def test_init_loads_matching_tensors_and_leaves_new_ones_fresh(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=2, seed=4)
    common = ("train.batch_size=2", "train.max_iters=1", "train.lr=1e-12", "train.log_every=1")
    first = Trainer(tiny_config(data, tmp_path / "a", *common), **QUIET).train()
    messages = []
    # a different ProtoNet tail: its reduce/post/project convs cannot come from the file, everything else can
    trainer = Trainer(tiny_config(data, tmp_path / "b", *common, f"train.init={first.model_path}",
                                  "model.protonet.post_channels=8"), progress=False, log=messages.append)
    second = trainer.train()
    _, before, _ = read_model_file(first.model_path)
    _, after, _ = read_model_file(second.model_path)
    # lr 1e-12: one Adam step moves a weight by ~1e-12, so loaded tensors equal the file's to that precision
    for key in ("backbone._conv_stem.weight", "fpn.lateral.0.weight", "head.cls.weight", "protonet.pre.0.weight"):
        assert torch.allclose(after[key], before[key], atol=1e-9, rtol=0), key
    assert after["protonet.reduce.0.weight"].shape != before["protonet.reduce.0.weight"].shape
    assert after["protonet.project.weight"].shape != before["protonet.project.weight"].shape
    line = next(m for m in messages if "train.init=" in m)
    assert "tensors loaded" in line and "protonet.project.weight" in line


def test_init_that_fits_nothing_is_an_error(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=2, seed=4)
    bogus = tmp_path / "not_a_model.safetensors"
    bogus.write_bytes(b"nonsense")
    with pytest.raises(PlaneSegError, match="not_a_model"):
        Trainer(tiny_config(data, tmp_path / "c", "train.max_iters=1", "train.batch_size=2",
                            f"train.init={bogus}"), **QUIET).train()
