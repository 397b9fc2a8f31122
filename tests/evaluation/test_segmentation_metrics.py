"""VOI / RI / SC on tiny label maps whose values were computed by hand (worked in the comments)."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from planesegnet.evaluation.segmentation import (contingency_table, convention_masks, covering, rand_index,
                                                 segmentation_covering, segmentation_scores,
                                                 variation_of_information)

# 2x3 maps used by several tests, pixels numbered row-major 0..5:
#   GT   A = 0 1 1 / 0 2 2   segments A0={0,3} A1={1,2} A2={4,5}   (0 = non-planar, a segment like any other)
#   pred B = 0 0 1 / 1 2 2   segments B0={0,1} B1={2,3} B2={4,5}
GT_3 = np.array([[0, 1, 1], [0, 2, 2]], dtype=np.uint16)
PRED_3 = np.array([[0, 0, 1], [1, 2, 2]], dtype=np.uint16)


def test_identical_maps_score_perfectly():
    labels = np.array([[0, 1, 1, 2], [0, 3, 3, 2], [4, 4, 4, 2]], dtype=np.uint16)
    s = segmentation_scores(labels, labels)
    assert s.voi == pytest.approx(0.0, abs=1e-12)
    assert s.ri == pytest.approx(1.0)
    assert s.sc == pytest.approx(1.0)
    assert s.pixels == labels.size


def test_identical_partitions_with_other_label_values_score_perfectly():
    # VOI/RI/SC compare partitions, not label values
    gt = np.array([[1, 1, 2, 2]])
    pred = np.array([[7, 7, 3, 3]])
    s = segmentation_scores(gt, pred)
    assert (s.voi, s.ri, s.sc) == pytest.approx((0.0, 1.0, 1.0))


def test_two_segment_worked_example():
    # GT [1 1 2 2], pred [1 1 1 2]; joint counts (1,1)=2 (2,1)=1 (2,2)=1, N = 4
    # H(A) = 1, H(B) = H(3/4, 1/4) = 0.811278, H(A,B) = H(1/2, 1/4, 1/4) = 1.5
    # VOI = 2·1.5 − 1 − 0.811278 = 1.188722
    # RI: 6 pairs; (p0,p1), (p0,p3), (p1,p3) agree, (p0,p2), (p1,p2), (p2,p3) disagree -> 3/6
    # SC: GT->pred: {0,1} best IoU 2/3 (w 1/2), {2,3} best 1/2 (w 1/2) -> 7/12
    #     pred->GT: {0,1,2} best 2/3 (w 3/4), {3} best 1/2 (w 1/4) -> 5/8;  SC = (7/12 + 5/8)/2 = 29/48
    gt = np.array([[1, 1, 2, 2]])
    pred = np.array([[1, 1, 1, 2]])
    s = segmentation_scores(gt, pred)
    h_b = -(0.75 * math.log2(0.75) + 0.25 * math.log2(0.25))
    assert s.voi == pytest.approx(3.0 - 1.0 - h_b)
    assert s.voi == pytest.approx(1.188722, abs=1e-6)
    assert s.ri == pytest.approx(0.5)
    assert s.sc == pytest.approx(29 / 48)


def test_three_segment_worked_example_with_non_planar_segment():
    # joint counts (0,0)=1 (1,0)=1 (1,1)=1 (0,1)=1 (2,2)=2, N = 6, all marginals 2,2,2
    # VOI = 2·H(1/6,1/6,1/6,1/6,1/3) − 2·log2(3) = 4/3 exactly
    # RI: Σa² = Σb² = 12, Σn² = 8 -> 4 disagreeing pairs of 15 -> 11/15
    # SC: A0, A1 each have best IoU 1/3, A2 = B2 has IoU 1, each weight 2/6 -> 5/9 (symmetric)
    s = segmentation_scores(GT_3, PRED_3)
    assert s.voi == pytest.approx(4 / 3)
    assert s.ri == pytest.approx(11 / 15)
    assert s.sc == pytest.approx(5 / 9)


def test_gt_planar_convention_on_the_three_segment_example():
    # V = GT planar pixels {1,2,4,5}: A1={1,2} A2={4,5}; B0={1} B1={2} B2={4,5}; N = 4
    # H(A) = 1, H(B) = H(A,B) = 1.5 -> VOI = 0.5
    # Σa² = 8, Σb² = 6, Σn² = 6 -> 1 disagreeing pair of 6 -> RI = 5/6
    # SC: A->B = 1/2·1/2 + 1/2·1 = 3/4; B->A = 1/4·1/2 + 1/4·1/2 + 1/2·1 = 3/4
    masks = convention_masks(GT_3)
    assert masks["gt_planar"].sum() == 4 and masks["all_pixels"].all()
    s = segmentation_scores(GT_3, PRED_3, valid_mask=masks["gt_planar"])
    assert (s.voi, s.ri, s.sc, s.pixels) == pytest.approx((0.5, 5 / 6, 0.75, 4))


def test_valid_depth_convention_on_the_three_segment_example():
    # pixel 3 has no depth: V = {0,1,2,4,5}; A0={0} A1={1,2} A2={4,5}; B0={0,1} B1={2} B2={4,5}
    # H(A) = H(B) = H(.2,.4,.4), H(A,B) = H(.2,.2,.2,.4) -> VOI = 2(H(A,B) − H(A)) = 2·0.4 = 0.8
    # Σa² = Σb² = 9, Σn² = 7 -> 2 of 10 pairs disagree -> RI = 0.8
    # SC: A->B = .2·1/2 + .4·1/2 + .4·1 = 0.7 = B->A
    depth_ok = np.array([[True, True, True], [False, True, True]])
    masks = convention_masks(GT_3, valid_depth=depth_ok)
    assert set(masks) == {"valid_depth", "gt_planar"}
    s = segmentation_scores(GT_3, PRED_3, valid_mask=masks["valid_depth"])
    assert (s.voi, s.ri, s.sc, s.pixels) == pytest.approx((0.8, 0.8, 0.7, 5))


def test_the_two_conventions_differ_when_prediction_marks_planar_pixels_non_planar():
    # everything predicted non-planar: over all pixels the non-planar GT segment is covered perfectly,
    # over GT planar pixels only nothing is
    gt = np.array([[0, 0, 1, 1]])
    pred = np.zeros_like(gt)
    all_px = segmentation_scores(gt, pred)
    planar = segmentation_scores(gt, pred, valid_mask=gt != 0)
    assert all_px.sc == pytest.approx((0.5 * 0.5 + 0.5 * 0.5 + 1.0 * 0.5) / 2)  # (1/2 + 1/2)/2
    assert planar.voi == pytest.approx(0.0) and planar.sc == pytest.approx(1.0)  # one segment on each side
    assert all_px.voi == pytest.approx(1.0)  # H(A|B) = 1 bit, H(B|A) = 0


def test_covering_is_directional_and_sc_is_its_mean():
    # one GT segment of 4 pixels split in two halves, then split 3 + 1
    gt = np.array([[1, 1, 1, 1]])
    pred = np.array([[1, 1, 2, 2]])
    table = contingency_table(gt, pred)
    assert covering(table) == pytest.approx(0.5)  # GT by prediction: best IoU 2/4
    assert covering(table.T) == pytest.approx(0.5)  # each half: IoU 2/4
    pred = np.array([[1, 1, 1, 2]])
    table = contingency_table(gt, pred)
    assert covering(table) == pytest.approx(0.75)
    assert covering(table.T) == pytest.approx(0.75 * 0.75 + 0.25 * 0.25)
    assert segmentation_covering(table) == pytest.approx((0.75 + 0.625) / 2)


def _brute_force(gt, pred):
    """Independent definitions: pair enumeration for RI, conditional entropies for VOI, explicit masks for SC."""
    a, b = gt.ravel(), pred.ravel()
    n = a.size
    pairs = list(itertools.combinations(range(n), 2))
    ri = sum((a[i] == a[j]) == (b[i] == b[j]) for i, j in pairs) / len(pairs)

    def cond_entropy(x, y):  # H(X | Y)
        h = 0.0
        for yv in np.unique(y):
            sel = x[y == yv]
            p_y = sel.size / n
            _, counts = np.unique(sel, return_counts=True)
            p = counts / sel.size
            h += p_y * float(-(p * np.log2(p)).sum())
        return h

    voi = cond_entropy(a, b) + cond_entropy(b, a)

    def cover(x, y):
        total = 0.0
        for xv in np.unique(x):
            r = x == xv
            best = max(np.logical_and(r, y == yv).sum() / np.logical_or(r, y == yv).sum() for yv in np.unique(y))
            total += r.sum() / n * best
        return total

    return voi, ri, 0.5 * (cover(a, b) + cover(b, a))


def test_agrees_with_brute_force_definitions_on_random_maps():
    rng = np.random.default_rng(3)
    for _ in range(10):
        gt = rng.integers(0, 4, size=(5, 6))
        pred = rng.integers(0, 5, size=(5, 6))
        s = segmentation_scores(gt, pred)
        assert (s.voi, s.ri, s.sc) == pytest.approx(_brute_force(gt, pred))


def test_metrics_are_symmetric_and_bounded():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 5, size=(12, 9))
    pred = rng.integers(0, 3, size=(12, 9))
    ab, ba = segmentation_scores(gt, pred), segmentation_scores(pred, gt)
    assert (ab.voi, ab.ri, ab.sc) == pytest.approx((ba.voi, ba.ri, ba.sc))
    assert ab.voi > 0 and 0 <= ab.ri < 1 and 0 < ab.sc < 1


def test_empty_validity_mask_gives_none_and_single_pixel_is_perfect_ri():
    gt = np.zeros((2, 2), dtype=np.uint16)
    assert segmentation_scores(gt, gt, valid_mask=gt != 0) is None
    one = np.zeros((2, 2), dtype=bool)
    one[0, 0] = True
    s = segmentation_scores(np.array([[1, 2], [3, 4]]), np.array([[5, 5], [5, 5]]), valid_mask=one)
    assert (s.voi, s.ri, s.sc, s.pixels) == pytest.approx((0.0, 1.0, 1.0, 1))


def test_bad_input_raises():
    with pytest.raises(ValueError, match="differ in size"):
        segmentation_scores(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="valid mask"):
        segmentation_scores(np.zeros((2, 2)), np.zeros((2, 2)), valid_mask=np.ones((3, 2), bool))
    empty = np.zeros((0, 0), dtype=np.int64)
    for fn in (variation_of_information, rand_index, segmentation_covering):
        with pytest.raises(ValueError, match="no valid pixels"):
            fn(empty)


def test_sparse_16_bit_label_values_give_the_same_scores():
    # ids 60000+ take the compacting path; the partitions are the ones of the three-segment example
    gt = GT_3.astype(np.int64) * 30000
    pred = PRED_3.astype(np.int64) + 65000
    s = segmentation_scores(gt, pred)
    assert (s.voi, s.ri, s.sc) == pytest.approx((4 / 3, 11 / 15, 5 / 9))
    assert contingency_table(gt, pred).shape == (3, 3)
    with pytest.raises(ValueError, match="non-negative"):
        contingency_table(-np.ones((2, 2), int), np.zeros((2, 2), int))
