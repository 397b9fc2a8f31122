"""PlaneDataset: reads any COCO plane file, validates it, skips with a count or raises, never swaps images."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from planesegnet.config import AugmentConfig
from planesegnet.data.coco import PlaneDataset, SkippedItem, TrainItem, write_plane_annotations
from planesegnet.data.collate import collate
from planesegnet.errors import InputError
from planesegnet.ops.letterbox import letterbox_image, to_input_tensor
from planesegnet.utils.io import write_image_atomic
from planesegnet.utils.rle import encode


def _rect(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


@pytest.fixture
def folder(tmp_path):
    """3 images of 40 × 30 with distinct constant colours; image 2 has no planes."""
    (tmp_path / "rgb").mkdir()
    images, masks = [], []
    for i, colour in enumerate([(200, 10, 10), (10, 200, 10), (10, 10, 200)]):
        write_image_atomic(tmp_path / f"rgb/{i}.png", np.full((30, 40, 3), colour, np.uint8))
        images.append({"id": 10 + i, "file_name": f"rgb/{i}.png", "width": 40, "height": 30})
        masks.append(np.stack([_rect(30, 40, 2, 20, 3, 30), _rect(30, 40, 22, 30, 0, 40)]) if i != 2
                     else np.zeros((0, 30, 40), bool))
    write_plane_annotations(tmp_path / "annotations.json", images, masks,
                            planes=[np.array([[0, 0, -1, 2.0], [0, -1, 0, 1.5]]), None, None])
    return tmp_path


def _edit(folder: Path, fn):
    path = folder / "annotations.json"
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_reads_images_masks_planes(folder):
    ds = PlaneDataset.from_path(folder, input_size=(30, 40))
    assert len(ds) == 3 and ds.report.skipped == {}
    raw = ds.load(0)
    assert raw.image.shape == (30, 40, 3) and raw.masks.shape == (2, 30, 40)
    assert raw.boxes.tolist() == [[3, 2, 30, 20], [0, 22, 40, 30]]
    assert raw.planes.tolist() == [[0, 0, -1, 2.0], [0, -1, 0, 1.5]]
    assert np.isnan(ds.load(1).planes).all() and len(ds.load(2)) == 0
    item = ds[0]
    assert isinstance(item, TrainItem) and item.image_id == 10 and item.image.shape == (3, 30, 40)
    assert item.masks.dtype == torch.bool and item.boxes.tolist() == raw.boxes.tolist()


def test_network_input_is_the_inference_letterbox(folder):
    ds = PlaneDataset.from_path(folder, input_size=(48, 48))  # 40 × 30 -> 48 × 36 at the top, padding below
    item = ds[1]
    rgb = np.full((30, 40, 3), (10, 200, 10), np.uint8)
    boxed, lb = letterbox_image(rgb, 48, 48)
    expected = to_input_tensor(boxed[None], [lb], ds.mean.tolist(), ds.std.tolist())[0]
    assert torch.allclose(item.image, expected, atol=1e-5)
    assert (item.image[:, 36:] == 0).all()
    # masks scaled by 1.2 alike: rows 2..20 -> 2.4..24 -> pixel rows 2..23 (centres inside)
    assert item.boxes[0].tolist() == [4, 2, 36, 24]


def test_each_index_returns_its_own_image(folder):
    ds = PlaneDataset.from_path(folder, input_size=(30, 40), augment=AugmentConfig(photometric=False,
                                                                                   motion_blur=0, gaussian_noise=0))
    for epoch in range(3):
        for i, colour in enumerate([(200, 10, 10), (10, 200, 10), (10, 10, 200)]):
            item = ds[(epoch, i)]
            assert item.image_id == 10 + i
            content = item.image.abs().sum(0) > 1e-3
            pixels = (item.image.permute(1, 2, 0)[content] * torch.tensor(ds.std) + torch.tensor(ds.mean))
            assert torch.allclose(pixels.median(0).values, torch.tensor(colour, dtype=torch.float32), atol=2)


@pytest.mark.parametrize("mode", ["skip", "raise"])
def test_bad_annotations_skip_with_count_or_raise(folder, mode):
    def damage(data):
        a = data["annotations"]
        a[0]["segmentation"] = encode(np.zeros((30, 40), bool))        # empty mask
        a[1]["bbox"] = [5, 5, 0.2, 10]                                   # degenerate box
        a.append(dict(a[2], id=99, segmentation=encode(np.ones((20, 20), bool))))  # mask of another size
        a.append(dict(a[2], id=100, segmentation={"counts": 5}))        # malformed
        a.append(dict(a[2], id=101, bbox=[float("nan"), 0, 3, 3]))      # non-finite box
        a.append(dict(a[2], id=102, iscrowd=1))                          # crowd: an ignore region, not a plane
    _edit(folder, damage)
    if mode == "raise":
        with pytest.raises(InputError, match=r"annotations\[0\].*rgb/0.png.*empty"):
            PlaneDataset.from_path(folder, on_error="raise")
        return
    ds = PlaneDataset.from_path(folder)
    assert ds.report.skipped == {"empty masks": 1, "degenerate boxes": 2, "malformed segmentations": 2}
    assert ds.report.annotations_kept == 2 and len(ds.load(0)) == 0 and len(ds.load(1)) == 2
    assert ds.report.ignore_regions == 1 and "1 ignore regions" in ds.report.summary()
    assert ds.load(0).ignore is None and (ds.load(1).ignore == _rect(30, 40, 2, 20, 3, 30)).all()
    assert "skipped" in ds.report.summary() and "empty" in ds.report.summary()


def test_polygon_segmentation(folder):
    def to_polygon(data):
        data["annotations"][0]["segmentation"] = [[3, 2, 30, 2, 30, 20, 3, 20]]
    _edit(folder, to_polygon)
    raw = PlaneDataset.from_path(folder).load(0)
    assert raw.boxes[0].tolist() == [3, 2, 30, 20] and raw.masks[0].sum() == 27 * 18


def test_missing_image_skipped_with_count_or_raises(folder):
    (folder / "rgb/1.png").unlink()
    ds = PlaneDataset.from_path(folder)
    assert len(ds) == 2 and [r.image_id for r in ds.records] == [10, 12]
    assert ds.report.skipped == {"missing images": 1, "annotations of missing images": 2}
    with pytest.raises(InputError, match="rgb/1.png: image file missing"):
        PlaneDataset.from_path(folder, on_error="raise")


def test_unreadable_image_is_skipped_not_replaced(folder):
    (folder / "rgb/1.png").write_bytes(b"not a png at all")
    ds = PlaneDataset.from_path(folder)
    item = ds[1]
    assert isinstance(item, SkippedItem) and item.image_id == 11 and "rgb/1.png" in item.message
    batch = collate([ds[0], item, ds[2]])
    assert len(batch) == 2 and batch.image_ids == [10, 12] and len(batch.skipped) == 1
    with pytest.raises(InputError, match="rgb/1.png: not a readable image"):
        PlaneDataset.from_path(folder, on_error="raise")[1]


def test_image_of_another_size_than_annotated(folder):
    write_image_atomic(folder / "rgb/0.png", np.zeros((31, 40, 3), np.uint8))
    with pytest.raises(InputError, match=r"rgb/0.png: image is 40x31 but .* says 40x30"):
        PlaneDataset.from_path(folder).load(0)
    assert isinstance(PlaneDataset.from_path(folder)[0], SkippedItem)


def test_malformed_files_always_raise(tmp_path, folder):
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        PlaneDataset(tmp_path / "x.json")
    (tmp_path / "y.json").write_text(json.dumps({"annotations": []}))
    with pytest.raises(InputError, match="no 'images' list"):
        PlaneDataset(tmp_path / "y.json")
    _edit(folder, lambda d: d["images"].append(dict(d["images"][0])))
    with pytest.raises(InputError, match="duplicate image id"):
        PlaneDataset.from_path(folder)
    with pytest.raises(InputError, match="no annotations.json"):
        PlaneDataset.from_path(tmp_path / "rgb")


def test_a_file_without_plane_annotations_raises(folder):
    def relabel(data):
        for a in data["annotations"]:
            a["category_id"] = 3
    _edit(folder, relabel)
    with pytest.raises(InputError, match="none of its 4 annotations has category_id 1 .* found category ids 3"):
        PlaneDataset.from_path(folder)


def test_depth_is_loaded_and_mapped_with_the_image(folder):
    (folder / "depth").mkdir()
    depth = np.full((30, 40), 1500, np.uint16)
    depth[:, 20:] = 3000
    for i in range(3):
        write_image_atomic(folder / f"depth/{i}.png", depth)
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 20, "cy": 15, "width": 40,
                                                        "height": 30, "depth_scale": 1000}))
    ds = PlaneDataset.from_path(folder, input_size=(30, 40), load_depth=True)
    item = ds[0]
    assert item.depth.shape == (30, 40)
    assert set(np.unique(item.depth.numpy()).tolist()) == {1.5, 3.0}


def test_crowd_annotations_become_one_ignore_mask_through_dataset_and_collate(folder):
    def add_crowds(data):
        a = data["annotations"]
        a.append({"id": 200, "image_id": 12, "category_id": 1, "iscrowd": 1,
                  "segmentation": encode(_rect(30, 40, 0, 10, 0, 10))})            # RLE
        a.append({"id": 201, "image_id": 12, "category_id": 1, "iscrowd": 1,
                  "segmentation": [[30, 20, 40, 20, 40, 30, 30, 30]]})              # polygon
        a.append({"id": 202, "image_id": 11, "category_id": 1, "iscrowd": 1,
                  "segmentation": encode(np.zeros((30, 40), bool))})                # empty: dropped, counted
    _edit(folder, add_crowds)
    ds = PlaneDataset.from_path(folder, input_size=(30, 40))
    assert ds.report.ignore_regions == 2 and ds.report.skipped == {"empty ignore regions": 1}
    raw = ds.load(2)
    assert len(raw) == 0 and raw.ignore.sum() == 100 + 100 and raw.ignore[:10, :10].all() and raw.ignore[20:, 30:].all()
    assert ds.load(1).ignore is None
    batch = collate([ds[0], ds[2]])  # input size = image size: the letterbox is the identity
    assert batch.targets[0].ignore is None
    assert torch.equal(batch.targets[1].ignore, torch.from_numpy(raw.ignore))
    moved = batch.targets[1].to("cpu")
    assert moved.ignore is not None and torch.equal(moved.ignore, batch.targets[1].ignore)
    assert batch.targets[0].to("cpu").ignore is None


def test_kinds_of_ignore_region_made_background_for_masks(folder):
    """mask_background: the named kinds stay in ``ignore`` and leave ``mask_ignore``, through augmentation too."""
    def add_crowds(data):
        a = data["annotations"]
        a.append({"id": 200, "image_id": 10, "category_id": 1, "iscrowd": 1, "ignore": "fragments",
                  "segmentation": encode(_rect(30, 40, 0, 2, 0, 40))})
        a.append({"id": 201, "image_id": 10, "category_id": 1, "iscrowd": 1, "ignore": "no_depth",
                  "segmentation": encode(_rect(30, 40, 20, 22, 0, 20))})
        a.append({"id": 202, "image_id": 11, "category_id": 1, "iscrowd": 1, "ignore": "fragments",
                  "segmentation": encode(_rect(30, 40, 0, 2, 0, 40))})
        a.append({"id": 203, "image_id": 12, "category_id": 1, "iscrowd": 1,
                  "segmentation": encode(_rect(30, 40, 0, 10, 0, 10))})  # no kind named
    _edit(folder, add_crowds)
    plain = PlaneDataset.from_path(folder, input_size=(30, 40))
    assert plain.report.ignore_kinds == {"fragments": 2, "no_depth": 1, "": 1}
    assert all(plain[i].mask_ignore is None for i in range(3))
    ds = PlaneDataset.from_path(folder, input_size=(30, 40), mask_background=["fragments"])
    raw = ds.load(0)
    assert np.array_equal(raw.ignore, _rect(30, 40, 0, 2, 0, 40) | _rect(30, 40, 20, 22, 0, 20))
    assert np.array_equal(raw.mask_ignore, _rect(30, 40, 20, 22, 0, 20))
    only = ds.load(1)  # its only region is a fragment: nothing ignored in the mask loss
    assert only.ignore.sum() == 80 and only.mask_ignore is not None and not only.mask_ignore.any()
    assert ds.load(2).mask_ignore is None  # no kind to make background: the mask loss uses ``ignore``
    batch = collate([ds[0], ds[2]])
    assert torch.equal(batch.targets[0].mask_ignore, torch.from_numpy(raw.mask_ignore))
    assert batch.targets[1].mask_ignore is None and batch.targets[0].to("cpu").mask_ignore is not None
    # augmented: both masks move with the image alike (the fragment strip stays outside mask_ignore)
    aug = PlaneDataset.from_path(folder, input_size=(30, 40), augment=AugmentConfig(), seed=3,
                                 mask_background=["fragments"])
    for epoch in range(4):
        item = aug[(epoch, 0)]
        assert item.mask_ignore.shape == item.ignore.shape
        assert not bool((item.mask_ignore & ~item.ignore).any())
