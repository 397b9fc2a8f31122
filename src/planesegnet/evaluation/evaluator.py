"""Dataset evaluators sharing ``reset() / process(sample) / evaluate() -> dict`` (detectron2's pattern), the samples
they consume, and the loop that feeds them from a model or from a COCO results file.

``evaluate()`` returns nested dicts keyed by what is measured::

    {"box": {"AP50": 41.2, ...}, "mask": {...}, "seg": {"VOI": {"gt_planar": 1.7, ...}, ...}, "speed": {...}}
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator, Optional, Sequence

import numpy as np
import torch
from tqdm import tqdm

from ..errors import InputError, PlaneSegError
from ..structures import Planes
from ..utils.io import read_depth_png, read_rgb
from .coco import GroundTruth, ImageInfo, planes_to_results, results_to_planes, run_cocoeval
from .segmentation import CONVENTIONS, convention_masks, segmentation_scores

#: PlaneRCNN counts a pixel as having depth when depth > 1e-4 m (evaluate_utils.py: evaluateBatchDetection).
VALID_DEPTH_MIN_M = 1e-4


@dataclass(frozen=True)
class EvalSample:
    """One evaluated image.

    Fields:
        image:       the image's entry in the annotation file (id, file_name, width W, height H)
        gt:          ground-truth Planes, masks (G, H, W)
        pred:        every predicted candidate (any score), masks (P, H, W); evaluators threshold as they need
        valid_depth: (H, W) bool, True where ground-truth depth is valid; None when no depth is known
        inference_s: seconds the model took for this image (None for a results file)
        pred_records: the COCO result records ``pred`` was decoded from, in the same order, when they exist
                      (a results file); spares the COCO evaluator from encoding the masks again
    """

    image: ImageInfo
    gt: Planes
    pred: Planes
    valid_depth: Optional[np.ndarray] = None
    inference_s: Optional[float] = None
    pred_records: Optional[list] = None


class DatasetEvaluator:
    """Accumulates per-image results with ``process`` and reduces them with ``evaluate``."""

    def reset(self) -> None:
        raise NotImplementedError

    def process(self, sample: EvalSample) -> None:
        raise NotImplementedError

    def evaluate(self) -> dict:
        raise NotImplementedError

    def per_image(self) -> dict[int, dict]:
        """image id -> {column: value} for the per-image CSV (optional)."""
        return {}


class DatasetEvaluators(DatasetEvaluator):
    """Several evaluators run as one; their ``evaluate`` dicts are merged (a key may come from one only)."""

    def __init__(self, evaluators: Sequence[DatasetEvaluator]):
        self.evaluators = list(evaluators)

    def reset(self) -> None:
        for e in self.evaluators:
            e.reset()

    def process(self, sample: EvalSample) -> None:
        for e in self.evaluators:
            e.process(sample)

    def evaluate(self) -> dict:
        merged: dict = {}
        for e in self.evaluators:
            for key, value in e.evaluate().items():
                if key == "warnings":
                    merged.setdefault("warnings", []).extend(value)
                    continue
                if key in merged:
                    raise ValueError(f"two evaluators both report {key!r}")
                merged[key] = value
        return merged

    def per_image(self) -> dict[int, dict]:
        rows: dict[int, dict] = {}
        for e in self.evaluators:
            for image_id, row in e.per_image().items():
                rows.setdefault(image_id, {}).update(row)
        return rows


def _check_sizes(sample: EvalSample) -> None:
    size = (sample.image.height, sample.image.width)
    if sample.gt.image_size != size or sample.pred.image_size != size:
        raise PlaneSegError(f"image {sample.image.id} ({sample.image.file_name}): ground truth is "
                            f"{sample.gt.image_size}, predictions are {sample.pred.image_size}, "
                            f"the annotation file says {size} (H, W)")


class COCOEvaluator(DatasetEvaluator):
    """AP^box and AP^mask (AP@[.5:.95], AP50, AP75, ...) of the plane class through pycocotools' COCOeval.

    Every candidate is scored (AP needs the low-score tail); COCOeval keeps the 100 highest per image.
    Images that were not processed are left out of the evaluation (``--limit``, failed images).

    ``void_pixels=True`` scores masks with the pixels of the image's ignore regions (``iscrowd: 1``) left out of
    both the predicted and the ground-truth masks, as Cityscapes does with its void pixels: what a label does not
    know (no depth, fragments, outline bands) counts neither way. The default is COCO's convention, where a crowd
    region only absorbs detections that match it and its pixels inside a predicted mask count against it.
    ``void_reasons`` restricts the void pixels to the ignore regions of those ``"ignore"`` reasons
    (bench/mask_limits.py: one kind at a time).
    """

    def __init__(self, ground_truth: GroundTruth, *, void_pixels: bool = False,
                 void_reasons: Optional[Iterable[str]] = None):
        self.void_reasons = None if void_reasons is None else frozenset(void_reasons)
        self.ground_truth = ground_truth.with_void_removed(self.void_reasons) if void_pixels else ground_truth
        self.void_pixels = void_pixels
        self.reset()

    def reset(self) -> None:
        self._records: list[dict] = []
        self._scored: list[dict] = []  # what COCOeval scores: the records, or with void_pixels their void-free masks
        self._image_ids: list[int] = []
        self._candidates: dict[int, int] = {}
        self._matched: dict[str, dict[int, int]] = {}

    def process(self, sample: EvalSample) -> None:
        if sample.image.id not in self.ground_truth:
            raise PlaneSegError(f"image id {sample.image.id} is not in {self.ground_truth.source}")
        _check_sizes(sample)
        self._image_ids.append(sample.image.id)
        records = sample.pred_records
        if records is None:
            records = planes_to_results(sample.image.id, sample.pred)
        elif len(records) != len(sample.pred):
            raise ValueError(f"image {sample.image.id}: {len(records)} result records for {len(sample.pred)} planes")
        self._candidates[sample.image.id] = len(records)
        self._records.extend(records)
        void = self.ground_truth.void(sample.image.id, self.void_reasons) if self.void_pixels else None
        if void is None:
            self._scored.extend(records)
        else:  # the same detections, their masks without the void pixels (results files keep the full masks)
            pred = sample.pred
            keep = torch.as_tensor(~void, device=pred.masks.device)
            self._scored.extend(planes_to_results(sample.image.id, replace(pred, masks=pred.masks & keep)))

    @property
    def results(self) -> list[dict]:
        """Every processed candidate as a COCO result record (see ``coco.results_to_json``)."""
        return self._records

    def evaluate(self) -> dict:
        warnings = []
        if not self._image_ids:
            raise PlaneSegError("no image was evaluated")
        gt_count = sum(len([a for a in self.ground_truth.annotations(i) if not a["iscrowd"]])
                       for i in self._image_ids)
        if gt_count == 0:
            warnings.append("the evaluated images have no ground-truth planes: AP is undefined (null)")
        if not self._records:
            warnings.append("there are no predictions at all: every AP is 0")
        out = {"warnings": warnings}
        pr = {}
        for key, iou_type in (("box", "bbox"), ("mask", "segm")):
            scores = run_cocoeval(self.ground_truth, self._scored, iou_type=iou_type, image_ids=self._image_ids)
            out[key] = scores.stats
            pr["recall"] = scores.recall
            pr[f"{key}_precision_50"] = scores.precision_50
            pr[f"{key}_precision_75"] = scores.precision_75
            self._matched[key] = scores.matched_50
        out["pr"] = pr
        return out

    def per_image(self) -> dict[int, dict]:
        rows = {}
        for image_id in self._image_ids:
            rows[image_id] = {"candidates": self._candidates[image_id]}
            for key in ("box", "mask"):
                if key in self._matched:
                    rows[image_id][f"{key}_matched50"] = self._matched[key].get(image_id, 0)
        return rows


class SegmentationEvaluator(DatasetEvaluator):
    """VOI, RI and SC (``segmentation.py``) in each pixel convention, averaged over images.

    Predictions with score > ``score_threshold`` (what ``PlaneSegNet.predict`` returns by default) form the
    predicted label map (highest score wins where masks overlap); an image whose validity mask is empty for a
    convention is left out of that convention's mean.
    """

    def __init__(self, *, score_threshold: float, conventions: Sequence[str] = ("all_pixels", "gt_planar")):
        unknown = [c for c in conventions if c not in CONVENTIONS]
        if unknown:
            raise ValueError(f"unknown pixel conventions {unknown}; known: {sorted(CONVENTIONS)}")
        self.score_threshold = float(score_threshold)
        self.conventions = tuple(conventions)
        self.reset()

    def reset(self) -> None:
        self._rows: dict[int, dict] = {}
        self._values = {c: {"VOI": [], "RI": [], "SC": []} for c in self.conventions}

    def process(self, sample: EvalSample) -> None:
        _check_sizes(sample)
        gt_labels = sample.gt.to_label_map()
        kept = sample.pred[sample.pred.scores > self.score_threshold]
        pred_labels = kept.to_label_map()
        masks = convention_masks(gt_labels, valid_depth=sample.valid_depth)
        row = {"gt_planes": len(sample.gt), "pred_planes": len(kept)}
        for convention in self.conventions:
            if convention not in masks:
                raise PlaneSegError(f"image {sample.image.id}: pixel convention {convention!r} needs "
                                    + ("depth (--depth DIR)" if convention == "valid_depth" else "no depth"))
            scores = segmentation_scores(gt_labels, pred_labels, valid_mask=masks[convention])
            for name in ("VOI", "RI", "SC"):
                value = None if scores is None else getattr(scores, name.lower())
                row[f"{name}_{convention}"] = value
                if value is not None:
                    self._values[convention][name].append(value)
            row[f"pixels_{convention}"] = 0 if scores is None else scores.pixels
        self._rows[sample.image.id] = row

    def evaluate(self) -> dict:
        seg: dict = {name: {} for name in ("VOI", "RI", "SC")}
        seg["images"] = {}
        warnings = []
        for convention in self.conventions:
            values = self._values[convention]
            n = len(values["VOI"])
            seg["images"][convention] = n
            for name in ("VOI", "RI", "SC"):
                seg[name][convention] = float(np.mean(values[name])) if n else None
            skipped = len(self._rows) - n
            if skipped:
                warnings.append(f"{skipped} image(s) have no {convention} pixels and are left out of the "
                                f"{convention} VOI/RI/SC means")
        seg["score_threshold"] = self.score_threshold
        seg["conventions"] = {c: CONVENTIONS[c] for c in self.conventions}
        return {"seg": seg, "warnings": warnings}

    def per_image(self) -> dict[int, dict]:
        return dict(self._rows)


class SpeedEvaluator(DatasetEvaluator):
    """Frames per second of the model calls made during the run (images / Σ predict seconds).

    The first call is left out when there are more (it pays for lazy initialisation and cache warm-up).
    Reports nothing (null) for a results file.
    """

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._seconds: dict[int, float] = {}

    def process(self, sample: EvalSample) -> None:
        if sample.inference_s is not None:
            self._seconds[sample.image.id] = float(sample.inference_s)

    def evaluate(self) -> dict:
        seconds = list(self._seconds.values())
        warmup = 1 if len(seconds) > 1 else 0
        timed = np.asarray(seconds[warmup:], dtype=np.float64)
        if timed.size == 0:
            return {"speed": {"fps": None, "ms_median": None, "ms_mean": None, "images_timed": 0,
                              "warmup_excluded": 0}}
        total = float(timed.sum())
        return {"speed": {"fps": float(timed.size / total) if total > 0 else None,
                          "ms_median": float(np.median(timed) * 1e3), "ms_mean": float(timed.mean() * 1e3),
                          "images_timed": int(timed.size), "warmup_excluded": warmup}}

    def per_image(self) -> dict[int, dict]:
        return {i: {"ms": s * 1e3} for i, s in self._seconds.items()}


# ---------------------------------------------------------------------------------------------- sample sources
def depth_path(depth_dir: Path, image: ImageInfo) -> Path:
    """``<depth_dir>/<stem of file_name>.png``"""
    return Path(depth_dir) / (Path(image.file_name).stem + ".png")


def read_valid_depth(path: Path, *, depth_scale: float, image: ImageInfo) -> np.ndarray:
    """(H, W) bool: depth > 1e-4 m (PlaneRCNN's test); InputError if the depth image has another size."""
    depth_m = read_depth_png(path, depth_scale)
    if depth_m.shape != (image.height, image.width):
        raise InputError(f"{path}: depth is {depth_m.shape[1]}x{depth_m.shape[0]} but image {image.id} "
                         f"is {image.width}x{image.height} in the annotation file")
    return depth_m > VALID_DEPTH_MIN_M


def check_files_exist(paths: Iterable[Path], *, what: str) -> None:
    """Fail before any work if inputs are missing: an evaluation that dies after an hour helps no one."""
    missing = [p for p in paths if not Path(p).is_file()]
    if missing:
        raise InputError(f"{len(missing)} {what} file(s) are missing, e.g. {missing[0]}")


#: COCOeval's default maxDets[-1]: it never looks past the 100 highest-scoring detections of an image
MAX_DETECTIONS_PER_IMAGE = 100


def results_samples(gt: GroundTruth, results_by_image: dict[int, list[dict]], *, image_ids: Sequence[int],
                    depth_dir: Optional[Path] = None, depth_scale: float = 1000.0,
                    max_detections: int = MAX_DETECTIONS_PER_IMAGE) -> Iterator[EvalSample]:
    """Samples from a checked results file (``coco.load_results``).

    Only the ``max_detections`` highest-scoring results of an image are decoded: COCOeval ignores the rest (it
    keeps the first ``maxDets`` after a stable sort by score, as here), and decoding thousands of masks would
    only cost memory.
    """
    for image_id in image_ids:
        image = gt.image(image_id)
        valid = None
        if depth_dir is not None:
            valid = read_valid_depth(depth_path(depth_dir, image), depth_scale=depth_scale, image=image)
        records = sorted(results_by_image.get(image_id, []), key=lambda r: -r["score"])[:max_detections]
        pred = results_to_planes(records, height=image.height, width=image.width)
        yield EvalSample(image=image, gt=gt.planes(image_id), pred=pred, valid_depth=valid, pred_records=records)


def model_samples(gt: GroundTruth, model, *, images_dir: Path, image_ids: Sequence[int],
                  depth_dir: Optional[Path] = None, depth_scale: float = 1000.0,
                  candidate_threshold: float = 0.0, nms: Optional[str] = None,
                  failures: Optional[list] = None) -> Iterator[EvalSample]:
    """Samples from running ``model.predict(rgb, score_threshold=candidate_threshold[, nms=nms])`` on each image.

    The timed span is the predict call and the copy of its Planes to the CPU (so asynchronous GPU work is paid
    for inside it); reading the image is not timed.

    An unreadable image is reported in ``failures`` as (image id, message) and skipped (it is then left out of
    every metric); an image whose size differs from the annotation file stops the run.
    """
    for image_id in image_ids:
        image = gt.image(image_id)
        path = Path(images_dir) / image.file_name
        try:
            rgb = read_rgb(path)
        except InputError as e:
            if failures is None:
                raise
            failures.append((image_id, str(e)))
            continue
        if rgb.shape[:2] != (image.height, image.width):
            raise InputError(f"{path}: image is {rgb.shape[1]}x{rgb.shape[0]} but {gt.source} says "
                             f"{image.width}x{image.height} for image id {image_id}")
        valid = None
        if depth_dir is not None:
            valid = read_valid_depth(depth_path(depth_dir, image), depth_scale=depth_scale, image=image)
        options = {} if nms is None else {"nms": nms}
        start = time.perf_counter()
        pred = model.predict(rgb, score_threshold=candidate_threshold, **options)
        if not isinstance(pred, Planes):
            raise PlaneSegError(f"model.predict returned {type(pred).__name__}, expected Planes")
        pred = pred.to("cpu")
        seconds = time.perf_counter() - start
        yield EvalSample(image=image, gt=gt.planes(image_id), pred=pred, valid_depth=valid, inference_s=seconds)


@dataclass
class EvaluationRun:
    """What ``run_evaluation`` returns: the merged metrics and one row per processed image, in order."""

    metrics: dict
    rows: list[dict]


def run_evaluation(samples: Iterable[EvalSample], evaluator: DatasetEvaluator, *, total: Optional[int] = None,
                   progress: bool = True) -> EvaluationRun:
    """reset, process every sample (with a progress bar on stderr), evaluate."""
    evaluator.reset()
    order: list[tuple[int, str]] = []
    for sample in tqdm(samples, total=total, desc="eval", unit="img", file=sys.stderr,
                       disable=not progress, leave=False):
        evaluator.process(sample)
        order.append((sample.image.id, sample.image.file_name))
    metrics = evaluator.evaluate()
    per_image = evaluator.per_image()
    rows = [{"image_id": image_id, "file_name": name, **per_image.get(image_id, {})} for image_id, name in order]
    return EvaluationRun(metrics=metrics, rows=rows)
