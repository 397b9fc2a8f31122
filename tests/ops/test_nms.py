import pytest
import torch

from planesegnet.ops import FastFeatureNMS, FastNMS, box_iou, fast_feature_nms, fast_nms, nms

N1, N2, T = 0.5, 0.9, 0.8


def _pair(iou_target: float):
    """Two boxes of equal height whose IoU is iou_target: [0,10]x[0,10] and [s,10+s]x[0,10]."""
    # IoU = (10 - s) / (10 + s)
    s = 10 * (1 - iou_target) / (1 + iou_target)
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [s, 0.0, 10.0 + s, 10.0]])
    assert box_iou(boxes[:1], boxes[1:]).item() == pytest.approx(iou_target, abs=1e-5)
    return boxes


def _ff(boxes, scores, coef, **kw):
    args = dict(iou_low=N1, iou_high=N2, similarity=T)
    args.update(kw)
    return fast_feature_nms(boxes, scores, coef, **args).tolist()


DISSIMILAR = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])      # cosine 0
SIMILAR = torch.tensor([[1.0, 0.2, 0.1], [1.0, 0.21, 0.1]])        # cosine ~1


def test_box_iou_hand_computed():
    a = torch.tensor([[0.0, 0, 2, 2]])
    b = torch.tensor([[1.0, 1, 3, 3], [2.0, 2, 4, 4], [0.0, 0, 2, 2]])
    assert box_iou(a, b)[0].tolist() == pytest.approx([1 / 7, 0.0, 1.0])


def test_ff_nms_between_n1_and_n2_dissimilar_both_kept():
    boxes = _pair(0.7)
    assert _ff(boxes, torch.tensor([0.9, 0.8]), DISSIMILAR) == [0, 1]


def test_ff_nms_between_n1_and_n2_similar_suppressed():
    boxes = _pair(0.7)
    assert _ff(boxes, torch.tensor([0.9, 0.8]), SIMILAR) == [0]


def test_ff_nms_above_n2_suppressed_whatever_the_coefficients():
    boxes = _pair(0.95)
    assert _ff(boxes, torch.tensor([0.9, 0.8]), DISSIMILAR) == [0]
    assert _ff(boxes, torch.tensor([0.9, 0.8]), SIMILAR) == [0]


def test_ff_nms_at_or_below_n1_kept_whatever_the_coefficients():
    exactly_n1 = torch.tensor([[0.0, 0, 10, 10], [0.0, 0, 10, 5]])  # IoU = 50 / 100, exactly N1
    assert box_iou(exactly_n1[:1], exactly_n1[1:]).item() == 0.5
    for boxes in (_pair(0.3), exactly_n1):
        assert _ff(boxes, torch.tensor([0.9, 0.8]), SIMILAR) == [0, 1]
        assert _ff(boxes, torch.tensor([0.9, 0.8]), DISSIMILAR) == [0, 1]


def test_ff_nms_order_follows_scores_not_input():
    boxes = _pair(0.7)
    assert _ff(boxes, torch.tensor([0.2, 0.8]), SIMILAR) == [1]
    assert _ff(boxes, torch.tensor([0.2, 0.8]), DISSIMILAR) == [1, 0]


def test_ff_nms_similarity_only_against_overlapping_detections():
    # 0 and 2 are far apart and identical in coefficients; 1 overlaps 0 (IoU 0.7) and is dissimilar to 0 but
    # identical to 2: 2's similarity must not count for 1 (no overlap), so all three are kept
    boxes = torch.cat([_pair(0.7), torch.tensor([[100.0, 100, 110, 110]])])
    coef = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    assert _ff(boxes, torch.tensor([0.9, 0.8, 0.95]), coef) == [2, 0, 1]


def test_ff_nms_with_t_at_least_one_equals_fast_nms_at_n2():
    g = torch.Generator().manual_seed(0)
    for trial in range(20):
        n = 60
        xy = torch.rand(n, 2, generator=g) * 50
        wh = torch.rand(n, 2, generator=g) * 40 + 5
        boxes = torch.cat([xy, xy + wh], 1)
        scores = torch.rand(n, generator=g)
        coef = torch.randn(n, 8, generator=g)
        for t in (1.0, 1.5):
            ff = fast_feature_nms(boxes, scores, coef, iou_low=0.3, iou_high=0.6, similarity=t)
            fast = fast_nms(boxes, scores, iou_threshold=0.6)
            assert torch.equal(ff, fast)


def test_fast_nms_matrix_semantics_and_top_k():
    # chain a-b-c with IoU(a,b) > thr, IoU(b,c) > thr, IoU(a,c) = 0: Fast NMS drops both b and c (c is
    # suppressed by the already-suppressed b), greedy NMS keeps c
    boxes = torch.tensor([[0.0, 0, 10, 10], [3.0, 0, 13, 10], [6.0, 0, 16, 10]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert fast_nms(boxes, scores, iou_threshold=0.4).tolist() == [0]
    assert nms(boxes, scores, iou_threshold=0.4).tolist() == [0, 2]
    assert fast_nms(boxes, scores, iou_threshold=0.4, top_k=1).tolist() == [0]
    far = torch.tensor([[0.0, 0, 1, 1], [5.0, 5, 6, 6], [9.0, 9, 10, 10]])
    assert fast_nms(far, scores, iou_threshold=0.5, top_k=2).tolist() == [0, 1]


def test_empty_inputs_and_bad_shapes():
    e = torch.zeros((0, 4))
    assert fast_nms(e, torch.zeros(0), iou_threshold=0.5).numel() == 0
    assert fast_feature_nms(e, torch.zeros(0), torch.zeros(0, 4), iou_low=N1, iou_high=N2, similarity=T).numel() == 0
    assert nms(e, torch.zeros(0)).numel() == 0
    with pytest.raises(ValueError):
        fast_nms(torch.zeros(3, 5), torch.zeros(3), iou_threshold=0.5)
    with pytest.raises(ValueError):
        fast_feature_nms(torch.zeros(3, 4), torch.zeros(3), torch.zeros(2, 4), iou_low=N1, iou_high=N2, similarity=T)
    with pytest.raises(ValueError, match="iou_low"):
        fast_feature_nms(torch.zeros(1, 4), torch.zeros(1), torch.zeros(1, 4), iou_low=0.9, iou_high=0.5, similarity=T)


def test_modules_agree_with_functions():
    boxes = _pair(0.7)
    scores = torch.tensor([0.9, 0.8])
    assert torch.equal(FastFeatureNMS(iou_low=N1, iou_high=N2, similarity=T)(boxes, scores, SIMILAR),
                       fast_feature_nms(boxes, scores, SIMILAR, iou_low=N1, iou_high=N2, similarity=T))
    assert torch.equal(FastNMS(iou_threshold=0.5)(boxes, scores), fast_nms(boxes, scores, iou_threshold=0.5))
    assert fast_nms(boxes, scores, iou_threshold=0.5).dtype == torch.long
