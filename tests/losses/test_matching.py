"""Anchor matching on hand-made IoU matrices: thresholds, ignore band, forced best anchors, conflicts."""
import pytest
import torch

from planesegnet.losses import BACKGROUND, IGNORE, match_anchors, match_batch


# 3 ground truths × 5 anchors
IOU = torch.tensor([
    #  a0    a1    a2    a3    a4
    [0.70, 0.10, 0.45, 0.00, 0.05],  # g0
    [0.60, 0.20, 0.10, 0.30, 0.00],  # g1: its best anchor a0 belongs to g0 already
    [0.00, 0.35, 0.00, 0.20, 0.10],  # g2: best IoU 0.35, below every threshold
])


def test_thresholds_without_forcing():
    # a0 >= 0.5 -> g0; a2 in [0.4, 0.5) -> ignore; the rest < 0.4 -> background
    assert match_anchors(IOU, force_best=False).tolist() == [0, BACKGROUND, IGNORE, BACKGROUND, BACKGROUND]


def test_every_ground_truth_forced_onto_its_best_anchor_conflicts_resolved():
    # g0 (best 0.70) keeps a0; g1 (0.60) loses a0 and takes its next best a3; g2 takes a1 although 0.35 < 0.4
    assert match_anchors(IOU).tolist() == [0, 2, IGNORE, 1, BACKGROUND]


def test_sentinels_are_the_documented_values():
    assert (BACKGROUND, IGNORE) == (-1, -2)


def test_no_conflict_fast_path_and_custom_thresholds():
    iou = torch.tensor([[0.9, 0.55, 0.0, 0.2],
                        [0.1, 0.52, 0.3, 0.0]])
    # a1 prefers g0 (0.55 >= 0.5), but it is g1's best anchor: forcing gives it to g1 (g0 keeps its own best, a0)
    assert match_anchors(iou).tolist() == [0, 1, BACKGROUND, BACKGROUND]
    # other thresholds: 0.2 and 0.35 fall in the ignore band [0.15, 0.6); g1 is forced onto a2
    iou2 = torch.tensor([[0.9, 0.1, 0.0, 0.2],
                         [0.1, 0.2, 0.35, 0.0]])
    assert match_anchors(iou2, pos_iou=0.6, neg_iou=0.15).tolist() == [0, IGNORE, 1, IGNORE]


def test_ground_truth_touching_no_anchor_is_not_forced():
    iou = torch.tensor([[0.0, 0.0, 0.0], [0.8, 0.1, 0.0]])
    assert match_anchors(iou).tolist() == [1, BACKGROUND, BACKGROUND]


def test_no_ground_truth_is_all_background():
    assert match_anchors(torch.zeros((0, 4))).tolist() == [BACKGROUND] * 4


def test_input_is_not_modified_and_bad_input_raises():
    iou = IOU.clone()
    match_anchors(iou)
    assert torch.equal(iou, IOU)
    with pytest.raises(ValueError):
        match_anchors(torch.zeros(5))
    with pytest.raises(ValueError):
        match_anchors(IOU, pos_iou=0.3, neg_iou=0.4)


def test_match_batch_on_boxes():
    # anchors cx, cy, w, h; ground truth equal to anchor 1 and halfway between anchors 2 and 3
    anchors = torch.tensor([[10., 10., 20., 20.], [50., 50., 20., 20.], [80., 20., 10., 10.], [90., 20., 10., 10.]])
    gt = [torch.tensor([[40., 40., 60., 60.], [80., 15., 90., 25.]]), torch.zeros((0, 4))]
    matched = match_batch(gt, anchors)
    # gt1 overlaps anchors 2 and 3 by IoU 1/3 each: forced onto the first of them
    assert matched.tolist() == [[BACKGROUND, 0, 1, BACKGROUND], [BACKGROUND] * 4]
