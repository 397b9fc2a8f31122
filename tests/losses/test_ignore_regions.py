"""Ignore regions (iscrowd annotations) in matching and the losses: nothing inside one counts, nothing outside
one changes."""
import json
import math

import pytest
import torch
from toy_planes import tiny_config, write_toy_dataset

from planesegnet.engine.trainer import Trainer
from planesegnet.errors import PlaneSegError
from planesegnet.losses import (BACKGROUND, IGNORE, compute_losses, confidence_loss, ignore_anchors, ignore_fraction,
                                ignore_weighted_targets, match_batch)
from planesegnet.model.network import NetworkOutput
from planesegnet.ops.boxes import cxcywh_to_xyxy
from planesegnet.utils.rle import encode

SIZE = 32  # input 32 × 32: prototypes at stride 4 (8 × 8), semantic logits at stride 8 (4 × 4)


class _Targets:
    def __init__(self, boxes, masks, ignore=None):
        self.boxes = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)
        self.masks = masks
        self.labels = torch.ones(len(self.boxes), dtype=torch.long)
        self.ignore = ignore


def _anchors():
    """cx, cy, w, h: 16 anchors of 8 px on a stride-8 grid, 4 of 16 px on a stride-16 grid, one of 32 px."""
    rows = [[4. + 8 * i, 4. + 8 * j, 8., 8.] for j in range(4) for i in range(4)]
    rows += [[8. + 16 * i, 8. + 16 * j, 16., 16.] for j in range(2) for i in range(2)]
    rows.append([16., 16., 32., 32.])
    return torch.tensor(rows)


def _outputs(anchors, hard=(), seed=0):
    """Random network outputs for one image; anchors in ``hard`` look like planes (the hardest negatives)."""
    g = torch.Generator().manual_seed(seed)
    a, k = len(anchors), 3
    class_logits = torch.randn(1, a, 2, generator=g)
    class_logits[0, list(hard), 1] = 5.0
    return NetworkOutput(torch.randn(1, a, 4, generator=g), class_logits, torch.randn(1, a, k, generator=g).tanh(),
                         torch.rand(1, SIZE // 4, SIZE // 4, k, generator=g),
                         torch.randn(1, 1, SIZE // 8, SIZE // 8, generator=g))


def _quadrant():
    ignore = torch.zeros((SIZE, SIZE), dtype=torch.bool)
    ignore[:16, 16:] = True  # top-right quadrant: whole cells of both grids
    return ignore


def test_ignore_fraction_by_hand():
    ignore = torch.zeros((8, 8), dtype=torch.bool)
    ignore[:4, :4] = True
    boxes = torch.tensor([[0., 0., 4., 4.], [0., 0., 8., 8.], [2., 2., 6., 6.], [-4., -4., 4., 4.],
                          [0.6, 0.6, 1.4, 1.4], [4., 4., 8., 8.]])
    # whole region; 16 of 64; 4 of 16; 16 of 64 (pixels beyond the image count in the area); no pixel centre; none
    assert ignore_fraction(boxes, ignore).tolist() == [1.0, 0.25, 0.25, 0.25, 0.0, 0.0]


def test_anchors_mostly_inside_become_ignored_positives_stay():
    anchors = _anchors()
    ignore = _quadrant()
    masks = torch.zeros((1, SIZE, SIZE), dtype=torch.bool)
    masks[0, :16, 16:24] = True  # a plane inside the region: its positives stay positives
    gt = [torch.tensor([[16., 0., 24., 16.]])]
    plain = match_batch(gt, anchors)
    masked = match_batch(gt, anchors, ignore_masks=[ignore])
    inside = ignore_fraction(cxcywh_to_xyxy(anchors), ignore) >= 0.5
    changed = plain != masked
    assert changed.any() and bool((masked[changed] == IGNORE).all())
    assert torch.equal(changed[0], inside & (plain[0] < 0))
    assert bool((masked[plain >= 0] == plain[plain >= 0]).all()) and int((plain >= 0).sum()) >= 1
    # no ignore region, or an empty one: the same matching, the same tensor
    row = plain[0]
    assert ignore_anchors(row, cxcywh_to_xyxy(anchors), None) is row
    assert torch.equal(match_batch(gt, anchors, ignore_masks=[torch.zeros_like(ignore)]), plain)


def test_an_ignore_region_away_from_the_planes_changes_no_loss_outside_it():
    anchors = _anchors()
    ignore = _quadrant()
    masks = torch.zeros((1, SIZE, SIZE), dtype=torch.bool)
    masks[0, :, :8] = True  # the left strip; its box [0, 0, 8, 32] does not reach the region
    plain_t = _Targets([[0, 0, 8, 32]], masks)
    ignore_t = _Targets([[0, 0, 8, 32]], masks, ignore)
    in_region = torch.nonzero(ignore_fraction(cxcywh_to_xyxy(anchors), ignore) >= 0.5).squeeze(1)
    out = _outputs(anchors, hard=in_region.tolist())
    m_plain = match_batch([plain_t.boxes], anchors)
    m_ignore = match_batch([ignore_t.boxes], anchors, ignore_masks=[ignore])
    plain = compute_losses(out, [plain_t], m_plain, anchors, proto_stride=4)
    masked = compute_losses(out, [ignore_t], m_ignore, anchors, proto_stride=4)
    assert torch.equal(plain["box"], masked["box"]) and torch.equal(plain["mask"], masked["mask"])
    # without the region OHEM took the hard anchors inside it; with it, the loss is the one without those anchors
    assert not torch.isclose(plain["conf"], masked["conf"])
    targets = (m_plain >= 0).long()
    targets[0, in_region] = -1
    assert float(masked["conf"]) == pytest.approx(float(confidence_loss(out.class_logits, targets)), rel=1e-6)
    # semantic: the same per-pixel terms, less those of the ignored cells (rows 0-1, columns 2-3 at stride 8)
    sem_bce = torch.nn.functional.binary_cross_entropy_with_logits(out.semantic_logits, torch.zeros(1, 1, 4, 4),
                                                                   reduction="none")
    expected = float(plain["semantic"]) - float(sem_bce[0, 0, :2, 2:].sum()) / 16
    assert float(masked["semantic"]) == pytest.approx(expected, rel=1e-6)

    # whatever the network says inside the region, the losses with it do not move; without it they do
    moved = out._replace(class_logits=out.class_logits.clone(), semantic_logits=out.semantic_logits.clone())
    moved.class_logits[0, in_region] = torch.tensor([-3.0, 7.0])
    moved.semantic_logits[0, 0, :2, 2:] = 9.0
    again = compute_losses(moved, [ignore_t], m_ignore, anchors, proto_stride=4)
    assert all(torch.equal(again[k], masked[k]) for k in masked)
    moved_plain = compute_losses(moved, [plain_t], m_plain, anchors, proto_stride=4)
    assert not torch.isclose(moved_plain["conf"], plain["conf"]) and not torch.isclose(moved_plain["semantic"],
                                                                                       plain["semantic"])


def test_ignored_pixels_inside_a_plane_box_leave_the_mask_loss():
    anchors = _anchors()
    ignore = _quadrant()
    masks = torch.zeros((1, SIZE, SIZE), dtype=torch.bool)
    masks[0, :, :8] = True
    masks[0, 24:, :] = True  # an L: its box is the whole image, the region is in the box but off the plane
    plain_t = _Targets([[0, 0, SIZE, SIZE]], masks)
    ignore_t = _Targets([[0, 0, SIZE, SIZE]], masks, ignore)
    out = _outputs(anchors)
    matched = match_batch([plain_t.boxes], anchors)
    masked = compute_losses(out, [ignore_t], matched, anchors, proto_stride=4)
    plain = compute_losses(out, [plain_t], matched, anchors, proto_stride=4)
    moved = out._replace(prototypes=out.prototypes.clone())
    moved.prototypes[0, :4, 4:] = 3.0  # the prototype cells of the region (stride 4)
    assert torch.equal(compute_losses(moved, [ignore_t], matched, anchors, proto_stride=4)["mask"], masked["mask"])
    assert not torch.isclose(compute_losses(moved, [plain_t], matched, anchors, proto_stride=4)["mask"],
                             plain["mask"])


def test_ignore_weighted_targets_of_a_partly_ignored_cell():
    masks = torch.zeros((1, 4, 4), dtype=torch.bool)
    masks[0, :2, :1] = True  # cell (0, 0) of 2 × 2: plane in its left column
    ignore = torch.zeros((4, 4), dtype=torch.bool)
    ignore[:2, 1] = True  # and ignored in its right column
    targets, weights = ignore_weighted_targets(masks, ignore, stride=2, out_size=(2, 2))
    # the cell is half ignored (weight 0.5) and all of its non-ignored half is plane (target 1)
    assert weights.tolist() == [[0.5, 1.0], [1.0, 1.0]] and targets.tolist() == [[[1.0, 0.0], [0.0, 0.0]]]


def test_an_all_ignore_image_gives_finite_losses_and_gradients():
    anchors = _anchors()
    out = _outputs(anchors)
    leaves = [t.requires_grad_() for t in out]
    t = _Targets([], torch.zeros((0, SIZE, SIZE), dtype=torch.bool), torch.ones((SIZE, SIZE), dtype=torch.bool))
    matched = match_batch([t.boxes], anchors, ignore_masks=[t.ignore])
    assert bool((matched == IGNORE).all())  # every anchor lies in the image, so wholly in the region
    losses = compute_losses(out, [t], matched, anchors, proto_stride=4)
    assert all(math.isfinite(float(v.detach())) for v in losses.values())
    assert losses["semantic"].item() == 0 and losses["mask"].item() == 0 and losses["conf"].item() == 0
    sum(losses.values()).backward()
    assert all(x.grad is not None and torch.isfinite(x.grad).all() for x in leaves)
    assert BACKGROUND not in matched.tolist()


def test_training_with_an_all_ignore_image_has_no_nan(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=3, seed=4, empty=(0,))
    ann = json.loads((data / "annotations.json").read_text())
    everything = torch.ones((96, 128), dtype=torch.bool).numpy()
    ann["annotations"].append({"id": 999, "image_id": 1, "category_id": 1, "iscrowd": 1,
                               "segmentation": encode(everything), "area": int(everything.sum())})
    (data / "annotations.json").write_text(json.dumps(ann))
    # batch 3: every step holds the all-ignore image
    cfg = tiny_config(data, tmp_path / "run", "train.batch_size=3", "train.max_iters=3", "train.lr=1e-3")
    result = Trainer(cfg, progress=False, log=lambda m: None).train()
    assert result.iterations == 3 and result.skipped_steps == 0
    assert all(math.isfinite(v) for v in result.final_losses.values())


class _KindTargets(_Targets):
    def __init__(self, boxes, masks, ignore, mask_ignore):
        super().__init__(boxes, masks, ignore)
        self.mask_ignore = mask_ignore


def test_a_kind_of_ignore_region_made_background_for_masks_only():
    """train.loss.mask_background: the region's pixels count as background in the mask loss (as with no region
    at all) while matching, the confidence and the semantic loss still ignore them."""
    anchors = _anchors()
    ignore = _quadrant()
    masks = torch.zeros((1, SIZE, SIZE), dtype=torch.bool)
    masks[0, :, :8] = True
    masks[0, 24:, :] = True  # an L: its box is the whole image, the region is in the box but off the plane
    boxes = [[0, 0, SIZE, SIZE]]
    plain_t, ignore_t = _Targets(boxes, masks), _Targets(boxes, masks, ignore)
    background_t = _KindTargets(boxes, masks, ignore, torch.zeros_like(ignore))  # every region is background
    in_region = torch.nonzero(ignore_fraction(cxcywh_to_xyxy(anchors), ignore) >= 0.5).squeeze(1)
    out = _outputs(anchors, hard=in_region.tolist())
    matched = match_batch([plain_t.boxes], anchors, ignore_masks=[ignore])
    kw = dict(proto_stride=4, maskiou_head=None)
    plain = compute_losses(out, [plain_t], matched, anchors, **kw)
    masked = compute_losses(out, [ignore_t], matched, anchors, **kw)
    background = compute_losses(out, [background_t], matched, anchors, **kw)
    assert torch.equal(background["mask"], plain["mask"]) and not torch.isclose(background["mask"], masked["mask"])
    assert torch.equal(background["conf"], masked["conf"]) and torch.equal(background["semantic"], masked["semantic"])
    # half of the region background, half still ignored: the mask loss moves with the background half only
    half = ignore.clone()
    half[:16, 24:] = False
    half_t = _KindTargets(boxes, masks, ignore, half)
    base = compute_losses(out, [half_t], matched, anchors, **kw)["mask"]
    for cols, moves in ((slice(4, 6), False), (slice(6, 8), True)):  # prototype columns of x 16-24 and 24-32
        moved = out._replace(prototypes=out.prototypes.clone())
        moved.prototypes[0, :4, cols] = 3.0
        again = compute_losses(moved, [half_t], matched, anchors, **kw)["mask"]
        assert bool(~torch.isclose(again, base)) == moves


def test_training_with_a_kind_of_ignore_region_as_mask_background(tmp_path):
    data = write_toy_dataset(tmp_path / "data", count=3, seed=4)
    ann = json.loads((data / "annotations.json").read_text())
    strip = torch.zeros((96, 128), dtype=torch.bool)
    strip[:8] = True
    ann["annotations"].append({"id": 999, "image_id": 1, "category_id": 1, "iscrowd": 1, "ignore": "fragments",
                               "segmentation": encode(strip.numpy()), "area": int(strip.sum())})
    (data / "annotations.json").write_text(json.dumps(ann))
    base = ("train.batch_size=3", "train.max_iters=2", "train.lr=1e-3")
    misspelt = tiny_config(data, tmp_path / "bad", *base, "train.loss.mask_background=[fragmnets]")
    with pytest.raises(PlaneSegError, match=r"'fragmnets'.*fragments 1"):
        Trainer(misspelt, progress=False, log=lambda m: None).train()
    messages = []
    cfg = tiny_config(data, tmp_path / "run", *base, "train.loss.mask_background=[fragments]")
    result = Trainer(cfg, progress=False, log=messages.append).train()
    assert result.iterations == 2 and all(math.isfinite(v) for v in result.final_losses.values())
    assert any("fragments (1 regions) are background in the mask loss" in m for m in messages)
