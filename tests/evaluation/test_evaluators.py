"""reset / process / evaluate evaluators, the model and results sample sources, depth validity and reports."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from planesegnet.errors import InputError, PlaneSegError
from planesegnet.evaluation.coco import GroundTruth
from planesegnet.evaluation.evaluator import (COCOEvaluator, DatasetEvaluators, EvalSample, SegmentationEvaluator,
                                              SpeedEvaluator, model_samples, results_samples, run_evaluation)
from planesegnet.evaluation.report import build_eval_report, format_eval_table, plot_pr_curves, write_csv_atomic
from planesegnet.structures import Planes

H, W = 24, 32


@pytest.fixture
def ground_truth(coco):
    r = coco.rect_mask
    anns = [coco.annotation(1, r(H, W, 0, 12, 0, 16)), coco.annotation(1, r(H, W, 12, 24, 0, 32)),
            coco.annotation(2, r(H, W, 0, 24, 10, 20))]
    return GroundTruth(coco.dataset([(1, H, W), (2, H, W)], anns), source="A.json")


class OracleModel:
    """Returns the ground truth as its prediction, plus a low-score false positive (a test double for the
    lead's PlaneSegNet: same ``predict(rgb, score_threshold=...)`` signature)."""

    def __init__(self, ground_truth):
        self.ground_truth = ground_truth
        self.calls = []
        self.score_threshold = 0.3

    def predict(self, rgb, *, score_threshold=None):
        self.calls.append(score_threshold)
        image = next(i for i in self.ground_truth.images if i.file_name.endswith(f"{int(rgb[0, 0, 0]):03d}.png"))
        gt = self.ground_truth.planes(image.id)
        blob = np.zeros((1, H, W), dtype=bool)
        blob[0, :2, :2] = True
        masks = np.concatenate([gt.masks.numpy(), blob])
        return Planes.from_masks(masks, scores=np.r_[np.linspace(0.9, 0.8, len(gt)), 0.05].astype(np.float32))


def _write_images(tmp_path, gt):
    for image in gt.images:
        path = tmp_path / image.file_name
        path.parent.mkdir(parents=True, exist_ok=True)
        rgb = np.full((image.height, image.width, 3), image.id, dtype=np.uint8)  # the id tells the oracle
        Image.fromarray(rgb).save(path)


def _evaluators(gt, **seg):
    return DatasetEvaluators([COCOEvaluator(gt), SegmentationEvaluator(score_threshold=0.3, **seg),
                              SpeedEvaluator()])


def test_model_samples_run_every_candidate_and_time_the_model(ground_truth, tmp_path):
    _write_images(tmp_path, ground_truth)
    model = OracleModel(ground_truth)
    samples = model_samples(ground_truth, model, images_dir=tmp_path, image_ids=[1, 2])
    run = run_evaluation(samples, _evaluators(ground_truth), progress=False)
    assert model.calls == [0.0, 0.0]  # all candidates for AP
    assert run.metrics["mask"]["AP50"] == pytest.approx(100.0)  # the low-score blob comes after every TP
    assert run.metrics["seg"]["SC"]["all_pixels"] == pytest.approx(1.0)  # the blob is below 0.3
    speed = run.metrics["speed"]
    assert speed["images_timed"] == 1 and speed["warmup_excluded"] == 1 and speed["fps"] > 0
    assert [row["image_id"] for row in run.rows] == [1, 2]
    assert run.rows[0]["candidates"] == 3 and run.rows[0]["pred_planes"] == 2 and run.rows[0]["ms"] >= 0


def test_model_samples_skip_unreadable_images_and_stop_on_wrong_sizes(ground_truth, tmp_path):
    _write_images(tmp_path, ground_truth)
    (tmp_path / ground_truth.image(1).file_name).write_bytes(b"not a png")
    failures = []
    samples = list(model_samples(ground_truth, OracleModel(ground_truth), images_dir=tmp_path,
                                 image_ids=[1, 2], failures=failures))
    assert [s.image.id for s in samples] == [2]
    assert failures[0][0] == 1 and "not a readable image" in failures[0][1]
    Image.fromarray(np.full((H + 1, W, 3), 2, np.uint8)).save(tmp_path / ground_truth.image(2).file_name)
    with pytest.raises(InputError, match=r"image is 32x25 but A.json says 32x24 for image id 2"):
        list(model_samples(ground_truth, OracleModel(ground_truth), images_dir=tmp_path, image_ids=[2]))


def test_valid_depth_convention_from_depth_files(ground_truth, coco, tmp_path):
    depth_dir = tmp_path / "depth"
    depth_dir.mkdir()
    for image in ground_truth.images:
        depth = np.full((H, W), 1500, dtype=np.uint16)
        depth[:, :8] = 0  # missing depth on the left
        Image.fromarray(depth).save(depth_dir / f"{image.id:03d}.png")
    # predict image 1 perfectly except for the missing-depth columns, where a third plane is claimed
    wrong = np.zeros((H, W), dtype=bool)
    wrong[:, :8] = True
    gt1 = ground_truth.planes(1).masks.numpy() & ~wrong
    results = {1: [coco.result(1, m, 0.9) for m in gt1] + [coco.result(1, wrong, 0.95)], 2: []}
    from planesegnet.evaluation.coco import load_results

    checked = load_results([r for rs in results.values() for r in rs], ground_truth)
    samples = results_samples(ground_truth, checked, image_ids=[1], depth_dir=depth_dir, depth_scale=1000.0)
    run = run_evaluation(samples, _evaluators(ground_truth, conventions=("valid_depth", "gt_planar")),
                         progress=False)
    seg = run.metrics["seg"]
    assert seg["VOI"]["valid_depth"] == pytest.approx(0.0, abs=1e-9)  # the error is where depth is missing
    assert seg["SC"]["valid_depth"] == pytest.approx(1.0)
    assert seg["SC"]["gt_planar"] < 1.0  # ... but on GT planar pixels it shows
    assert run.rows[0]["pixels_valid_depth"] == H * (W - 8)
    assert seg["conventions"]["valid_depth"].startswith("pixels with valid ground-truth depth")


def test_valid_depth_needs_depth(ground_truth):
    evaluator = SegmentationEvaluator(score_threshold=0.5, conventions=("valid_depth",))
    sample = EvalSample(image=ground_truth.image(1), gt=ground_truth.planes(1), pred=Planes.empty(H, W))
    with pytest.raises(PlaneSegError, match="needs depth"):
        evaluator.process(sample)
    with pytest.raises(ValueError, match="unknown pixel conventions"):
        SegmentationEvaluator(score_threshold=0.5, conventions=("everything",))


def test_reset_clears_state_and_sizes_are_checked(ground_truth):
    evaluator = _evaluators(ground_truth)
    good = EvalSample(image=ground_truth.image(1), gt=ground_truth.planes(1), pred=ground_truth.planes(1),
                      inference_s=0.01)
    evaluator.process(good)
    first = evaluator.evaluate()
    evaluator.reset()
    evaluator.process(good)
    again = evaluator.evaluate()
    assert first["mask"] == again["mask"] and first["seg"]["SC"] == again["seg"]["SC"]
    assert first["speed"]["fps"] == pytest.approx(100.0)  # one image: nothing to exclude as warm-up
    evaluator.reset()
    with pytest.raises(PlaneSegError, match="no image was evaluated"):
        evaluator.evaluate()
    bad = EvalSample(image=ground_truth.image(1), gt=ground_truth.planes(1), pred=Planes.empty(H + 1, W))
    with pytest.raises(PlaneSegError, match="predictions are"):
        evaluator.process(bad)


def test_speed_is_null_without_timings():
    evaluator = SpeedEvaluator()
    assert evaluator.evaluate()["speed"]["fps"] is None


def test_reports_table_csv_and_pr_plot(ground_truth, tmp_path):
    evaluator = _evaluators(ground_truth)
    samples = [EvalSample(image=ground_truth.image(i), gt=ground_truth.planes(i), pred=ground_truth.planes(i))
               for i in (1, 2)]
    run = run_evaluation(samples, evaluator, progress=False)
    report = build_eval_report(run.metrics, images=2, meta={"results": "R.json"})
    for key in ("box_AP50", "mask_AP50", "box_AP", "mask_AP", "VOI", "RI", "SC", "fps", "images"):
        assert key in report
    assert set(report["VOI"]) == {"all_pixels", "gt_planar"}
    table = format_eval_table(report)
    assert "all_pixels" in table and "gt_planar" in table and "PlaneTR" in table and "100.00" in table
    write_csv_atomic(tmp_path / "per_image.csv", run.rows)
    lines = (tmp_path / "per_image.csv").read_text().splitlines()
    assert lines[0].startswith("image_id,file_name,candidates") and len(lines) == 3
    plot_pr_curves(tmp_path / "pr.png", report["pr_curve"], report=report)
    with Image.open(tmp_path / "pr.png") as im:
        assert im.format == "PNG" and im.size == (600, 450)
