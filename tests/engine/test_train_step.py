"""Model-level invariants of training: every parameter learns, empty images train, non-finite steps are guarded."""
import math

import numpy as np
import pytest
import torch
from toy_planes import tiny_config, write_toy_dataset

from planesegnet.data.coco import PlaneDataset, write_plane_annotations
from planesegnet.data.collate import collate
from planesegnet.engine import trainer as trainer_module
from planesegnet.engine.trainer import Trainer
from planesegnet.errors import PlaneSegError
from planesegnet.losses import compute_losses, loss_weights, match_batch, weighted_sum
from planesegnet.model.backbones.norm import FrozenBatchNorm2d
from planesegnet.model.network import build_model
from planesegnet.utils.io import write_image_atomic


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("toy"), count=4, seed=5, planes=(2, 4), empty=(3,))


def _one_plane_per_level(folder, net):
    """A 128 × 96 image whose planes are the squares of one anchor of each level of ``net`` (clipped to the
    image), at cells far apart, so that every level of the pyramid has a positive whatever the anchor sizes."""
    rng = np.random.default_rng(0)
    (folder / "rgb").mkdir(parents=True)
    write_image_atomic(folder / "rgb/0.png", rng.integers(0, 255, (96, 128, 3)).astype(np.uint8))
    anchors = net.anchors(96, 128)  # (A, 4) cx, cy, w, h; level, row, column, anchor order
    k = net.num_anchors_per_location
    start, masks, centres = 0, [], []
    for h, w in net.feature_sizes(96, 128):
        square = anchors[start:start + h * w * k:k]  # the first (aspect 1) anchor of every cell of this level
        start += h * w * k
        far = [min(((c[:2] - q) ** 2).sum() for q in centres) if centres else 0.0 for c in square]
        cx, cy, aw, ah = square[int(torch.tensor(far).argmax())].tolist()
        x1, y1 = max(0, round(cx - aw / 2)), max(0, round(cy - ah / 2))
        x2, y2 = min(128, round(cx + aw / 2)), min(96, round(cy + ah / 2))
        mask = np.zeros((96, 128), bool)
        mask[y1:y2, x1:x2] = True
        masks.append(mask)
        centres.append(torch.tensor([cx, cy]))
    write_plane_annotations(folder / "annotations.json", [{"id": 1, "file_name": "rgb/0.png", "width": 128,
                                                          "height": 96}], [np.stack(masks)])
    return folder


def test_every_parameter_receives_a_gradient(toy, tmp_path):
    cfg = tiny_config(tmp_path / "levels", tmp_path, pretrained="imagenet")
    torch.manual_seed(0)
    net = build_model(cfg.model).train()
    data = _one_plane_per_level(tmp_path / "levels", net)
    batch = collate([PlaneDataset.from_path(data, input_size=(96, 128), min_instance_area_px=1)[0],
                     PlaneDataset.from_path(toy, input_size=(96, 128))[3]])  # + an image without planes
    anchors = net.anchors(96, 128)
    matched = match_batch([t.boxes for t in batch.targets], anchors)
    per_level = torch.tensor([h * w * 3 for h, w in net.feature_sizes(96, 128)]).cumsum(0)
    levels = torch.bucketize(torch.nonzero(matched[0] >= 0).squeeze(1), per_level, right=True)
    assert levels.unique().tolist() == [0, 1, 2, 3, 4]  # positives on every level of the pyramid
    out = net(batch.images)
    losses = compute_losses(out, batch.targets, matched, anchors, proto_stride=net.proto_stride,
                            maskiou_head=net.maskiou)
    assert net.maskiou is not None and "maskiou" in losses  # the lite config has the mask-IoU head
    weighted_sum(losses, loss_weights(cfg.train.loss)).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f"parameters without gradient: {missing[:5]}"
    assert all(torch.isfinite(p.grad).all() for p in net.parameters())
    # the documented exception: frozen BatchNorm holds buffers, not parameters
    frozen = [m for m in net.modules() if isinstance(m, FrozenBatchNorm2d)]
    assert frozen and not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    assert not any("running" in n for n, _ in net.named_parameters())


def test_images_without_planes_train_without_nan(tmp_path):
    data = write_toy_dataset(tmp_path / "empty", count=2, empty=(0, 1))
    cfg = tiny_config(data, tmp_path / "run", "train.batch_size=2", "train.max_iters=3", "train.lr=1e-3")
    result = Trainer(cfg, progress=False, log=lambda m: None).train()
    assert result.iterations == 3 and result.skipped_steps == 0
    assert result.final_losses["box"] == 0 and result.final_losses["mask"] == 0
    assert all(math.isfinite(v) for v in result.final_losses.values())
    assert result.final_losses["conf"] > 0  # the hardest negatives of an empty image still teach the background
    assert result.model_path.is_file()


def test_non_finite_loss_steps_are_skipped_then_stop(toy, tmp_path, monkeypatch):
    calls = {"n": 0}

    def sometimes_nan(*args, **kwargs):
        losses = compute_losses(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] % 2 == 0:
            losses["mask"] = losses["mask"] * float("nan")
        return losses

    monkeypatch.setattr(trainer_module, "compute_losses", sometimes_nan)
    cfg = tiny_config(toy, tmp_path / "a", "train.batch_size=2", "train.max_iters=4", "train.log_every=1")
    result = Trainer(cfg, progress=False, log=lambda m: None).train()
    assert result.iterations == 4 and result.skipped_steps == 2

    def always_nan(*args, **kwargs):
        losses = compute_losses(*args, **kwargs)
        losses["conf"] = losses["conf"] + float("inf")
        return losses

    monkeypatch.setattr(trainer_module, "compute_losses", always_nan)
    cfg = tiny_config(toy, tmp_path / "b", "train.batch_size=2", "train.max_iters=10", "train.max_nonfinite_steps=3")
    with pytest.raises(PlaneSegError, match=r"stopped at iteration 3: the loss was not finite .* 3 consecutive"):
        Trainer(cfg, progress=False, log=lambda m: None).train()


def test_bad_configs_are_reported(toy, tmp_path):
    with pytest.raises(PlaneSegError, match="train.data is not set"):
        Trainer(tiny_config("", tmp_path))
    with pytest.raises(PlaneSegError, match="train.optimizer='lamb'"):
        Trainer(tiny_config(toy, tmp_path, "train.optimizer=lamb"))
    with pytest.raises(PlaneSegError, match="fewer than one batch"):
        Trainer(tiny_config(toy, tmp_path, "train.batch_size=8"), progress=False, log=lambda m: None).train()
    with pytest.raises(PlaneSegError, match="no checkpoint"):
        Trainer(tiny_config(toy, tmp_path / "none", "train.batch_size=2"), resume=True, progress=False,
                log=lambda m: None).train()


def test_unreadable_image_is_skipped_counted_and_validation_runs_each_epoch(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=4, seed=4)
    (data / "rgb" / "000001.png").write_bytes(b"truncated")
    messages = []
    cfg = tiny_config(data, tmp_path / "run", "train.batch_size=2", "train.epochs=2", f"train.val_data={data}",
                      "train.val_every=1")
    result = Trainer(cfg, progress=False, log=messages.append).train()
    assert result.iterations == 4 and result.skipped_images == 2  # once per epoch, never replaced by another
    assert any("000001.png" in m and "not a readable image" in m for m in messages)
    with open(tmp_path / "run" / "val_log.csv") as f:
        rows = list(__import__("csv").DictReader(f))
    assert [int(r["iter"]) for r in rows] == [2, 4] and all(int(r["val_images"]) == 3 for r in rows)
    assert result.validation["val_images"] == 3 and "mask_AP50" in result.validation


def test_training_after_inference_in_the_same_process(toy, tmp_path):
    # a predict() first fills the network's memoised tensors under torch.inference_mode; training must still work
    from toy_planes import TINY_MODEL

    from planesegnet.api import PlaneSegNet

    PlaneSegNet.from_pretrained("planesegnet_lite", overrides=["model.backbone.pretrained=null", *TINY_MODEL]
                                ).predict(np.zeros((96, 128, 3), np.uint8))
    cfg = tiny_config(toy, tmp_path, "train.batch_size=2", "train.max_iters=1")
    assert Trainer(cfg, progress=False, log=lambda m: None).train().iterations == 1


def test_dice_term_trains_and_is_logged(toy, tmp_path):
    cfg = tiny_config(toy, tmp_path / "run", "train.batch_size=2", "train.max_iters=2", "train.log_every=1",
                      "train.loss.dice_weight=3.0")
    result = Trainer(cfg, progress=False, log=lambda m: None).train()
    assert result.iterations == 2 and result.skipped_steps == 0
    header, *rows = (tmp_path / "run/train_log.csv").read_text().splitlines()
    column = header.split(",").index("dice")
    values = [float(r.split(",")[column]) for r in rows]
    assert len(values) == 2 and all(0.0 < v < math.inf for v in values)
