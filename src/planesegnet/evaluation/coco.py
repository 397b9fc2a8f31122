"""COCO ground truth and results for the single class "plane", validated, and a quiet wrapper around pycocotools'
COCOeval (the matcher every detection paper uses: one ground truth matches at most one detection, highest score
first; we never re-implement it).

Validation happens here, at the file boundary, so that a results file that does not belong to an annotation file
(unknown image ids, other image sizes, NaN scores) stops with one clear message naming the file instead of a
pycocotools assertion or a silently wrong AP.
"""
from __future__ import annotations

import contextlib
import copy
import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence, Union

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from ..errors import InputError
from ..structures import Planes
from ..utils.checks import ImageInfo, is_finite_number, is_int, is_number, parse_images  # noqa: F401 (re-exported)
from ..utils.io import read_json

PLANE_CATEGORY_ID = 1
#: COCOeval's IoU thresholds are .50:.05:.95; index 0 is IoU 0.5, index 5 is IoU 0.75.
_IOU50, _IOU75 = 0, 5
_STAT_NAMES = ("AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl")


def _fmt_ids(ids: Iterable, limit: int = 5) -> str:
    ids = list(ids)
    shown = ", ".join(str(i) for i in ids[:limit])
    return shown + (", ..." if len(ids) > limit else "")


def segmentation_to_rle(segmentation, *, height: int, width: int, where: str) -> dict:
    """Any COCO segmentation (compressed RLE, uncompressed RLE, polygons) -> compressed RLE with bytes counts.

    Raises InputError (message starts with ``where``) when it is malformed or not ``height`` × ``width``.
    """
    if isinstance(segmentation, dict):
        size = segmentation.get("size")
        counts = segmentation.get("counts")
        if (not isinstance(size, (list, tuple)) or len(size) != 2 or not all(is_int(s) for s in size)
                or counts is None):
            raise InputError(f"{where}: segmentation is not a COCO RLE ({{'size': [H, W], 'counts': ...}})")
        if list(size) != [height, width]:
            raise InputError(f"{where}: mask is {size[1]}x{size[0]} (WxH) but the image is {width}x{height}")
        try:
            if isinstance(counts, list):
                return mask_utils.frPyObjects(dict(size=list(size), counts=counts), height, width)
            if isinstance(counts, str):
                counts = counts.encode("ascii")
            if not isinstance(counts, bytes):
                raise TypeError("counts must be a string or a list")
            rle = {"size": [height, width], "counts": counts}
            mask_utils.area(rle)  # decodes the counts: a corrupt string fails here, not inside COCOeval
            return rle
        except (TypeError, ValueError, UnicodeEncodeError) as e:
            raise InputError(f"{where}: unreadable RLE counts ({e})") from None
    if isinstance(segmentation, list):
        polygons = [p for p in segmentation if isinstance(p, list)]
        if len(polygons) != len(segmentation) or not polygons or any(
                len(p) < 6 or len(p) % 2 or not all(is_finite_number(v) for v in p)
                for p in polygons):
            raise InputError(f"{where}: segmentation is neither an RLE nor a list of polygons [x1, y1, x2, y2, ...]")
        return mask_utils.merge(mask_utils.frPyObjects(polygons, height, width))
    raise InputError(f"{where}: segmentation is missing or not an RLE/polygon list")


def _check_bbox(bbox, where: str) -> list[float]:
    if (not isinstance(bbox, (list, tuple)) or len(bbox) != 4
            or not all(is_finite_number(v) for v in bbox)):
        raise InputError(f"{where}: bbox must be 4 finite numbers [x, y, w, h], got {bbox!r}")
    if bbox[2] < 0 or bbox[3] < 0:
        raise InputError(f"{where}: bbox has a negative width or height: {list(bbox)}")
    return [float(v) for v in bbox]


def _quiet():
    """pycocotools prints progress on stdout; keep it off the user's console (and off --json output)."""
    return contextlib.redirect_stdout(io.StringIO())


def _xywh_to_xyxy(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.concatenate([boxes[:, :2], boxes[:, :2] + boxes[:, 2:]], axis=1)


def _decode_masks(rles: Sequence[dict], height: int, width: int) -> np.ndarray:
    """list of RLE -> (N, H, W) bool"""
    if not rles:
        return np.zeros((0, height, width), dtype=bool)
    with warnings.catch_warnings():
        # pycocotools' Cython decode trips numpy 2's __array__(copy=) deprecation; harmless, and not ours to fix
        warnings.simplefilter("ignore", DeprecationWarning)
        decoded = mask_utils.decode(list(rles))
    return np.ascontiguousarray(decoded.transpose(2, 0, 1).astype(bool))


# ---------------------------------------------------------------------------------------------- ground truth
class GroundTruth:
    """A plane annotation file (DESIGN.md format), validated and indexed by image.

    Annotations keep their file order within an image (so annotation k is label k of the image's label map);
    they are renumbered 1..n internally because COCOeval treats an annotation id of 0 as "unmatched".
    """

    def __init__(self, data: dict, *, source: str = "annotations"):
        self.source = source
        self.images = parse_images(data, source=source)
        if not self.images:
            raise InputError(f"{source}: the annotation file has no images")
        self.warnings: list[str] = []
        self._by_id = {img.id: img for img in self.images}
        categories = data.get("categories", [])
        if not isinstance(categories, list) or not any(
                isinstance(c, dict) and c.get("id") == PLANE_CATEGORY_ID for c in categories):
            raise InputError(f"{source}: no category with id {PLANE_CATEGORY_ID} (plane) in 'categories'")
        annotations = data.get("annotations", [])
        if not isinstance(annotations, list):
            raise InputError(f"{source}: 'annotations' must be a list")
        self._anns: dict[int, list[dict]] = {img.id: [] for img in self.images}
        other_categories = set()
        for k, ann in enumerate(annotations):
            where = f"{source}: annotations[{k}]"
            if not isinstance(ann, dict):
                raise InputError(f"{where}: not an object")
            image_id = ann.get("image_id")
            if not is_int(image_id) or image_id not in self._by_id:
                raise InputError(f"{where}: image_id {image_id!r} is not in the file's 'images'")
            if ann.get("category_id", PLANE_CATEGORY_ID) != PLANE_CATEGORY_ID:
                other_categories.add(ann.get("category_id"))
                continue
            img = self._by_id[image_id]
            rle = segmentation_to_rle(ann.get("segmentation"), height=img.height, width=img.width,
                                      where=f"{where} (image {image_id})")
            bbox = (_check_bbox(ann["bbox"], where) if "bbox" in ann
                    else [float(v) for v in mask_utils.toBbox(rle)])
            entry = {
                "image_id": int(image_id), "category_id": PLANE_CATEGORY_ID, "segmentation": rle, "bbox": bbox,
                # recomputed from the mask: COCOeval uses it for its small/medium/large ranges
                "area": float(mask_utils.area(rle)), "iscrowd": int(bool(ann.get("iscrowd", 0))),
            }
            if entry["iscrowd"] and ann.get("ignore") is not None:
                # the training labels' reason (fragments, no_depth, border), under a key of its own: COCOeval
                # writes its own "ignore" flag into the annotations it is given
                entry["ignore_reason"] = str(ann["ignore"])
            self._anns[image_id].append(entry)
        if other_categories:
            self.warnings.append(f"{source}: ignored annotations of categories other than plane "
                                 f"({PLANE_CATEGORY_ID}): {_fmt_ids(sorted(map(str, other_categories)))}")
        next_id = 1
        for img in self.images:
            for ann in self._anns[img.id]:
                ann["id"] = next_id
                next_id += 1
        self._coco: Optional[COCO] = None

    @classmethod
    def load(cls, path) -> "GroundTruth":
        return cls(read_json(path), source=str(path))

    def __len__(self) -> int:
        return len(self.images)

    def __contains__(self, image_id) -> bool:
        return image_id in self._by_id

    @property
    def num_annotations(self) -> int:
        return sum(len(v) for v in self._anns.values())

    def image(self, image_id: int) -> ImageInfo:
        return self._by_id[image_id]

    def annotations(self, image_id: int) -> list[dict]:
        return self._anns[image_id]

    def planes(self, image_id: int) -> Planes:
        """Ground-truth planes of one image (crowd regions left out), masks (N, H, W) at the image size."""
        img = self._by_id[image_id]
        anns = [a for a in self._anns[image_id] if not a["iscrowd"]]
        masks = _decode_masks([a["segmentation"] for a in anns], img.height, img.width)
        boxes = _xywh_to_xyxy([a["bbox"] for a in anns]) if anns else np.zeros((0, 4))
        return Planes(masks=masks, boxes=boxes, scores=np.ones(len(anns), dtype=np.float32))

    def void(self, image_id: int, reasons: Optional[Iterable[str]] = None) -> Optional[np.ndarray]:
        """(H, W) bool: the union of the image's ignore regions (``iscrowd: 1``), or of those whose ``"ignore"``
        reason is in ``reasons``; None where there is none."""
        img = self._by_id[image_id]
        keep = None if reasons is None else set(reasons)
        crowd = [a["segmentation"] for a in self._anns[image_id]
                 if a["iscrowd"] and (keep is None or a.get("ignore_reason") in keep)]
        return _decode_masks(crowd, img.height, img.width).any(axis=0) if crowd else None

    def with_void_removed(self, reasons: Optional[Iterable[str]] = None) -> "GroundTruth":
        """A copy whose plane masks leave out the pixels of their image's ignore regions (those of ``reasons``
        only, if given; the void-pixel convention of ``COCOEvaluator``); boxes, crowd regions and ids stay."""
        out = copy.copy(self)
        out._anns, out._coco = {}, None
        for img in self.images:
            void = self.void(img.id, reasons)
            anns = [dict(a) for a in self._anns[img.id]]
            if void is not None:
                for a in anns:
                    if not a["iscrowd"]:
                        mask = mask_utils.decode(a["segmentation"]).astype(bool) & ~void
                        a["segmentation"] = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
                        a["area"] = float(mask_utils.area(a["segmentation"]))
            out._anns[img.id] = anns
        return out

    def coco(self) -> COCO:
        """The pycocotools COCO object of this ground truth (built once, quietly)."""
        if self._coco is None:
            coco = COCO()
            coco.dataset = {
                "images": [{"id": i.id, "width": i.width, "height": i.height, "file_name": i.file_name}
                           for i in self.images],
                "categories": [{"id": PLANE_CATEGORY_ID, "name": "plane"}],
                "annotations": [a for img in self.images for a in self._anns[img.id]],
            }
            with _quiet():
                coco.createIndex()
            self._coco = coco
        return self._coco


# ---------------------------------------------------------------------------------------------- results
def load_results(source: Union[str, Path, list], gt: GroundTruth, *, where: Optional[str] = None
                 ) -> dict[int, list[dict]]:
    """Read and check a COCO results file against ``gt``; returns the results of each ground-truth image.

    Each record must have an ``image_id`` of ``gt``, ``category_id`` 1 (or none), a finite ``score`` and a
    ``segmentation`` (RLE or polygons) of the image's size; ``bbox`` [x, y, w, h] is taken from the mask when absent.
    An empty list is valid (every image has no predictions).
    """
    from_file = isinstance(source, (str, Path))
    where = where or (str(source) if from_file else "results")
    records = read_json(source) if from_file else source  # else: already parsed JSON
    if not isinstance(records, list):
        raise InputError(f"{where}: a COCO results file is a JSON list of "
                         f"{{image_id, category_id, segmentation, bbox, score}} objects")
    for k, r in enumerate(records):
        if not isinstance(r, dict):
            raise InputError(f"{where}: result #{k} is not an object")
        if not is_int(r.get("image_id")):
            raise InputError(f"{where}: result #{k}: image_id must be an integer, got {r.get('image_id')!r}")
    unknown_records = [r["image_id"] for r in records if r["image_id"] not in gt]
    if unknown_records:
        raise InputError(f"{where}: {len(unknown_records)} results refer to image ids that are not in {gt.source} "
                         f"(ids {_fmt_ids(sorted(set(unknown_records)))}); do the two files belong together?")
    by_image: dict[int, list[dict]] = {img.id: [] for img in gt.images}
    for k, r in enumerate(records):
        image_id = r["image_id"]
        here = f"{where}: result #{k} (image_id {image_id})"
        category = r.get("category_id", PLANE_CATEGORY_ID)
        if category != PLANE_CATEGORY_ID:
            raise InputError(f"{here}: category_id {category!r} is not the plane category ({PLANE_CATEGORY_ID})")
        score = r.get("score")
        if not is_number(score):
            raise InputError(f"{here}: score must be a number, got {score!r}")
        if not math.isfinite(score):
            raise InputError(f"{here}: score is {score} (not a finite number)")
        img = gt.image(image_id)
        rle = segmentation_to_rle(r.get("segmentation"), height=img.height, width=img.width, where=here)
        bbox = _check_bbox(r["bbox"], here) if "bbox" in r else [float(v) for v in mask_utils.toBbox(rle)]
        by_image[image_id].append({"image_id": int(image_id), "category_id": PLANE_CATEGORY_ID,
                                   "segmentation": rle, "bbox": bbox, "score": float(score)})
    return by_image


def results_to_planes(records: Sequence[dict], *, height: int, width: int) -> Planes:
    """Checked result records of one image -> Planes (masks (N, H, W), boxes xyxy, scores), in record order."""
    masks = _decode_masks([r["segmentation"] for r in records], height, width)
    boxes = _xywh_to_xyxy([r["bbox"] for r in records]) if records else np.zeros((0, 4))
    return Planes(masks=masks, boxes=boxes, scores=np.array([r["score"] for r in records], dtype=np.float32))


def planes_to_results(image_id: int, planes: Planes) -> list[dict]:
    """Planes of one image -> COCO result records (RLE with bytes counts; see ``results_to_json``)."""
    if len(planes) == 0:
        return []
    masks = planes.masks.cpu().numpy()
    rles = mask_utils.encode(np.asfortranarray(masks.transpose(1, 2, 0).astype(np.uint8)))
    boxes = planes.boxes.detach().cpu().double().numpy()
    scores = planes.scores.detach().cpu().double().numpy()
    records = []
    for rle, box, score in zip(rles, boxes, scores):
        if not math.isfinite(score):
            raise InputError(f"prediction for image {image_id} has a non-finite score ({score})")
        records.append({"image_id": int(image_id), "category_id": PLANE_CATEGORY_ID, "segmentation": rle,
                        "bbox": [float(box[0]), float(box[1]), float(box[2] - box[0]), float(box[3] - box[1])],
                        "score": float(score)})
    return records


def results_to_json(records: Iterable[dict]) -> list[dict]:
    """Result records -> JSON-ready copies (RLE counts as ASCII strings)."""
    out = []
    for r in records:
        r = dict(r)
        seg = r["segmentation"]
        if isinstance(seg.get("counts"), bytes):
            r["segmentation"] = {"size": list(seg["size"]), "counts": seg["counts"].decode("ascii")}
        out.append(r)
    return out


# ---------------------------------------------------------------------------------------------- COCOeval
@dataclass
class CocoScores:
    """COCOeval output for one IoU type. AP/AR values are percentages (0-100) or None where undefined."""

    stats: dict[str, Optional[float]]
    #: (101,) recall thresholds and the interpolated precision at IoU 0.5 and 0.75 (None where undefined)
    recall: list[float]
    precision_50: list[Optional[float]]
    precision_75: list[Optional[float]]
    #: image id -> number of (non-crowd) ground truths matched at IoU 0.5, read from COCOeval's own matching
    matched_50: dict[int, int]


def _results_coco(gt_coco: COCO, records: Sequence[dict], iou_type: str) -> COCO:
    """A results COCO object, as ``COCO.loadRes`` builds it but without its crash on an empty list; the area
    (used only for COCO's small/medium/large ranges) is the box area for "bbox" and the mask area for "segm"."""
    anns = []
    for k, r in enumerate(records):
        a = copy.copy(r)
        a["id"] = k + 1
        a["iscrowd"] = 0
        a["area"] = float(r["bbox"][2] * r["bbox"][3]) if iou_type == "bbox" else float(
            mask_utils.area(r["segmentation"]))
        anns.append(a)
    res = COCO()
    res.dataset = {"images": list(gt_coco.dataset["images"]), "categories": list(gt_coco.dataset["categories"]),
                   "annotations": anns}
    with _quiet():
        res.createIndex()
    return res


def run_cocoeval(gt: GroundTruth, records: Sequence[dict], *, iou_type: str,
                 image_ids: Optional[Sequence[int]] = None) -> CocoScores:
    """COCOeval (``iou_type`` "bbox" or "segm") of checked result records on ``image_ids`` (default: all)."""
    if iou_type not in ("bbox", "segm"):
        raise ValueError(f"iou_type must be 'bbox' or 'segm', got {iou_type!r}")
    gt_coco = gt.coco()
    dt_coco = _results_coco(gt_coco, records, iou_type)
    evaluator = COCOeval(gt_coco, dt_coco, iou_type)
    evaluator.params.catIds = [PLANE_CATEGORY_ID]
    evaluator.params.imgIds = sorted(image_ids if image_ids is not None else [i.id for i in gt.images])
    with _quiet():
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    stats = {name: (None if v < 0 else float(v) * 100.0) for name, v in zip(_STAT_NAMES, evaluator.stats)}
    precision = evaluator.eval["precision"]  # (T, R, K, A, M): IoU, recall threshold, class, area range, maxDets

    def curve(t):
        return [None if v < 0 else float(v) for v in precision[t, :, 0, 0, -1]]

    max_det = evaluator.params.maxDets[-1]
    all_range = evaluator.params.areaRng[0]
    matched = {}
    for e in evaluator.evalImgs:
        if e is None or e["maxDet"] != max_det or list(e["aRng"]) != list(all_range):
            continue
        counted = np.asarray(e["gtIgnore"]) == 0
        matched[int(e["image_id"])] = int(((np.asarray(e["gtMatches"])[_IOU50] > 0) & counted).sum())
    return CocoScores(stats=stats, recall=[float(r) for r in evaluator.params.recThrs],
                      precision_50=curve(_IOU50), precision_75=curve(_IOU75), matched_50=matched)

