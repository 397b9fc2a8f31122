"""The benchmark's splitting oracles (bench/labeller_oracles.py): they must cut exactly where the ground truth
differs and nowhere else, or the upper bounds they report mean nothing."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from labeller_oracles import colour_line_oracle, colour_region_oracle, perfect_merges, perfect_splits  # noqa: E402
from planesegnet.labelling.metrics import evaluate_frame  # noqa: E402
from planesegnet.labelling.ndt_ransac import NDTRansacParams  # noqa: E402

H, W = 120, 160


def _two_doors(gap_colour):
    """One predicted instance over two ground-truth 'doors' side by side, a 2 px line of gap_colour between."""
    gt = np.zeros((H, W), np.int32)
    gt[10:110, 10:79] = 1
    gt[10:110, 81:150] = 2
    gt[10:110, 79:81] = 1  # the gap's pixels belong to the left door
    pred = (gt > 0).astype(np.int32)
    rgb = np.full((H, W, 3), 150, np.uint8)
    rgb[10:110, 79:81] = gap_colour
    return gt, pred, rgb


@pytest.fixture()
def params():
    return NDTRansacParams().replace(min_plane_area_px=40, min_plane_area_fraction=0.0)


def test_perfect_splits_recover_the_ground_truth(params):
    gt, pred, _ = _two_doors(40)
    out = perfect_splits(pred, gt, min_px=40)
    assert evaluate_frame(gt, out, np.ones((H, W), np.float32))["recalled"] == 2
    assert len(np.unique(out[gt > 0])) == 2
    # a piece under min_px stays with its instance's largest piece
    gt2 = gt.copy()
    gt2[10:14, 10:14] = 3
    assert len(np.unique(perfect_splits(pred, gt2, min_px=40)[gt2 > 0])) == 2


def test_colour_line_oracle_cuts_only_where_the_ground_truth_differs(params):
    gt, pred, rgb = _two_doors(40)
    out = colour_line_oracle(pred, gt, rgb, params)
    assert evaluate_frame(gt, out, np.ones((H, W), np.float32))["recalled"] == 2
    one = (gt > 0).astype(np.int32)  # the same line on a single ground-truth plane (tile grout): no cut
    assert len(np.unique(colour_line_oracle(pred, one, rgb, params)[pred > 0])) == 1


def test_colour_region_oracle_splits_regions_of_another_plane(params):
    gt, pred, rgb = _two_doors(150)
    rgb[10:110, 80:150] = 60  # the right door is darker: a colour edge between the two
    out = colour_region_oracle(pred, gt, rgb, params)
    assert evaluate_frame(gt, out, np.ones((H, W), np.float32))["recalled"] == 2
    one = (gt > 0).astype(np.int32)
    assert len(np.unique(colour_region_oracle(pred, one, rgb, params)[pred > 0])) == 1


def test_perfect_merges_join_fragments_of_one_plane_only(params):
    gt, _, _ = _two_doors(40)
    pred = np.zeros((H, W), np.int32)
    pred[10:60, 10:79], pred[60:110, 10:79] = 1, 2  # the left door in two fragments
    pred[10:110, 79:150] = 3  # the gap and the right door: ~3 % on the left door
    out = perfect_merges(pred, gt, np.ones((H, W), bool))
    assert out[20, 20] == out[80, 20] != out[50, 120]
    assert evaluate_frame(gt, out, np.ones((H, W), np.float32))["recalled"] == 2
    assert np.array_equal(perfect_merges(pred, gt, np.ones((H, W), bool), purity=1.01), pred)
