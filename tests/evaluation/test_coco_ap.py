"""AP through the whole pipeline (results -> Planes -> COCOEvaluator -> COCOeval) and the file checks around it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from planesegnet.errors import InputError
from planesegnet.evaluation.coco import GroundTruth, load_results, planes_to_results, results_to_planes
from planesegnet.evaluation.evaluator import (COCOEvaluator, DatasetEvaluators, SegmentationEvaluator,
                                              results_samples, run_evaluation)

H, W = 40, 60


def _evaluate(gt_dict, results, *, threshold=0.5):
    gt = GroundTruth(gt_dict, source="A.json")
    by_image = load_results(results, gt, where="R.json")
    evaluator = DatasetEvaluators([COCOEvaluator(gt), SegmentationEvaluator(score_threshold=threshold)])
    ids = [i.id for i in gt.images]
    return run_evaluation(results_samples(gt, by_image, image_ids=ids), evaluator, progress=False)


@pytest.fixture
def two_images(coco):
    """Image 1: three planes A, B, C; image 2: two planes D, E (rectangles, disjoint)."""
    r = coco.rect_mask
    masks = {1: [r(H, W, 0, 20, 0, 30), r(H, W, 0, 20, 30, 60), r(H, W, 25, 40, 10, 50)],
             2: [r(H, W, 0, 40, 0, 20), r(H, W, 10, 30, 25, 55)]}
    anns = [coco.annotation(i, m) for i in (1, 2) for m in masks[i]]
    return coco.dataset([(1, H, W), (2, H, W)], anns), masks


def test_perfect_predictions_give_ap_100_and_perfect_segmentation(coco, two_images):
    gt_dict, masks = two_images
    scores = iter([0.9, 0.8, 0.7, 0.95, 0.6])
    results = [coco.result(i, m, next(scores)) for i in (1, 2) for m in masks[i]]
    run = _evaluate(gt_dict, results)
    for key in ("box", "mask"):
        assert run.metrics[key]["AP50"] == pytest.approx(100.0)
        assert run.metrics[key]["AP"] == pytest.approx(100.0)
    seg = run.metrics["seg"]
    for convention in ("all_pixels", "gt_planar"):
        assert seg["VOI"][convention] == pytest.approx(0.0, abs=1e-9)
        assert seg["RI"][convention] == pytest.approx(1.0)
        assert seg["SC"][convention] == pytest.approx(1.0)
    assert [row["mask_matched50"] for row in run.rows] == [3, 2]


def test_predictions_that_miss_everything_give_ap_0(coco, two_images):
    gt_dict, _ = two_images
    # image 1 leaves rows 20:25 unlabelled, image 2 leaves columns 20:25: predict only there
    results = [coco.result(1, coco.rect_mask(H, W, 20, 25, 0, 60), 0.9),
               coco.result(2, coco.rect_mask(H, W, 0, 40, 20, 25), 0.9)]
    run = _evaluate(gt_dict, results)
    for key in ("box", "mask"):
        assert run.metrics[key]["AP50"] == pytest.approx(0.0)
        assert run.metrics[key]["AP"] == pytest.approx(0.0)
    assert [row["box_matched50"] for row in run.rows] == [0, 0]


def test_mixed_case_with_two_predictions_on_one_ground_truth(coco, two_images):
    # Image 1 only: GT A, B, C. Predictions by score: .9 = A (TP), .8 = A again (duplicate: FP, A is taken),
    # .7 = B (TP), .6 = an unlabelled strip (FP); C is never found.
    # precision/recall after each: (1, 1/3), (1/2, 1/3), (2/3, 2/3), (1/2, 2/3)
    # interpolated precision: 1 for recall <= 1/3, 2/3 for recall in (1/3, 2/3], 0 above
    # COCO's 101 recall points: 0.00..0.33 -> 34 points at 1, 0.34..0.66 -> 33 points at 2/3, the rest 0
    # AP = (34 + 33·2/3) / 101 = 56/101 at every IoU threshold (the TPs are exact, the FPs overlap nothing)
    gt_dict, masks = two_images
    gt_dict = dict(gt_dict, images=gt_dict["images"][:1],
                   annotations=[a for a in gt_dict["annotations"] if a["image_id"] == 1])
    a, b, _ = masks[1]
    results = [coco.result(1, a, 0.9), coco.result(1, a, 0.8), coco.result(1, b, 0.7),
               coco.result(1, coco.rect_mask(H, W, 20, 25, 0, 60), 0.6)]
    run = _evaluate(gt_dict, results)
    expected = 100.0 * 56 / 101
    for key in ("box", "mask"):
        assert run.metrics[key]["AP50"] == pytest.approx(expected)
        assert run.metrics[key]["AP75"] == pytest.approx(expected)
        assert run.metrics[key]["AP"] == pytest.approx(expected)
    # a matcher that let both duplicates count would reach recall 2/3 at precision 1 (AP50 = 67/101)
    assert run.metrics["mask"]["AP50"] < 100.0 * 67 / 101 - 1
    assert run.rows[0]["mask_matched50"] == 2 and run.rows[0]["candidates"] == 4
    pr = run.metrics["pr"]
    assert len(pr["recall"]) == 101
    assert pr["mask_precision_50"][:34] == pytest.approx([1.0] * 34)
    assert pr["mask_precision_50"][34:67] == pytest.approx([2 / 3] * 33)
    assert pr["mask_precision_50"][67:] == pytest.approx([0.0] * 34)


def test_empty_results_give_ap_0_with_a_warning(two_images):
    gt_dict, _ = two_images
    run = _evaluate(gt_dict, [])
    assert run.metrics["box"]["AP50"] == 0.0 and run.metrics["mask"]["AP"] == 0.0
    assert any("no predictions" in w for w in run.metrics["warnings"])
    # with nothing predicted everything is non-planar: over GT planar pixels that is one segment per side
    assert run.metrics["seg"]["SC"]["gt_planar"] < 1.0


def test_no_ground_truth_planes_gives_undefined_ap(coco):
    gt_dict = coco.dataset([(1, H, W)], [])
    run = _evaluate(gt_dict, [coco.result(1, coco.rect_mask(H, W, 0, 5, 0, 5), 0.9)])
    assert run.metrics["mask"]["AP50"] is None
    assert any("AP is undefined" in w for w in run.metrics["warnings"])
    assert run.metrics["seg"]["VOI"]["gt_planar"] is None and run.metrics["seg"]["images"]["gt_planar"] == 0


def test_segmentation_uses_only_predictions_above_the_threshold(coco, two_images):
    gt_dict, masks = two_images
    results = [coco.result(i, m, 0.9) for i in (1, 2) for m in masks[i]]
    results.append(coco.result(1, coco.rect_mask(H, W, 0, 40, 0, 60), 0.2))  # a low-score full-frame blob
    high = _evaluate(gt_dict, results, threshold=0.5)
    low = _evaluate(gt_dict, results, threshold=0.1)
    assert high.metrics["seg"]["SC"]["all_pixels"] == pytest.approx(1.0)
    assert low.metrics["seg"]["SC"]["all_pixels"] == pytest.approx(1.0)  # the blob never wins a pixel ...
    assert high.rows[0]["pred_planes"] == 3 and low.rows[0]["pred_planes"] == 4  # ... but it was kept


def test_results_round_trip_through_planes(coco):
    masks = [coco.rect_mask(H, W, 1, 9, 2, 20), coco.rect_mask(H, W, 5, 30, 10, 12)]
    records = [coco.result(3, m, s) for m, s in zip(masks, (0.3, 0.7))]
    gt = GroundTruth(coco.dataset([(3, H, W)], []), source="A.json")
    checked = load_results(records, gt)[3]
    planes = results_to_planes(checked, height=H, width=W)
    assert planes.masks.numpy().tolist() == np.stack(masks).tolist()
    assert planes.boxes.tolist() == [[2, 1, 20, 9], [10, 5, 12, 30]]
    back = planes_to_results(3, planes)
    assert [r["bbox"] for r in back] == [r["bbox"] for r in records]
    assert [r["score"] for r in back] == pytest.approx([0.3, 0.7])


# ---------------------------------------------------------------------------------------------- bad input
def test_results_for_unknown_image_ids_are_rejected(coco, two_images):
    gt = GroundTruth(two_images[0], source="A.json")
    records = [coco.result(7, coco.rect_mask(H, W, 0, 5, 0, 5), 0.5),
               coco.result(8, coco.rect_mask(H, W, 0, 5, 0, 5), 0.5)]
    with pytest.raises(InputError, match=r"R.json: 2 results refer to image ids that are not in A.json \(ids 7, 8\)"):
        load_results(records, gt, where="R.json")


def test_results_with_another_image_size_are_rejected(coco, two_images):
    gt = GroundTruth(two_images[0], source="A.json")
    records = [coco.result(1, coco.rect_mask(H * 2, W * 2, 0, 5, 0, 5), 0.5)]
    with pytest.raises(InputError, match=r"result #0 \(image_id 1\): mask is 120x80 \(WxH\) but the image is 60x40"):
        load_results(records, gt, where="R.json")


def test_nan_and_missing_scores_are_rejected(coco, two_images, tmp_path):
    gt = GroundTruth(two_images[0], source="A.json")
    record = coco.result(1, coco.rect_mask(H, W, 0, 5, 0, 5), 0.5)
    path = tmp_path / "results.json"
    path.write_text(json.dumps([record, dict(record, score=float("nan"))]))  # json writes the literal NaN
    with pytest.raises(InputError, match=r"result #1 \(image_id 1\): score is nan \(not a finite number\)"):
        load_results(path, gt)
    with pytest.raises(InputError, match="score must be a number"):
        load_results([{k: v for k, v in record.items() if k != "score"}], gt)


def test_malformed_results_are_rejected(coco, two_images, tmp_path):
    gt = GroundTruth(two_images[0], source="A.json")
    record = coco.result(1, coco.rect_mask(H, W, 0, 5, 0, 5), 0.5)
    cases = [
        ({"a": 1}, "JSON list"),
        ([dict(record, category_id=3)], "not the plane category"),
        ([dict(record, bbox=[0, 0, float("inf"), 1])], "bbox must be 4 finite numbers"),
        ([dict(record, segmentation={"size": [H, W], "counts": 5})], "unreadable RLE counts"),
        ([{k: v for k, v in record.items() if k != "segmentation"}], "segmentation is missing"),
        ([dict(record, image_id="1")], "image_id must be an integer"),
    ]
    for records, message in cases:
        with pytest.raises(InputError, match=message):
            load_results(records, gt)
    empty = tmp_path / "empty.json"
    empty.write_text("")
    with pytest.raises(InputError, match="not valid JSON"):
        load_results(empty, gt)


def test_bad_ground_truth_is_rejected(coco):
    good = coco.dataset([(1, H, W)], [coco.annotation(1, coco.rect_mask(H, W, 0, 5, 0, 5))])
    cases = [
        (dict(good, categories=[{"id": 2, "name": "chair"}]), "no category with id 1"),
        (dict(good, images=good["images"] * 2), "duplicate image id 1"),
        (dict(good, images=[dict(good["images"][0], width=0)]), "positive integer 'width'"),
        (dict(good, annotations=[dict(good["annotations"][0], image_id=5)]), "image_id 5 is not in"),
        (dict(good, annotations=[coco.annotation(1, coco.rect_mask(H + 1, W, 0, 5, 0, 5))]), "mask is 60x41"),
        ([], "not a COCO annotation file"),
    ]
    for data, message in cases:
        with pytest.raises(InputError, match=message):
            GroundTruth(data, source="A.json")


def test_ground_truth_accepts_polygons_and_renumbers_ids(coco):
    data = coco.dataset([(1, H, W)], [
        dict(coco.annotation(1, coco.rect_mask(H, W, 0, 10, 0, 10)), id=0),  # id 0 would break COCOeval
        {"image_id": 1, "category_id": 1, "segmentation": [[20, 0, 30, 0, 30, 10, 20, 10]], "iscrowd": 0},
        dict(coco.annotation(1, coco.rect_mask(H, W, 30, 40, 0, 10)), category_id=4),
    ])
    gt = GroundTruth(data, source="A.json")
    assert [a["id"] for a in gt.annotations(1)] == [1, 2]
    assert gt.warnings and "other than plane" in gt.warnings[0]
    planes = gt.planes(1)
    assert len(planes) == 2 and planes.masks[0].sum() == 100
    assert gt.annotations(1)[1]["bbox"] == [20.0, 0.0, 10.0, 10.0]


def test_only_the_100_best_results_per_image_matter(coco):
    # the one true detection scores below 149 (then 99) misses: ranked 150th it is past COCOeval's 100
    # detections per image (AP 0); ranked 100th it is found at precision 1/100 (AP 1 %)
    gt_dict = coco.dataset([(1, H, W)], [coco.annotation(1, coco.rect_mask(H, W, 0, 10, 0, 10))])
    misses = [coco.result(1, coco.rect_mask(H, W, 30, 40, 50, 60), 0.5 + 0.001 * k) for k in range(149)]
    hit = coco.result(1, coco.rect_mask(H, W, 0, 10, 0, 10), 0.4)
    assert _evaluate(gt_dict, misses + [hit]).metrics["mask"]["AP50"] == pytest.approx(0.0)
    assert _evaluate(gt_dict, misses[:99] + [hit]).metrics["mask"]["AP50"] == pytest.approx(1.0)



def test_void_pixels_leave_ignore_regions_out_of_both_masks(coco):
    """A plane with a depth-less part (an ignore region) and an outline band (another, overlapping the label), and
    a prediction that covers the whole plane: COCO's convention counts the depth-less part against the prediction,
    the void convention counts the ignored pixels neither way."""
    from pycocotools import mask as mask_utils

    r = coco.rect_mask
    plane = r(H, W, 0, 40, 0, 30)                  # 1200 px
    no_depth = r(H, W, 0, 40, 10, 30)              # 800 px of it without depth
    band = r(H, W, 0, 40, 8, 12)                   # an outline band, 2 px each side of the label's edge
    label = plane & ~no_depth                      # the label: columns 0:10, 400 px
    gt_dict = coco.dataset([(1, H, W)], [coco.annotation(1, label),
                                         coco.annotation(1, no_depth, iscrowd=1, ignore="no_depth"),
                                         coco.annotation(1, band, iscrowd=1, ignore="border")])
    gt = GroundTruth(gt_dict, source="A.json")
    # COCO: IoU 400 / 1200 = 0.33 (missed at 0.5); void: both masks are columns 0:8, IoU 1
    results = load_results([coco.result(1, plane, 0.9)], gt, where="R.json")
    ap = {}
    for void in (False, True):
        evaluator = COCOEvaluator(gt, void_pixels=void)
        run = run_evaluation(results_samples(gt, results, image_ids=[1]), evaluator, progress=False)
        ap[void] = run.metrics["mask"]["AP50"]
        # the raw records (what results.json holds) keep the full predicted mask either way
        assert float(mask_utils.area(evaluator.results[0]["segmentation"])) == 1200
    assert ap[False] == pytest.approx(0.0)
    assert ap[True] == pytest.approx(100.0)
    assert int(gt.with_void_removed().planes(1).masks.sum()) == 40 * 8
    assert int(gt.planes(1).masks.sum()) == 400  # the original is not changed by making the copy
    # one kind of ignore region at a time: the band alone leaves 800 depth-less px against the prediction
    # (IoU 320 / 1040), no_depth alone makes it right (IoU 400 / 400)
    assert int(gt.void(1, {"border"}).sum()) == 40 * 4 and gt.void(1, {"fragments"}) is None
    for reasons, expected in (({"border"}, 0.0), ({"no_depth"}, 100.0)):
        evaluator = COCOEvaluator(gt, void_pixels=True, void_reasons=reasons)
        run = run_evaluation(results_samples(gt, results, image_ids=[1]), evaluator, progress=False)
        assert run.metrics["mask"]["AP50"] == pytest.approx(expected)
