"""Each loss term on a tiny example computed by hand, and the assembled named dict."""
import math

import pytest
import torch

from planesegnet.losses import (BACKGROUND, IGNORE, box_loss, compute_losses, confidence_loss, dice_loss,
                                downsample_masks, loss_weights, mask_loss, semantic_loss, weighted_sum)
from planesegnet.model.network import NetworkOutput
from planesegnet.ops.masks import assemble_mask_logits

# numerically sensitive: losses against hand-computed values (vectorised exp/log); `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def _f(t) -> float:
    return float(t.detach()) if isinstance(t, torch.Tensor) else float(t)


def softplus(x):
    return math.log1p(math.exp(x))


def test_downsample_masks_is_cell_coverage_with_padding_outside():
    mask = torch.tensor([[[1, 1, 0],
                          [1, 0, 0],
                          [0, 0, 1]]], dtype=torch.bool)
    # 3 × 3 padded to 4 × 4; cells of 2 × 2
    out = downsample_masks(mask, stride=2, out_size=(2, 2))
    assert out.tolist() == [[[0.75, 0.0], [0.0, 0.25]]]


def test_confidence_loss_hard_negative_mining():
    # one image, 4 anchors, classes (background, plane)
    logits = torch.tensor([[[0.0, 2.0],     # positive
                            [0.0, 1.0],     # negative, background loss softplus(1) = 1.313 (the hardest)
                            [0.0, -1.0],    # negative, softplus(-1) = 0.313
                            [0.0, 3.0]]])   # ignored: would be the hardest of all
    targets = torch.tensor([[1, 0, 0, -1]])
    pos = softplus(-2.0)  # -log softmax_1 = log(1 + e^-2)
    assert float(confidence_loss(logits, targets, negpos_ratio=1)) == pytest.approx(pos + softplus(1.0), rel=1e-6)
    # 3:1 wants 3 negatives, only 2 exist
    assert float(confidence_loss(logits, targets, negpos_ratio=3)) == pytest.approx(
        pos + softplus(1.0) + softplus(-1.0), rel=1e-6)


def test_confidence_loss_image_without_planes_keeps_its_hardest_negatives():
    logits = torch.tensor([[[0.0, 1.0], [0.0, -1.0], [0.0, 0.5], [0.0, -3.0], [0.0, 2.0]]])
    targets = torch.zeros((1, 5), dtype=torch.long)
    # negpos_ratio × max(0, 1) = 3 negatives: logits 2, 1, 0.5
    expected = softplus(2.0) + softplus(1.0) + softplus(0.5)
    assert float(confidence_loss(logits, targets, negpos_ratio=3)) == pytest.approx(expected, rel=1e-6)


def test_box_loss_smooth_l1():
    pred = torch.zeros((1, 4))
    target = torch.tensor([[0.5, 2.0, -1.0, 0.0]])
    # 0.5·0.5² + (2 - 0.5) + 0.5·1² + 0
    assert float(box_loss(pred, target)) == pytest.approx(0.125 + 1.5 + 0.5)
    assert float(box_loss(torch.zeros((0, 4)), torch.zeros((0, 4)))) == 0.0


def test_mask_loss_bce_inside_box_normalised_by_area():
    logits = torch.full((1, 2, 2), 0.5)
    target = torch.tensor([[[1.0, 0.0], [0.5, 1.0]]])
    box = torch.tensor([[0.0, 0.0, 2.0, 1.0]])  # prototype pixels of row 0 only
    # BCE(0.5, 1) = softplus(-0.5), BCE(0.5, 0) = softplus(0.5); mean over the 2 pixels in the box
    expected = (softplus(-0.5) + softplus(0.5)) / 2
    assert mask_loss(logits, target, box).tolist() == pytest.approx([expected], rel=1e-6)
    # a box with no prototype pixel centre inside contributes nothing
    assert mask_loss(logits, target, torch.tensor([[0.0, 0.0, 0.4, 0.4]])).tolist() == [0.0]


def sigmoid(x):
    return 1.0 / (1.0 + math.exp(-x))


def test_dice_loss_by_hand():
    logits = torch.full((1, 2, 2), 0.5)  # p = σ(0.5) everywhere
    target = torch.tensor([[[1.0, 0.0], [0.5, 1.0]]])
    p = sigmoid(0.5)
    # whole image: Σpt = p(1 + 0.5 + 1), Σp² = 4p², Σt² = 1 + 0.25 + 1
    whole = torch.tensor([[0.0, 0.0, 2.0, 2.0]])
    expected = 1 - 2 * p * 2.5 / (4 * p * p + 2.25)
    assert dice_loss(logits, target, whole).tolist() == pytest.approx([expected], rel=1e-6)
    # the box keeps row 0 only: Σpt = p, Σp² = 2p², Σt² = 1
    row0 = torch.tensor([[0.0, 0.0, 2.0, 1.0]])
    expected_row0 = 1 - 2 * p / (2 * p * p + 1)
    assert dice_loss(logits, target, row0).tolist() == pytest.approx([expected_row0], rel=1e-6)
    # a pixel weight of 0 takes the pixel out: weighting out row 1 equals cropping to row 0
    weights = torch.tensor([[1.0, 1.0], [0.0, 0.0]])
    assert dice_loss(logits, target, whole, weights).tolist() == pytest.approx([expected_row0],
                                                                                              rel=1e-6)
    # a box with no prototype pixel centre inside gives 0, not NaN
    assert dice_loss(logits, target, torch.tensor([[0.0, 0.0, 0.4, 0.4]])).tolist() == [0.0]


def test_dice_loss_scores_the_mask_as_a_whole():
    # the same 4 pixels wrong cost more of a small plane than of a large one (BCE per box pixel: the same)
    logits = torch.full((1, 8, 8), -10.0)
    logits[:, :, :4] = 10.0  # logit +10 on the left half, -10 on the right
    whole = torch.tensor([[0.0, 0.0, 8.0, 8.0]])
    small, large = torch.zeros((1, 8, 8)), torch.zeros((1, 8, 8))
    small[0, :2, :4] = 1.0  # 8 pixels; the prediction has 32
    large[0, :, :4] = 1.0
    large[0, :1, :4] = 0.0  # 28 pixels; 4 of the predicted 32 wrong
    d_small = float(dice_loss(logits, small, whole)[0])
    d_large = float(dice_loss(logits, large, whole)[0])
    assert d_small == pytest.approx(1 - 2 * 8 / (32 + 8), abs=1e-4)
    assert d_large == pytest.approx(1 - 2 * 28 / (32 + 28), abs=1e-4)
    # a perfect mask costs (almost) nothing
    exact = torch.zeros((1, 8, 8))
    exact[0, :, :4] = 1.0
    assert float(dice_loss(logits, exact, whole)[0]) == pytest.approx(0.0, abs=1e-4)


def test_semantic_loss():
    logits = torch.tensor([[[[0.0, 1.0]]]])
    targets = torch.tensor([[[[1.0, 0.0]]]])
    # (BCE(0, 1) + BCE(1, 0)) / (1 · 2 pixels)
    assert float(semantic_loss(logits, targets)) == pytest.approx((math.log(2) + softplus(1.0)) / 2, rel=1e-6)


def test_weights_and_sum():
    cfg = type("L", (), {"alpha": 1.5, "beta": 6.125, "dice_weight": 3.0, "semantic_weight": 1.0,
                         "maskiou_weight": 2.0})
    w = loss_weights(cfg)
    assert w == {"conf": 1.0, "box": 1.5, "mask": 6.125, "dice": 3.0, "semantic": 1.0, "maskiou": 2.0}
    losses = {"conf": torch.tensor(1.0), "box": torch.tensor(2.0), "mask": torch.tensor(0.5)}
    assert float(weighted_sum(losses, w)) == pytest.approx(1 + 3 + 3.0625)
    with pytest.raises(KeyError):
        weighted_sum({"other": torch.tensor(1.0)}, w)


class _Targets:
    def __init__(self, boxes, masks):
        self.boxes = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)
        self.masks = masks
        self.labels = torch.ones(len(self.boxes), dtype=torch.long)


def _outputs(a=4, k=2, hp=4, wp=4, seed=0, requires_grad=True):
    g = torch.Generator().manual_seed(seed)
    t = [torch.randn(1, a, 4, generator=g), torch.randn(1, a, 2, generator=g),
         torch.randn(1, a, k, generator=g).tanh(), torch.rand(1, hp, wp, k, generator=g),
         torch.randn(1, 1, 2, 2, generator=g)]
    for x in t:
        x.requires_grad_(requires_grad)
    return NetworkOutput(*t), t


def test_compute_losses_matches_the_terms():
    # 16 × 16 input, prototype stride 4 (4 × 4 grid); one plane = the left half of the image
    anchors = torch.tensor([[4., 8., 8., 16.], [12., 8., 8., 16.], [8., 8., 16., 16.], [4., 4., 4., 4.]])
    masks = torch.zeros((1, 16, 16), dtype=torch.bool)
    masks[0, :, :8] = True
    t = _Targets([[0, 0, 8, 16]], masks)
    matched = torch.tensor([[0, BACKGROUND, IGNORE, BACKGROUND]])
    out, leaves = _outputs()
    losses = compute_losses(out, [t], matched, anchors, proto_stride=4, negpos_ratio=3)
    assert set(losses) == {"conf", "box", "mask", "semantic"}
    # conf: positive anchor 0 plus both negatives (3 × 1 wanted), anchor 2 ignored
    cls = out.class_logits[0]
    expected_conf = (torch.nn.functional.cross_entropy(cls[[0, 1, 3]], torch.tensor([1, 0, 0]), reduction="sum"))
    assert _f(losses["conf"]) == pytest.approx(_f(expected_conf), rel=1e-6)
    # box: the anchor equals the box, so the target deltas are 0
    assert _f(losses["box"]) == pytest.approx(_f(box_loss(out.box_deltas[0, :1], torch.zeros(1, 4))))
    target_p = downsample_masks(masks, stride=4, out_size=(4, 4))
    logits = assemble_mask_logits(out.prototypes[0], out.coefficients[0, :1])
    expected_mask = mask_loss(logits, target_p, torch.tensor([[0., 0., 2., 4.]]))
    assert _f(losses["mask"]) == pytest.approx(_f(expected_mask), rel=1e-6)
    # semantic at stride 8 (2 × 2): left column covered
    sem_t = torch.tensor([[[[1.0, 0.0], [1.0, 0.0]]]])
    assert _f(losses["semantic"]) == pytest.approx(_f(semantic_loss(out.semantic_logits, sem_t)), rel=1e-6)
    # the DDP normaliser: twice the positives halves every anchor-based term
    halved = compute_losses(out, [t], matched, anchors, proto_stride=4, num_positives=2.0)
    for k in ("conf", "box", "mask"):
        assert _f(halved[k]) == pytest.approx(_f(losses[k]) / 2, rel=1e-6)
    # the Dice term only when asked for, on the same positive and box as "mask"; the other terms unchanged
    with_dice = compute_losses(out, [t], matched, anchors, proto_stride=4, negpos_ratio=3, dice=True)
    assert set(with_dice) == set(losses) | {"dice"}
    expected_dice = dice_loss(logits, target_p, torch.tensor([[0., 0., 2., 4.]]))
    assert _f(with_dice["dice"]) == pytest.approx(_f(expected_dice), rel=1e-6)
    assert all(_f(with_dice[k]) == _f(losses[k]) for k in losses)
    assert _f(halved["semantic"]) == pytest.approx(_f(losses["semantic"]), rel=1e-6)
    sum(losses.values()).backward()
    assert all(x.grad is not None and torch.isfinite(x.grad).all() for x in leaves)


def test_compute_losses_image_without_planes_is_finite_and_connected():
    anchors = torch.tensor([[4., 4., 8., 8.], [12., 12., 8., 8.], [8., 8., 16., 16.], [4., 12., 8., 8.]])
    t = _Targets([], torch.zeros((0, 16, 16), dtype=torch.bool))
    out, leaves = _outputs()
    matched = torch.full((1, 4), BACKGROUND)
    losses = compute_losses(out, [t], matched, anchors, proto_stride=4)
    assert all(torch.isfinite(v) for v in losses.values())
    assert _f(losses["conf"]) > 0 and _f(losses["box"]) == 0 and _f(losses["mask"]) == 0
    sum(losses.values()).backward()
    # every output receives a (possibly zero) gradient, as DDP requires
    assert all(x.grad is not None and torch.isfinite(x.grad).all() for x in leaves)


def test_mask_subsampling_is_rescaled_to_all_positives():
    anchors = torch.tensor([[8., 8., 16., 16.]]).repeat(6, 1)
    masks = torch.ones((1, 16, 16), dtype=torch.bool)
    t = _Targets([[0, 0, 16, 16]], masks)
    out, _ = _outputs(a=6, requires_grad=False)
    # identical coefficients: every positive has the same mask loss, so the subset estimate is exact
    out = out._replace(coefficients=out.coefficients[:, :1].expand(1, 6, 2))
    matched = torch.zeros((1, 6), dtype=torch.long)
    full = compute_losses(out, [t], matched, anchors, proto_stride=4, masks_to_train=100)
    sub = compute_losses(out, [t], matched, anchors, proto_stride=4, masks_to_train=2,
                         generator=torch.Generator().manual_seed(0))
    assert _f(sub["mask"]) == pytest.approx(_f(full["mask"]), rel=1e-6)
