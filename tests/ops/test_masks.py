import numpy as np
import pytest
import torch
import torch.nn.functional as F

from planesegnet.ops import assemble_masks, crop_masks, decode_boxes, encode_boxes, paste_masks
from planesegnet.ops.letterbox import Letterbox, letterbox_image
from planesegnet.ops.masks import assemble_mask_logits, paste_masks_reference


def test_assembly_of_a_known_box_prototype_example():
    # two prototypes on a 4x4 grid: left half and top half. Coefficients pick them with +/- signs.
    p = torch.zeros(4, 4, 2)
    p[:, :2, 0] = 10.0   # prototype 0: left half
    p[:2, :, 1] = 10.0   # prototype 1: top half
    coef = torch.tensor([[1.0, 0.0], [1.0, 1.0], [1.0, -1.0]])
    m = assemble_masks(p, coef) > 0.5
    left = torch.zeros(4, 4, dtype=torch.bool); left[:, :2] = True
    top = torch.zeros(4, 4, dtype=torch.bool); top[:2] = True
    # P Cᵀ = 0 on pixels where no prototype fires: sigmoid(0) = 0.5 is not > 0.5
    assert torch.equal(m[0], left)
    assert torch.equal(m[1], left | top)
    assert torch.equal(m[2], left & ~top)  # 10 - 10 = 0 on the top-left quadrant
    # sigmoid values are exact
    assert assemble_masks(p, coef)[0, 0, 0].item() == pytest.approx(torch.sigmoid(torch.tensor(10.0)).item())
    # crop by a box in input pixels with stride 2: box [0, 0, 4, 4] -> proto [0, 0, 2, 2] (top-left 2x2 cell)
    cropped = assemble_masks(p, coef, torch.tensor([[0.0, 0, 4, 4]] * 3), stride=2.0) > 0.5
    assert cropped[1].sum() == 4 and cropped[1][:2, :2].all()


def test_crop_masks_pixel_centre_rule():
    masks = torch.ones(1, 4, 6)
    out = crop_masks(masks, torch.tensor([[1.0, 0.6, 3.4, 2.5]]))
    # columns whose centre x+0.5 in [1, 3.4): 1, 2 ; rows centre in [0.6, 2.5): 1
    expected = torch.zeros(1, 4, 6)
    expected[0, 1, 1:3] = 1
    assert torch.equal(out, expected)
    assert crop_masks(masks.bool(), torch.tensor([[0.0, 0, 6, 4]])).all()


def test_box_coding_round_trip():
    anchors = torch.tensor([[50.0, 40, 20, 30], [10.0, 10, 8, 8]])
    boxes = torch.tensor([[30.0, 20, 70, 65], [5.0, 7, 15, 12]])
    assert torch.allclose(decode_boxes(encode_boxes(boxes, anchors), anchors), boxes, atol=1e-4)
    assert torch.allclose(encode_boxes(torch.tensor([[40.0, 25, 60, 55]]), anchors[:1]), torch.zeros(1, 4), atol=1e-6)


@pytest.mark.numeric  # OpenCV's warpAffine vs a torch reference; rerun with kernels capped to AVX2
def test_paste_equals_bilinear_interpolation_then_crop():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(5, 12, 16, generator=g)
    boxes = torch.tensor([[0.0, 0, 64, 48], [10.3, 5.5, 40.2, 30.9], [60, 40, 64, 48], [20, 20, 20, 30], [-5, -5, 8, 9]])
    ref = F.interpolate(logits[None], scale_factor=4, mode="bilinear", align_corners=False)[0] > 0
    ref = crop_masks(ref, boxes)
    fast = paste_masks(logits, boxes, image_size=(48, 64), step=0.25)
    exact = paste_masks_reference(logits, boxes, image_size=(48, 64), step=0.25)
    assert torch.equal(exact, ref)
    assert torch.equal(fast, ref)
    assert fast[3].sum() == 0  # zero-width box


@pytest.mark.numeric  # OpenCV's warpAffine vs a torch reference; rerun with kernels capped to AVX2
def test_paste_non_integer_scale_agrees_with_reference():
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(3, 30, 40, generator=g) * 3
    boxes = torch.tensor([[0.0, 0, 500, 500], [100.0, 50, 400, 300], [10.0, 10, 90, 70]])
    step = (240 / 500) / 8  # e.g. a 500x500 image letterboxed into 320x240, stride 8
    a = paste_masks(logits, boxes, image_size=(500, 500), step=step)
    b = paste_masks_reference(logits, boxes, image_size=(500, 500), step=step)
    # OpenCV quantises sub-pixel positions to 1/32 of a prototype pixel: at most a thin boundary differs
    assert (a != b).float().mean() < 2e-3


def test_letterbox_maps_back_exactly():
    rgb = np.zeros((480, 640, 3), np.uint8)
    boxed, lb = letterbox_image(rgb, 240, 320)
    assert boxed.shape == (240, 320, 3) and (lb.resized_height, lb.resized_width) == (240, 320)
    tall = Letterbox.fit(1080, 1080, 240, 320)
    assert (tall.resized_height, tall.resized_width) == (240, 240)
    b = torch.tensor([[0.0, 0.0, 240.0, 120.0]])
    assert torch.allclose(tall.boxes_to_image(b), torch.tensor([[0.0, 0.0, 1080.0, 540.0]]))
    assert torch.allclose(tall.boxes_to_input(tall.boxes_to_image(b)), b)


def test_assemble_logits_layout():
    p = torch.arange(24.0).reshape(2, 3, 4)
    c = torch.eye(4)[:2]
    out = assemble_mask_logits(p, c)
    assert out.shape == (2, 2, 3) and out.is_contiguous()
    assert torch.equal(out[1], p[..., 1])
