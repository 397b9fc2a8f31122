"""bench/sweep_postprocess.py's guided-filter candidate: flat guide = box mean; a blurred mask snaps to the guide's
edge; the stand-in for paste_masks matches it where no filtering happens."""
import sys
from pathlib import Path

import numpy as np
import torch

from planesegnet.ops.masks import paste_masks

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import sweep_postprocess  # noqa: E402


def test_flat_guide_gives_the_box_mean():
    rng = np.random.default_rng(0)
    p = rng.random((20, 30), dtype=np.float32)
    q = sweep_postprocess.guided_filter(np.full_like(p, 0.4), p, 2, 1e-2)
    # a = 0 on a flat guide, so q = mean(mean(p)): the box mean applied twice
    import cv2
    twice = cv2.boxFilter(cv2.boxFilter(p, -1, (5, 5), borderType=cv2.BORDER_REFLECT), -1, (5, 5),
                          borderType=cv2.BORDER_REFLECT)
    np.testing.assert_allclose(q, twice, atol=1e-5)


def test_blurred_mask_snaps_to_the_image_edge():
    guide = np.zeros((40, 60), np.float32)
    guide[:, 30:] = 1.0                             # the image's edge at column 30
    x = np.arange(60, dtype=np.float32)
    p = np.tile(1.0 / (1.0 + np.exp(-(x - 26.5) / 3.0)), (40, 1)).astype(np.float32)  # soft edge 3.5 px early
    assert (p > 0.5).sum(axis=1)[0] == 33
    q = sweep_postprocess.guided_filter(guide, p, 8, 1e-3)
    assert (q > 0.5).sum(axis=1)[0] == 30            # the refined mask ends where the image's edge is


def test_guided_paste_places_the_crop_like_paste_masks():
    logits = torch.full((1, 12, 16), -4.0)
    logits[0, 3:9, 4:12] = 4.0
    boxes = torch.tensor([[8.0, 4.0, 28.0, 20.0]])
    image = np.full((24, 32, 3), 90, np.uint8)        # flat: the filter only smooths, the ±4 logits keep their sign
    paste = sweep_postprocess.GuidedPaste(1, 1e-2)
    paste.image = image
    got = paste(logits, boxes, image_size=(24, 32), step=0.5)
    want = paste_masks(logits, boxes, image_size=(24, 32), step=0.5)
    assert want.sum() > 0
    assert int((got ^ want).sum()) <= int(0.05 * want.sum())
    assert not got[:, :, :8].any() and not got[:, :4].any()  # nothing outside the box


def test_only_guided_keeps_the_bundled_row_first():
    rows = list(sweep_postprocess.settings("guided"))
    assert rows[0] == {"nms": "greedy", "iou_threshold": 0.5}
    assert all("guided" in r for r in rows[1:]) and len(rows) == 7
    assert all(r in list(sweep_postprocess.settings()) for r in rows)
