"""Stopping at step k and resuming gives exactly the weights of an uninterrupted run of the same length (CPU)."""
import csv
import json

import torch
from toy_planes import tiny_config, write_toy_dataset

from planesegnet.engine.trainer import CHECKPOINT_FORMAT, Trainer
from planesegnet.model.checkpoint import read_model_file

QUIET = dict(progress=False, log=lambda m: None)


def test_resume_equals_uninterrupted_run(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=5, seed=2)
    # 5 images, batch 2: 2 iterations per epoch; stopping at 3 is mid-epoch; augmentation on, Adam
    common = ("train.batch_size=2", "train.max_iters=5", "train.lr=1e-3", "train.log_every=1")
    full = Trainer(tiny_config(data, tmp_path / "full", *common, pretrained="imagenet"), **QUIET).train()
    part = Trainer(tiny_config(data, tmp_path / "part", *common, pretrained="imagenet"), stop_at_iter=3,
                   **QUIET).train()
    assert part.interrupted and part.iterations == 3 and part.model_path is None
    ckpt = torch.load(part.checkpoint_path, weights_only=True)  # tensors and plain values only
    assert ckpt["format"] == CHECKPOINT_FORMAT and ckpt["step"] == 3
    resumed = Trainer(tiny_config(data, tmp_path / "part", *common, pretrained="imagenet"), resume=True,
                      **QUIET).train()
    assert resumed.iterations == 5 and not resumed.interrupted

    _, weights_full, meta = read_model_file(full.model_path)
    _, weights_resumed, _ = read_model_file(resumed.model_path)
    assert weights_full.keys() == weights_resumed.keys()
    different = [k for k in weights_full if not torch.equal(weights_full[k], weights_resumed[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"
    assert meta["iterations"] == 5 and meta["seed"] == 0 and set(meta["final_losses"]) >= {"conf", "box", "mask"}

    # the resumed part really trained: the weights moved after iteration 3
    assert not torch.equal(weights_full["head.cls.weight"], ckpt["model"]["head.cls.weight"])
    # the CSV log has each iteration once, the rows after the checkpoint were not duplicated
    with open(tmp_path / "part" / "train_log.csv") as f:
        assert [int(r["iter"]) for r in csv.DictReader(f)] == [1, 2, 3, 4, 5]


def test_resuming_an_older_checkpoint_notes_only_real_changes(tmp_path):
    """A checkpoint written before a config key existed (here: train.loss.dice_weight, removed from its saved
    config) resumes without a 'changed config' note while the key keeps its default; a changed value is noted."""
    data = write_toy_dataset(tmp_path / "data", count=2, seed=2)
    common = ("train.batch_size=2", "train.max_iters=2", "train.lr=1e-3")
    part = Trainer(tiny_config(data, tmp_path / "run", *common), stop_at_iter=1, **QUIET).train()
    ckpt = torch.load(part.checkpoint_path, weights_only=True)
    saved = json.loads(ckpt["config"])
    del saved["train"]["loss"]["dice_weight"]
    ckpt["config"] = json.dumps(saved)
    torch.save(ckpt, part.checkpoint_path)

    def notes(*extra):
        messages = []
        trainer = Trainer(tiny_config(data, tmp_path / "run", *common, *extra), resume=True, progress=False,
                          log=messages.append)
        trainer._load_checkpoint(part.checkpoint_path)
        return [m for m in messages if "resuming with changed" in m]

    assert notes() == []
    assert notes("train.loss.dice_weight=2.0") == [
        "note: resuming with changed train.loss: the run is no longer the continuation of the interrupted one"]
