"""The labeller benchmark's metrics on tiny label maps whose values were computed by hand."""
import numpy as np
import pytest

from planesegnet.labelling.metrics import evaluate_frame, plane_recall, segmentation_covering, voi_bits

GT = np.array([[1, 1], [2, 2]])
PRED = np.array([[1, 1], [1, 2]])


def test_voi_by_hand():
    # H(G|P) = -(.5 log2 2/3 + .25 log2 1/3) = 0.688722, H(P|G) = -(2 · .25 log2 .5) = 0.5
    assert voi_bits(GT, PRED) == pytest.approx(1.188722, abs=1e-6)
    assert voi_bits(GT, GT) == pytest.approx(0.0, abs=1e-12)
    assert voi_bits(GT, PRED) == pytest.approx(voi_bits(PRED, GT))


def test_segmentation_covering_by_hand():
    # IoUs: (g1,p1) 2/3, (g2,p1) 1/4, (g2,p2) 1/2 -> ((2·2/3 + 2·1/2)/4 + (3·2/3 + 1·1/2)/4) / 2
    assert segmentation_covering(GT, PRED) == pytest.approx((7 / 12 + 0.625) / 2)
    assert segmentation_covering(GT, GT) == pytest.approx(1.0)


def test_plane_recall_is_one_to_one():
    assert plane_recall(GT, PRED, iou_threshold=0.5) == (2, 2)
    assert plane_recall(GT, PRED, iou_threshold=0.6) == (1, 2)
    # one prediction covering both planes recalls at most one of them
    assert plane_recall(GT, np.ones_like(GT), iou_threshold=0.5) == (1, 2)
    assert plane_recall(GT, np.zeros_like(GT)) == (0, 2)


def test_evaluate_frame_uses_planar_pixels_with_depth():
    gt = np.array([[1, 1, 0], [2, 2, 0]])
    pred = np.array([[1, 1, 3], [1, 2, 3]])
    depth = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    m = evaluate_frame(gt, pred, depth)
    # SC / VOI ignore the non-planar column; the same numbers as on GT/PRED above
    assert m["sc"] == pytest.approx((7 / 12 + 0.625) / 2) and m["voi"] == pytest.approx(1.188722, abs=1e-6)
    assert m["gt_planes"] == 2 and m["pixels"] == 4
    assert m["gt_area_fraction"] == pytest.approx([2 / 6, 2 / 6]) and m["gt_recalled"] == [True, True]
    # recall: g1 <-> pred 1 (IoU 2/3), g2 <-> pred 2 (IoU 1/2); pred 3 on non-planar ground truth matches nothing
    assert m["recalled"] == 2
    # a prediction spilling onto non-planar pixels loses IoU there: pred 1 taking the top-right pixel -> 2/4
    m2 = evaluate_frame(gt, np.array([[1, 1, 1], [3, 2, 3]]), depth)
    assert m2["recalled"] == 2 and plane_recall(gt, np.array([[1, 1, 1], [3, 2, 3]]), depth > 0,
                                                iou_threshold=0.51) == (1, 2)
