"""Mask re-scoring in assemble(): score x mean sigma over the mask's own pixels (ops/postprocess.py)."""
import math

import pytest
import torch

from planesegnet.ops.letterbox import Letterbox
from planesegnet.ops.postprocess import Detections, assemble, mask_mean_scores


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_mask_mean_scores_by_hand():
    # 4x4 prototype grid; mask 0: two pixels at p = 0.9 and 0.7 inside its box, one at 0.95 outside it;
    # mask 1: nothing above 0.5 -> 0; mask 2: pixel at 0.6 and one at 0.4 (below the threshold, not counted)
    logits = torch.full((3, 4, 4), -10.0)
    logits[0, 0, 0], logits[0, 0, 1], logits[0, 3, 3] = _logit(0.9), _logit(0.7), _logit(0.95)
    logits[1, 1, 1] = _logit(0.3)
    logits[2, 2, 2], logits[2, 2, 1] = _logit(0.6), _logit(0.4)
    boxes = torch.tensor([[0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 4.0, 4.0], [0.0, 0.0, 4.0, 4.0]])
    got = mask_mean_scores(logits, boxes)
    assert got.tolist() == pytest.approx([0.8, 0.0, 0.6], abs=1e-5)


def test_assemble_rescores_sorts_and_thresholds_the_new_score():
    k = 2
    proto = torch.zeros(8, 8, k)
    proto[:4, :, 0] = 1.0  # top half
    proto[4:, :, 1] = 1.0  # bottom half
    # detection A: class score 0.9, hesitant mask (logit 0.2 -> p 0.55); B: 0.8, confident mask (logit 6 -> 0.998)
    coef = torch.tensor([[0.2, -5.0], [-5.0, 6.0]])
    det = Detections(boxes=torch.tensor([[0.0, 0.0, 8.0, 4.0], [0.0, 4.0, 8.0, 8.0]]),
                     scores=torch.tensor([0.9, 0.8]), coefficients=coef)
    lb = Letterbox.fit(8, 8, 8, 8)
    plain = assemble(det, proto, lb, proto_stride=1, score_threshold=0.0)
    assert plain.scores.tolist() == pytest.approx([0.9, 0.8])
    rescored = assemble(det, proto, lb, proto_stride=1, score_threshold=0.0, rescore="mask_mean")
    p_a, p_b = torch.sigmoid(torch.tensor(0.2)).item(), torch.sigmoid(torch.tensor(6.0)).item()
    assert rescored.scores.tolist() == pytest.approx([0.8 * p_b, 0.9 * p_a], abs=1e-5)  # B now first
    assert bool(rescored.masks[0, 6, 3]) and not bool(rescored.masks[0, 1, 3])  # B's mask is the bottom half
    # a threshold between the two new scores keeps B only, although A's class score is above it
    kept = assemble(det, proto, lb, proto_stride=1, score_threshold=0.6, rescore="mask_mean")
    assert len(kept) == 1 and kept.scores[0].item() == pytest.approx(0.8 * p_b, abs=1e-5)
    with pytest.raises(ValueError, match="rescore"):
        assemble(det, proto, lb, proto_stride=1, rescore="bogus")
