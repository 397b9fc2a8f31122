"""The mask-IoU head (YOLACT++ re-scoring): its target, its input resampling, its training and its use."""
import pytest
import torch
from toy_planes import tiny_config, write_toy_dataset

from planesegnet.engine.trainer import Trainer
from planesegnet.errors import PlaneSegError
from planesegnet.losses.losses import mask_iou_targets
from planesegnet.model.maskiou import MaskIoUHead, box_shape_features, crop_resample
from planesegnet.ops.letterbox import Letterbox
from planesegnet.ops.postprocess import Detections, assemble

QUIET = dict(progress=False, log=lambda m: None)


def test_target_is_the_iou_of_the_assembled_mask_with_its_ground_truth():
    # 6x6 prototype grid, two positives. Mask 0 (logit > 0) covers rows 0-2, cols 0-3 (12 px) but its box is
    # cols 0-2 only, so 9 px count; its ground truth covers rows 0-2, cols 1-4 (12 px, soft 0.8). Inside the
    # box the overlap is rows 0-2 x cols 1-2 = 6 px; union = 9 + 12 - 6 = 15 -> IoU 0.4.
    logits = torch.full((2, 6, 6), -4.0)
    logits[0, 0:3, 0:4] = 3.0
    target = torch.zeros(2, 6, 6)
    target[0, 0:3, 1:5] = 0.8
    target[0, 5, 5] = 0.3  # soft value below 0.5: not ground truth
    # mask 1 equals its ground truth exactly -> 1.0
    logits[1, 4:6, 0:2] = 2.0
    target[1, 4:6, 0:2] = 1.0
    boxes = torch.tensor([[0.0, 0.0, 3.0, 3.0], [0.0, 4.0, 2.0, 6.0]])
    assert mask_iou_targets(logits, target, boxes).tolist() == pytest.approx([0.4, 1.0])
    # an ignore region over column 1 (weight 0) removes 3 px of overlap and 3 of ground truth from mask 0:
    # pred 6 px, gt 9 px, overlap 3 -> 3 / 12
    weights = torch.ones(6, 6)
    weights[:, 1] = 0.0
    assert mask_iou_targets(logits, target, boxes, weights)[0].item() == pytest.approx(0.25)


def test_crop_resample_reads_the_box_interior():
    probs = torch.zeros(1, 8, 8)
    probs[0, 2:4, 4:8] = 1.0  # a 2x4 block
    out = crop_resample(probs, torch.tensor([[4.0, 2.0, 8.0, 4.0]]), size=4)
    assert out.shape == (1, 1, 4, 4)
    # the box is exactly the block: every sample inside it reads ~1 (bilinear at the block's edge reads 0.5-1)
    assert float(out.min()) >= 0.5 and float(out.mean()) > 0.75
    empty = crop_resample(probs, torch.tensor([[0.0, 5.0, 3.0, 8.0]]), size=4)
    assert float(empty.abs().max()) == 0.0
    feats = box_shape_features(torch.tensor([[0.0, 0.0, 4.0, 2.0]]), (8, 8))
    assert feats[0].tolist() == pytest.approx([torch.log(torch.tensor(2.0)).item(),
                                               torch.log(torch.tensor(8 / 64)).item()])


def test_the_head_learns_to_tell_good_masks_from_bad():
    torch.manual_seed(0)
    head = MaskIoUHead(size=16)
    opt = torch.optim.Adam(head.parameters(), lr=3e-3)
    # good masks fill their box (IoU 0.9), bad ones are a speckle (IoU 0.2)
    good = torch.full((16, 12, 12), 4.0)
    bad = torch.full((16, 12, 12), -4.0)
    bad[:, ::3, ::3] = 4.0
    logits = torch.cat([good, bad])
    boxes = torch.tensor([[0.0, 0.0, 12.0, 12.0]]).expand(32, 4)
    target = torch.cat([torch.full((16,), 0.9), torch.full((16,), 0.2)])
    for _ in range(150):
        loss = torch.nn.functional.smooth_l1_loss(head.score(logits, boxes), target, beta=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
    pred = head.score(logits, boxes).detach()
    assert float(pred[:16].mean()) > 0.75 and float(pred[16:].mean()) < 0.35


def test_assemble_with_the_learned_scorer():
    proto = torch.zeros(4, 4, 1)
    proto[:2, :, 0] = 1.0
    det = Detections(boxes=torch.tensor([[0.0, 0.0, 4.0, 2.0], [0.0, 2.0, 4.0, 4.0]]),
                     scores=torch.tensor([0.9, 0.8]), coefficients=torch.tensor([[5.0], [5.0]]))
    lb = Letterbox.fit(4, 4, 4, 4)
    # a scorer that prefers the second detection: the order flips, the scores are the products
    planes = assemble(det, proto, lb, proto_stride=1, rescore="maskiou",
                      mask_scorer=lambda logits, boxes: torch.tensor([0.5, 1.0]))
    assert planes.scores.tolist() == pytest.approx([0.8, 0.45])
    with pytest.raises(ValueError, match="mask_scorer"):
        assemble(det, proto, lb, proto_stride=1, rescore="maskiou")


def test_training_only_the_maskiou_head(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=2, seed=5)
    common = ("train.batch_size=2", "train.max_iters=2", "train.lr=1e-3", "train.log_every=1",
              "model.maskiou_head=true")
    base = Trainer(tiny_config(data, tmp_path / "a", *common), **QUIET).train()
    frozen = ("train.freeze=[backbone, fpn, protonet, head, semantic_head]", f"train.init={base.model_path}")
    tuned = Trainer(tiny_config(data, tmp_path / "b", *common, *frozen), **QUIET).train()
    from planesegnet.model.checkpoint import read_model_file

    _, before, _ = read_model_file(base.model_path)
    _, after, meta = read_model_file(tuned.model_path)
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(k.startswith("maskiou.") for k in moved), sorted(moved)[:5]
    assert "maskiou" in meta["final_losses"]
    with pytest.raises(PlaneSegError, match="not a module"):
        Trainer(tiny_config(data, tmp_path / "c", *common, "train.freeze=[bogus]"), **QUIET).train()


def test_an_exported_onnx_file_carries_the_head(tmp_path):
    import numpy as np

    from planesegnet import PlaneSegNet
    from planesegnet.engine.export import export_onnx

    overrides = ["model.backbone.pretrained=null", "model.input.width=96", "model.input.height=64",
                 "model.maskiou_head=true", "model.post.rescore=maskiou"]
    model = PlaneSegNet.from_pretrained("planesegnet_lite", overrides=overrides)
    with torch.no_grad():
        model.network.maskiou.fc.bias.fill_(0.7)  # something the file must carry
    export_onnx(model, tmp_path / "m.onnx")
    onnx_model = PlaneSegNet.from_pretrained(tmp_path / "m.onnx")
    assert torch.equal(onnx_model.maskiou_head.fc.bias, model.network.maskiou.fc.bias)
    rgb = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    a, b = model.predict(rgb, score_threshold=0.0), onnx_model.predict(rgb, score_threshold=0.0)
    assert len(a) == len(b)
    # same rescored scores from two runtimes: float32 differences of ~1e-5 (see test_onnx_export) at most
    assert torch.allclose(a.scores, b.scores, atol=1e-4)
