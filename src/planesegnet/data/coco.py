"""COCO plane datasets for training: images + instance masks (+ optional plane parameters and depth), validated.

    ds = PlaneDataset.from_path("data/synth_train", input_size=(240, 320), augment=AugmentConfig(), seed=0)
    print(ds.report.summary())      # what was skipped and why
    item = ds[(epoch, index)]       # TrainItem at the network input; augmentation drawn from (seed, epoch, index)
    raw = ds.load(index)            # PlaneSample at the source resolution

Validation happens when the file is opened (cheap checks on every entry: the annotation file is read once, image
files are only stat-ed) and again when an image is decoded. Nothing is ever replaced by something else: a bad
annotation (malformed segmentation, mask of another size, empty mask, degenerate or non-finite box) is dropped, a
missing image is dropped with its annotations, and with ``on_error="skip"`` an image that fails to decode later
comes back as a ``SkippedItem`` naming the file, which the collate function leaves out of the batch (the batch is
smaller; the trainer counts and reports it). With ``on_error="raise"`` each of these is an ``InputError`` naming
the file and the problem. A malformed annotation *file* (not JSON, no images list, duplicate ids...) always raises.

Annotations with ``iscrowd: 1`` are *ignore regions*, not planes: their union is carried as one (H, W) ignore mask
through augmentation and collation, and the losses neither reward nor punish anything inside it
(``planesegnet.losses``: anchors mostly inside are neither positive nor negative, its pixels leave the mask and
semantic losses). Only their segmentation (and the kind that ``planeseg label`` writes under ``"ignore"``) is read
(no box is needed); an empty one is dropped and counted. ``mask_background`` names kinds that are background in
the mask loss (they stay ignored by matching and the semantic loss): each item then also carries ``mask_ignore``,
the union of the other kinds (``train.loss.mask_background``, docs/TRAINING.md).
"""
from __future__ import annotations

import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np
import torch
from pycocotools import mask as mask_utils

from ..config import AugmentConfig
from ..errors import InputError
from ..utils.checks import is_finite_number, is_int, parse_images
from ..utils.io import read_depth_png, read_json, read_rgb
from .augment import PlaneSample, augment_sample, letterbox_sample, tight_boxes

PLANE_CATEGORY_ID = 1
#: a box side below this many source pixels is degenerate
MIN_BOX_SIDE_PX = 1.0
ON_ERROR = ("skip", "raise")


@dataclass
class DataReport:
    """What opening a dataset kept and dropped. ``skipped`` counts reasons; ``examples`` keeps the first
    messages (file and problem) for the log."""
    source: str
    images: int = 0
    images_kept: int = 0
    annotations: int = 0
    annotations_kept: int = 0
    ignore_regions: int = 0  # iscrowd annotations kept as ignore regions
    ignore_kinds: Counter = field(default_factory=Counter)  # their "ignore" kinds ("" where the file names none)
    skipped: Counter = field(default_factory=Counter)
    examples: list = field(default_factory=list)

    def add(self, reason: str, message: str, *, limit: int = 5) -> None:
        self.skipped[reason] += 1
        if len(self.examples) < limit:
            self.examples.append(message)

    def summary(self) -> str:
        line = (f"{self.source}: {self.images_kept}/{self.images} images, "
                f"{self.annotations_kept}/{self.annotations} planes")
        if self.ignore_regions:
            line += f", {self.ignore_regions} ignore regions (iscrowd)"
        if self.skipped:
            line += "; skipped: " + ", ".join(f"{n} {reason}" for reason, n in sorted(self.skipped.items()))
            line += "".join(f"\n  e.g. {m}" for m in self.examples)
        return line


@dataclass(frozen=True)
class ImageRecord:
    """One usable image of the annotation file, with its usable annotations (file order kept)."""
    image_id: int
    file_name: str
    path: Path
    width: int
    height: int
    rle_slice: tuple  # (start, stop): this image's planes in the dataset's RLE store
    labels: np.ndarray  # (N,) int64
    planes: np.ndarray  # (N, 4) float32, NaN rows where the file has no `plane`
    depth_file: str = ""  # the image entry's `depth_file` (planeseg synth writes it), relative to images_dir
    ignore_slice: tuple = (0, 0)  # (start, stop): this image's ignore regions (iscrowd) in the RLE store
    ignore_kinds: tuple = ()  # the "ignore" kind of each of them ("" where the file names none)


@dataclass(frozen=True)
class TrainItem:
    """One network-input sample. image (3, H, W) float32 normalised (padding exactly 0); boxes (N, 4) float32
    xyxy input pixels; labels (N,) int64; masks (N, H, W) bool; planes (N, 4) float32; depth (H, W) or None;
    ignore (H, W) bool, the union of the image's ignore regions, or None where it has none; mask_ignore (H, W)
    bool, the ignore pixels of the mask loss where they differ from ``ignore`` (``mask_background``), else None."""
    image: torch.Tensor
    boxes: torch.Tensor
    labels: torch.Tensor
    masks: torch.Tensor
    planes: torch.Tensor
    depth: Optional[torch.Tensor]
    image_id: int
    file_name: str
    ignore: Optional[torch.Tensor] = None
    mask_ignore: Optional[torch.Tensor] = None


@dataclass(frozen=True)
class SkippedItem:
    """Returned in place of an item whose image could not be read (``on_error="skip"``)."""
    image_id: int
    file_name: str
    message: str


def resolve_annotations(path: Union[str, Path]) -> tuple[Path, Path]:
    """A dataset folder (with annotations.json) or an annotation file -> (annotation file, default image folder)."""
    p = Path(path)
    if p.is_dir():
        ann = p / "annotations.json"
        if not ann.is_file():
            raise InputError(f"{p}: no annotations.json in this folder (expected the output of planeseg synth or "
                             "planeseg label, or give the annotation file itself)")
        return ann, p
    if not p.exists():
        raise InputError(f"{p}: no such dataset folder or annotation file")
    return p, p.parent


def _parse_segmentation(seg, height: int, width: int):
    """COCO segmentation -> compressed RLE (bytes counts), or raise ValueError with the reason."""
    if isinstance(seg, dict):
        size, counts = seg.get("size"), seg.get("counts")
        if not (isinstance(size, (list, tuple)) and len(size) == 2 and all(is_int(v) for v in size)):
            raise ValueError("segmentation RLE has no valid 'size' [H, W]")
        if list(size) != [height, width]:
            raise ValueError(f"mask is {size[1]}x{size[0]} but the image is {width}x{height}")
        if isinstance(counts, list):
            return mask_utils.frPyObjects({"size": list(size), "counts": counts}, height, width)
        if isinstance(counts, str):
            counts = counts.encode("ascii")
        if not isinstance(counts, bytes):
            raise ValueError("segmentation RLE 'counts' must be a string or a list")
        return {"size": [height, width], "counts": counts}
    if isinstance(seg, list) and seg and all(isinstance(p, list) and len(p) >= 6 and len(p) % 2 == 0
                                             and all(is_finite_number(v) for v in p) for p in seg):
        return mask_utils.merge(mask_utils.frPyObjects(seg, height, width))
    raise ValueError("segmentation is neither a COCO RLE nor a list of polygons")


class PlaneDataset(torch.utils.data.Dataset):
    """A COCO plane annotation file and its images, as network-input training samples.

    Args:
        annotations: the COCO JSON file (DESIGN.md format; any COCO instance file whose category 1 is "plane").
        images_dir: folder that ``file_name`` is relative to (default: the annotation file's folder).
        input_size: (H, W) of the network input.
        augment: an AugmentConfig for training, or None for the plain letterbox of inference.
        mean, std: RGB normalisation of the network (``cfg.model.input``).
        seed: with the key (epoch, index) it seeds each sample's augmentation.
        on_error: "skip" (drop and count) or "raise" (InputError) for bad images and annotations.
        min_instance_area_px: planes smaller than this at the network input are not targets.
        depth_dir, depth_scale: also load depth (metres = raw / depth_scale): the image entry's ``depth_file``
            (relative to images_dir) where there is one, else ``depth_dir/<stem>.png``.
        check_files: stat every image file when opening (a missing file is then found before training starts).
        mask_background: kinds of ignore region (their ``"ignore"`` key, e.g. "fragments") whose pixels are
            background in the mask loss; they stay ignore regions for anchor matching and the semantic loss.
    """

    def __init__(self, annotations: Union[str, Path], *, images_dir: Union[str, Path, None] = None,
                 input_size: tuple[int, int] = (550, 550), augment: Optional[AugmentConfig] = None,
                 mean: Sequence[float] = (123.675, 116.28, 103.53), std: Sequence[float] = (58.395, 57.12, 57.375),
                 seed: int = 0, on_error: str = "skip", min_instance_area_px: int = 16,
                 depth_dir: Union[str, Path, None] = None, depth_scale: float = 1000.0, check_files: bool = True,
                 mask_background: Sequence[str] = ()):
        if on_error not in ON_ERROR:
            raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
        self.annotations_path = Path(annotations)
        self.images_dir = Path(images_dir) if images_dir else self.annotations_path.parent
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.augment = augment
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        self.fill = tuple(int(round(v)) for v in mean)
        self.seed = int(seed)
        self.on_error = on_error
        self.min_instance_area_px = int(min_instance_area_px)
        self.depth_dir = Path(depth_dir) if depth_dir else None
        self.depth_scale = float(depth_scale)
        self.mask_background = frozenset(str(k) for k in mask_background)
        self.report = DataReport(source=str(self.annotations_path))
        self.records: list[ImageRecord] = self._parse(read_json(self.annotations_path), check_files)

    @classmethod
    def from_path(cls, path: Union[str, Path], *, images_dir: Union[str, Path, None] = None,
                  load_depth: bool = False, **kwargs) -> "PlaneDataset":
        """A dataset folder (``annotations.json``, images relative to it; with ``load_depth`` its ``depth/`` and
        ``intrinsics.json`` depth_scale) or an annotation file."""
        ann, folder = resolve_annotations(path)
        if load_depth and "depth_dir" not in kwargs:
            kwargs["depth_dir"] = folder / "depth"
            intrinsics = folder / "intrinsics.json"
            if intrinsics.is_file() and "depth_scale" not in kwargs:
                kwargs["depth_scale"] = float(read_json(intrinsics).get("depth_scale", 1000.0))
        return cls(ann, images_dir=images_dir or folder, **kwargs)

    # ------------------------------------------------------------------ parsing and validation
    def _bad(self, reason: str, message: str) -> None:
        if self.on_error == "raise":
            raise InputError(message)
        self.report.add(reason, message)

    def _parse(self, data, check_files: bool) -> list[ImageRecord]:
        src = str(self.annotations_path)
        parse_images(data, source=src)  # a COCO dict; unique integer ids; positive integer sizes
        annotations = data.get("annotations", [])
        if not isinstance(annotations, list):
            raise InputError(f"{src}: 'annotations' must be a list")
        images = {}
        for k, img in enumerate(data["images"]):
            if not isinstance(img.get("file_name"), str) or not img["file_name"]:
                raise InputError(f"{src}: images[{k}] (id {img['id']}) has no file_name")
            images[img["id"]] = img
        self.report.images = len(images)
        self.report.annotations = len(annotations)
        per_image: dict[int, list] = {i: [] for i in images}
        ignore_per_image: dict[int, list] = {i: [] for i in images}
        for k, ann in enumerate(annotations):
            where = f"{src}: annotations[{k}]"
            if not isinstance(ann, dict) or ann.get("image_id") not in images:
                self._bad("annotations of unknown images",
                          f"{where}: image_id {ann.get('image_id') if isinstance(ann, dict) else None!r} "
                          "is not in 'images'")
                continue
            img = images[ann["image_id"]]
            where += f" (image {img['id']}, {img['file_name']})"
            if ann.get("category_id", PLANE_CATEGORY_ID) != PLANE_CATEGORY_ID:
                self.report.skipped["annotations of other categories"] += 1
                continue
            try:
                rle = _parse_segmentation(ann.get("segmentation"), img["height"], img["width"])
            except (ValueError, TypeError, UnicodeEncodeError) as e:
                self._bad("malformed segmentations", f"{where}: {e}")
                continue
            try:
                area = float(mask_utils.area(rle))
                mask_box = [float(v) for v in mask_utils.toBbox(rle)]
            except Exception as e:  # pycocotools raises bare exceptions on corrupt counts
                self._bad("malformed segmentations", f"{where}: unreadable RLE counts ({e})")
                continue
            if ann.get("iscrowd", 0):
                if area > 0:
                    kind = ann.get("ignore")
                    ignore_per_image[img["id"]].append((rle, kind if isinstance(kind, str) else ""))
                else:
                    self.report.skipped["empty ignore regions"] += 1
                continue
            if area <= 0:
                self._bad("empty masks", f"{where}: the mask is empty")
                continue
            bbox = ann.get("bbox", mask_box)
            if not (isinstance(bbox, (list, tuple)) and len(bbox) == 4 and all(is_finite_number(v) for v in bbox)):
                self._bad("degenerate boxes", f"{where}: bbox {bbox!r} is not 4 finite numbers [x, y, w, h]")
                continue
            x, y, bw, bh = (float(v) for v in bbox)
            visible_w = min(x + bw, img["width"]) - max(x, 0.0)
            visible_h = min(y + bh, img["height"]) - max(y, 0.0)
            if bw < MIN_BOX_SIDE_PX or bh < MIN_BOX_SIDE_PX or visible_w < MIN_BOX_SIDE_PX or \
                    visible_h < MIN_BOX_SIDE_PX:
                self._bad("degenerate boxes", f"{where}: degenerate bbox {list(bbox)} (a side under "
                          f"{MIN_BOX_SIDE_PX:g} px inside the {img['width']}x{img['height']} image)")
                continue
            plane = ann.get("plane")
            if plane is not None and not (isinstance(plane, (list, tuple)) and len(plane) == 4
                                          and all(is_finite_number(v) for v in plane)):
                self._bad("malformed plane parameters", f"{where}: plane {plane!r} is not [nx, ny, nz, d]")
                continue
            per_image[img["id"]].append((rle, plane))
        records, counts = [], []
        for image_id, img in images.items():
            path = self.images_dir / img["file_name"]
            anns = per_image[image_id]
            ignores = ignore_per_image[image_id]
            if check_files and not path.is_file():
                self._bad("missing images", f"{path}: image file missing (image id {image_id} of {src})")
                if anns or ignores:
                    self.report.skipped["annotations of missing images"] += len(anns) + len(ignores)
                continue
            planes = np.array([p if p is not None else [np.nan] * 4 for _, p in anns], np.float32).reshape(-1, 4)
            depth_file = img.get("depth_file") if isinstance(img.get("depth_file"), str) else ""
            start = len(counts)
            counts.extend(r["counts"] for r, _ in anns)
            counts.extend(r["counts"] for r, _ in ignores)
            records.append(ImageRecord(image_id=int(image_id), file_name=img["file_name"], path=path,
                                       width=int(img["width"]), height=int(img["height"]),
                                       rle_slice=(start, start + len(anns)), labels=np.ones(len(anns), np.int64),
                                       planes=planes, depth_file=depth_file,
                                       ignore_slice=(start + len(anns), len(counts)),
                                       ignore_kinds=tuple(k for _, k in ignores)))
            self.report.annotations_kept += len(anns)
            self.report.ignore_regions += len(ignores)
            self.report.ignore_kinds.update(k for _, k in ignores)
        self.report.images_kept = len(records)
        if not records:
            raise InputError(f"{src}: no usable image ({self.report.summary()})")
        others = self.report.skipped.get("annotations of other categories", 0)
        if others and others == self.report.annotations:
            # training on this would silently learn "no planes anywhere"
            found = sorted({str(a.get("category_id")) for a in annotations if isinstance(a, dict)})
            raise InputError(f"{src}: none of its {others} annotations has category_id {PLANE_CATEGORY_ID} (plane); "
                             f"found category ids {', '.join(found[:5])}")
        # every RLE string in one byte array: compact, cheap to send to worker processes, and copy-on-write
        # friendly (a million small bytes objects would be refcount-touched, i.e. copied, by every worker)
        lengths = np.fromiter((len(c) for c in counts), dtype=np.int64, count=len(counts))
        self._rle_offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self._rle_bytes = np.frombuffer(b"".join(counts), dtype=np.uint8) if counts else np.zeros(0, np.uint8)
        return records

    def rles(self, index: int, *, ignore: bool = False) -> list[dict]:
        """The compressed RLEs (pycocotools dicts) of image ``index``'s planes (``ignore``: its ignore regions),
        in file order."""
        rec = self.records[index]
        start, stop = rec.ignore_slice if ignore else rec.rle_slice
        off = self._rle_offsets
        return [{"size": [rec.height, rec.width], "counts": self._rle_bytes[off[k]:off[k + 1]].tobytes()}
                for k in range(start, stop)]

    # ------------------------------------------------------------------ loading
    def __len__(self) -> int:
        return len(self.records)

    def load(self, index: int) -> PlaneSample:
        """The source image and its planes, checked: raises InputError naming the file when it cannot be read or
        has another size than the annotation file says."""
        rec = self.records[index]
        image = read_rgb(rec.path)
        if image.shape[:2] != (rec.height, rec.width):
            raise InputError(f"{rec.path}: image is {image.shape[1]}x{image.shape[0]} but "
                             f"{self.annotations_path} says {rec.width}x{rec.height} (image id {rec.image_id})")
        rles = self.rles(index)
        if rles:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # pycocotools vs numpy 2, harmless
                masks = mask_utils.decode(rles)  # (H, W, N) Fortran order
            masks = np.ascontiguousarray(masks.transpose(2, 0, 1)).astype(bool)
        else:
            masks = np.zeros((0, rec.height, rec.width), bool)
        ignore_rles = self.rles(index, ignore=True)
        ignore = mask_ignore = None
        if ignore_rles:
            ignore = _union(ignore_rles)
            if self.mask_background.intersection(rec.ignore_kinds):
                kept = [r for r, kind in zip(ignore_rles, rec.ignore_kinds) if kind not in self.mask_background]
                mask_ignore = _union(kept) if kept else np.zeros_like(ignore)
        depth = None
        if self.depth_dir is not None:
            depth_path = (self.images_dir / rec.depth_file if rec.depth_file
                          else self.depth_dir / (Path(rec.file_name).stem + ".png"))
            depth = read_depth_png(depth_path, self.depth_scale)
            if depth.shape != (rec.height, rec.width):
                raise InputError(f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but the image is "
                                 f"{rec.width}x{rec.height}")
        return PlaneSample(image=image, masks=masks, boxes=tight_boxes(masks), labels=rec.labels.copy(),
                           planes=rec.planes.copy(), depth=depth, image_id=rec.image_id, file_name=rec.file_name,
                           ignore=ignore, mask_ignore=mask_ignore)

    def rng_for(self, epoch: int, index: int, draw: Optional[int] = None) -> np.random.Generator:
        """The augmentation randomness of one sample: a pure function of (seed, epoch, index), and of ``draw``
        where one epoch may draw the same image more than once (a mixture, ``data.mixture``)."""
        key = [self.seed, int(epoch), int(index)] + ([] if draw is None else [int(draw)])
        return np.random.default_rng(key)

    def __getitem__(self, key) -> Union[TrainItem, SkippedItem]:
        """key: an index, (epoch, index) (what ``planesegnet.engine.sampler`` yields) or (epoch, index, draw)."""
        if not isinstance(key, tuple):
            key = (0, key)
        epoch, index = key[:2]
        draw = key[2] if len(key) > 2 else None
        try:
            sample = self.load(index)
        except InputError as e:
            if self.on_error == "raise":
                raise
            rec = self.records[index]
            return SkippedItem(rec.image_id, rec.file_name, str(e))
        if self.augment is not None:
            sample = augment_sample(sample, self.rng_for(epoch, index, draw), cfg=self.augment,
                                    input_size=self.input_size, fill=self.fill,
                                    min_instance_area_px=self.min_instance_area_px)
        else:
            sample = letterbox_sample(sample, input_size=self.input_size,
                                      min_instance_area_px=self.min_instance_area_px)
        return self.to_item(sample)

    def to_item(self, sample: PlaneSample) -> TrainItem:
        """PlaneSample at the network input -> TrainItem (normalised image, padding exactly 0, as inference)."""
        image = (sample.image.astype(np.float32) - self.mean) / self.std  # (H, W, 3)
        x1, y1, x2, y2 = sample.content
        out = np.zeros_like(image)
        out[y1:y2, x1:x2] = image[y1:y2, x1:x2]
        return TrainItem(image=torch.from_numpy(out.transpose(2, 0, 1).copy()),  # (H, W, 3) -> (3, H, W)
                         boxes=torch.from_numpy(sample.boxes.astype(np.float32)),
                         labels=torch.from_numpy(sample.labels.astype(np.int64)),
                         masks=torch.from_numpy(np.ascontiguousarray(sample.masks)),
                         planes=torch.from_numpy(sample.planes.astype(np.float32)),
                         depth=None if sample.depth is None else torch.from_numpy(sample.depth),
                         image_id=sample.image_id, file_name=sample.file_name,
                         ignore=_tensor_or_none(sample.ignore), mask_ignore=_tensor_or_none(sample.mask_ignore))


def _union(rles: list[dict]) -> np.ndarray:
    """(H, W) bool union of compressed RLEs."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pycocotools vs numpy 2, harmless
        return mask_utils.decode(mask_utils.merge(rles, intersect=False)).astype(bool)


def _tensor_or_none(array: Optional[np.ndarray]) -> Optional[torch.Tensor]:
    return None if array is None else torch.from_numpy(np.ascontiguousarray(array))


def write_plane_annotations(path: Union[str, Path], images: Sequence[dict], masks: Sequence[np.ndarray], *,
                            planes: Optional[Sequence[Optional[np.ndarray]]] = None) -> Path:
    """Write a COCO plane file (DESIGN.md format) atomically. images: [{"id", "file_name", "width", "height"}];
    masks[i]: (N_i, H, W) bool for images[i]; planes[i]: (N_i, 4) or None. Annotations keep the mask order."""
    from ..utils.io import write_json_atomic
    from ..utils.rle import encode

    anns = []
    for i, img in enumerate(images):
        for k, m in enumerate(masks[i]):
            ys, xs = np.nonzero(m)
            box = [0.0, 0.0, 0.0, 0.0] if len(xs) == 0 else [
                float(xs.min()), float(ys.min()), float(xs.max() + 1 - xs.min()), float(ys.max() + 1 - ys.min())]
            ann = {"id": len(anns) + 1, "image_id": img["id"], "category_id": PLANE_CATEGORY_ID,
                   "segmentation": encode(m), "bbox": box, "area": int(m.sum()), "iscrowd": 0}
            if planes is not None and planes[i] is not None:
                ann["plane"] = [float(v) for v in planes[i][k]]
            anns.append(ann)
    data = {"images": list(images), "annotations": anns, "categories": [{"id": PLANE_CATEGORY_ID, "name": "plane"}]}
    write_json_atomic(path, data)
    return Path(path)


__all__ = ["PlaneDataset", "DataReport", "ImageRecord", "TrainItem", "SkippedItem", "resolve_annotations",
           "write_plane_annotations", "PLANE_CATEGORY_ID"]
