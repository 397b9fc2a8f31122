"""Table I statistics on a hand-made annotation file with known answers."""
from __future__ import annotations

import json

import numpy as np
import pytest

from planesegnet.errors import InputError
from planesegnet.evaluation.statistics import compute_statistics, load_statistics, pairwise_box_iou

S = 100  # every frame is 100 x 100 = 10,000 px; "large" means > 1,000 px


def _ann(coco, image_id, bbox, mask=None, **extra):
    """Annotation with an explicit bbox; the mask defaults to the filled box."""
    x, y, w, h = bbox
    if mask is None:
        mask = coco.rect_mask(S, S, y, y + h, x, x + w)
    return dict(coco.annotation(image_id, mask), bbox=[float(v) for v in bbox], **extra)


@pytest.fixture
def table1_file(coco):
    # image 1: A [0,0,50,50] (2,500 px: large), B [25,0,50,50] with an L-shaped mask of 900 px (not large),
    #          IoU(A,B) = 1250 / 3750 = 1/3 -> 25-50 bin; C [80,80,10,10] overlaps nothing
    # image 2: D [0,0,40,40] (1,600 px: large), E [0,0,40,30] (1,200 px: large), IoU(D,E) = 0.75 -> >= 50 bin;
    #          F [40,0,10,10] only touches D and E (IoU 0: not overlapping)
    # image 3: G [0,0,50,20] exactly 10 % of the frame (not large: the test is strict), H [50,50,10,10]: apart
    # image 4: no annotations
    # image 5: a crowd region over everything (skipped), J [0,0,20,20], K [15,15,20,20]: IoU 25/775 (no bin)
    l_shape = np.zeros((S, S), dtype=bool)
    l_shape[0:10, 25:75] = True
    l_shape[10:50, 25:35] = True
    anns = [
        _ann(coco, 1, [0, 0, 50, 50]), _ann(coco, 1, [25, 0, 50, 50], mask=l_shape), _ann(coco, 1, [80, 80, 10, 10]),
        _ann(coco, 2, [0, 0, 40, 40]), _ann(coco, 2, [0, 0, 40, 30]), _ann(coco, 2, [40, 0, 10, 10]),
        _ann(coco, 3, [0, 0, 50, 20]), _ann(coco, 3, [50, 50, 10, 10]),
        _ann(coco, 5, [0, 0, 100, 100], iscrowd=1), _ann(coco, 5, [0, 0, 20, 20]), _ann(coco, 5, [15, 15, 20, 20]),
    ]
    return coco.dataset([(i, S, S) for i in range(1, 6)], anns)


def test_table1_on_a_hand_made_file(table1_file):
    stats = compute_statistics(table1_file, source="A.json")
    # 10 instances in 5 frames; overlapping pairs (A,B) 1/3, (D,E) 0.75, (J,K) 0.032 in frames 1, 2, 5
    assert (stats.images, stats.instances, stats.overlapping_pairs, stats.frames_with_overlap) == (5, 10, 3, 3)
    assert stats.overlap_frames_pct == pytest.approx(60.0)
    assert stats.iou_25_50_pct == pytest.approx(100 / 3)
    assert stats.iou_ge_50_pct == pytest.approx(100 / 3)
    assert stats.large_pct == pytest.approx(30.0)  # A, D, E
    assert stats.planes_per_image == pytest.approx(2.0)
    assert sorted(stats.overlap_ious) == pytest.approx([25 / 775, 1 / 3, 0.75])
    assert stats.instance_size_fractions[1] == pytest.approx(0.09)  # B: the mask area, not the box area
    d = stats.to_dict()
    for key in ("overlap_frames_pct", "iou_25_50_pct", "iou_ge_50_pct", "large_pct", "planes_per_image"):
        assert d[key] == pytest.approx(getattr(stats, key))
    json.dumps(d)


def test_large_fraction_threshold_is_a_parameter(table1_file):
    # with 5 %: A, D, E, G (10 %), B (9 %) are large; C, F, H (1 %), J, K (4 %) are not
    assert compute_statistics(table1_file, large_fraction=0.05).large_pct == pytest.approx(50.0)


def test_undefined_percentages_are_none(coco):
    stats = compute_statistics(coco.dataset([(1, S, S)], [_ann(coco, 1, [0, 0, 10, 10])]))
    assert stats.overlap_frames_pct == 0.0
    assert stats.iou_25_50_pct is None and stats.iou_ge_50_pct is None
    empty = compute_statistics(coco.dataset([(1, S, S)], []))
    assert empty.large_pct is None and empty.planes_per_image == 0.0


def test_pairwise_box_iou_on_hand_values():
    boxes = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [10, 0, 5, 5], [0, 0, 0, 0]], dtype=float)
    iou = pairwise_box_iou(boxes)
    assert iou[0, 1] == pytest.approx(50 / 150)
    assert iou[0, 2] == 0.0  # touching
    assert iou[1, 2] == pytest.approx(25 / (100 + 25 - 25))
    assert iou[3, 3] == 0.0  # empty box: empty union
    assert np.allclose(iou, iou.T) and iou.shape == (4, 4)


def test_sample_draws_a_reproducible_subset(table1_file, tmp_path):
    path = tmp_path / "a.json"
    path.write_text(json.dumps(table1_file))
    a = load_statistics(path, sample=2, rng=np.random.default_rng(1))
    b = load_statistics(path, sample=2, rng=np.random.default_rng(1))
    assert a.images == 2 and a.to_dict() == b.to_dict()
    assert load_statistics(path, sample=50).images == 5  # more than there are: all of them
    with pytest.raises(InputError, match="positive"):
        load_statistics(path, sample=0)


def test_bad_annotations_are_rejected(coco):
    good = coco.dataset([(1, S, S)], [_ann(coco, 1, [0, 0, 10, 10])])
    cases = [
        (dict(good, annotations=[dict(good["annotations"][0], image_id=9)]), "image_id 9 is not in"),
        (dict(good, annotations=[dict(good["annotations"][0], bbox=[0, 0, -1, 3])]), "negative width"),
        (dict(good, annotations=[{"image_id": 1}]), "needs a 'bbox' or a 'segmentation'"),
        ({"annotations": []}, "no 'images' list"),
    ]
    for data, message in cases:
        with pytest.raises(InputError, match=message):
            compute_statistics(data, source="A.json")
