"""Augmentation keeps image, masks, boxes, depth and plane normals consistent."""
import numpy as np
import pytest

from planesegnet.config import AugmentConfig
from planesegnet.data.augment import (PlaneSample, augment_sample, gaussian_noise, letterbox_sample, motion_blur,
                                      motion_blur_kernel, photometric_distort, sample_geometry, tight_boxes)
from planesegnet.ops.letterbox import letterbox_image

COLOURS = [(230, 30, 30), (30, 230, 30), (30, 30, 230), (230, 230, 30)]
GEOMETRY_ONLY = AugmentConfig(photometric=False, motion_blur=0.0, gaussian_noise=0.0)


def scene(h=120, w=160):
    """Four disjoint rectangles of distinct colours on grey; depth = 1 + plane index."""
    image = np.full((h, w, 3), 128, np.uint8)
    boxes = [(10, 8, 70, 50), (90, 10, 150, 60), (5, 70, 60, 115), (100, 75, 155, 110)]  # x1, y1, x2, y2
    masks = np.zeros((4, h, w), bool)
    depth = np.full((h, w), 9.0, np.float32)
    for k, ((x1, y1, x2, y2), c) in enumerate(zip(boxes, COLOURS)):
        masks[k, y1:y2, x1:x2] = True
        image[y1:y2, x1:x2] = c
        depth[y1:y2, x1:x2] = 1.0 + k
    planes = np.array([[0.6, 0.0, -0.8, 1.0]] * 4, np.float32)
    return PlaneSample(image=image, masks=masks, boxes=tight_boxes(masks), labels=np.ones(4, np.int64),
                       planes=planes, depth=depth)


def test_tight_boxes():
    m = np.zeros((2, 5, 6), bool)
    m[0, 1:3, 2:5] = True
    assert tight_boxes(m).tolist() == [[2, 1, 5, 3], [0, 0, 0, 0]]


@pytest.mark.parametrize("seed", range(40))
def test_masks_boxes_and_image_stay_consistent(seed):
    src = scene()
    input_size = (96, 128)
    out = augment_sample(src, np.random.default_rng(seed), cfg=GEOMETRY_ONLY, input_size=input_size,
                         min_instance_area_px=16)
    assert out.image.shape == (*input_size, 3) and out.masks.shape[1:] == input_size
    assert len(out.boxes) == len(out.masks) == len(out.labels) == len(out.planes)
    # boxes are the tight boxes of the augmented masks (within 1 px)
    assert np.abs(out.boxes - tight_boxes(out.masks)).max(initial=0) <= 1
    # the geometry the augmentation drew (it draws first, from the same generator)
    geometry = sample_geometry(np.random.default_rng(seed), height=120, width=160, boxes=src.boxes.astype(float),
                               input_size=input_size, cfg=GEOMETRY_ONLY)
    for k in range(len(out)):
        # image and masks are aligned: the pixels under each mask (away from its edge) have one plane's colour
        m = out.masks[k]
        inner = m.copy()
        inner[1:-1, 1:-1] &= m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
        if inner.sum() < 4:
            continue
        colour = np.median(out.image[inner], axis=0)
        idx = int(np.argmin([np.abs(colour - c).sum() for c in COLOURS]))
        assert np.abs(colour - COLOURS[idx]).max() <= 3
        # a plane entirely inside the output keeps the mapped box of its source rectangle (within 1 px)
        x1, y1, x2, y2 = src.boxes[idx]
        xs = sorted([geometry.sx * x1 + geometry.tx, geometry.sx * x2 + geometry.tx])
        ys = sorted([geometry.sy * y1 + geometry.ty, geometry.sy * y2 + geometry.ty])
        if xs[0] >= 0 and ys[0] >= 0 and xs[1] <= input_size[1] and ys[1] <= input_size[0]:
            assert np.abs(out.boxes[k] - [xs[0], ys[0], xs[1], ys[1]]).max() <= 1
        # depth moves with the image (nearest: no mixed values) and the normal flips with a mirror
        assert np.median(out.depth[inner]) == 1.0 + idx
        assert out.planes[k, 0] == pytest.approx(-0.6 if geometry.mirrored else 0.6)
    assert set(np.unique(out.depth)).issubset({0.0, 9.0, 1.0, 2.0, 3.0, 4.0})


def test_mirror_only_flips_left_right():
    src = scene()
    cfg = AugmentConfig(photometric=False, expand=False, random_crop=False, motion_blur=0.0, gaussian_noise=0.0)
    results = [augment_sample(src, np.random.default_rng(s), cfg=cfg, input_size=(120, 160)) for s in range(8)]
    flipped = [r for r in results if r.planes[0, 0] < 0]
    kept = [r for r in results if r.planes[0, 0] > 0]
    assert flipped and kept
    assert np.array_equal(kept[0].masks, src.masks) and np.array_equal(kept[0].image, src.image)
    assert np.array_equal(flipped[0].masks, src.masks[:, :, ::-1])
    assert np.array_equal(flipped[0].image, src.image[:, ::-1])
    assert flipped[0].boxes[0].tolist() == [160 - 70, 8, 160 - 10, 50]


def test_letterbox_sample_is_the_inference_letterbox():
    src = scene()
    out = letterbox_sample(src, input_size=(96, 96))  # scale 0.6: 160 × 120 -> 96 × 72
    expected, _ = letterbox_image(src.image, 96, 96)
    assert np.array_equal(out.image, expected)
    assert out.content == (0, 0, 96, 72)
    assert out.boxes[0].tolist() == [6, 5, 42, 30]  # (10, 8, 70, 50) · 0.6, rounded to pixel centres
    assert not out.masks[:, 72:].any()


def test_small_planes_are_dropped():
    src = scene()
    # scale 0.1: the rectangles become 24, 30, 29 and 23 pixels
    out = letterbox_sample(src, input_size=(12, 16), min_instance_area_px=25)
    assert out.masks.sum(axis=(1, 2)).tolist() == [30, 29] and out.boxes.shape == (2, 4)
    assert len(letterbox_sample(src, input_size=(12, 16), min_instance_area_px=31)) == 0


def test_augmentation_is_a_function_of_the_generator():
    src = scene()
    cfg = AugmentConfig(motion_blur=0.5, gaussian_noise=0.5)
    a = augment_sample(src, np.random.default_rng(3), cfg=cfg, input_size=(96, 128))
    b = augment_sample(src, np.random.default_rng(3), cfg=cfg, input_size=(96, 128))
    c = augment_sample(src, np.random.default_rng(4), cfg=cfg, input_size=(96, 128))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.masks, b.masks)
    assert not np.array_equal(a.image, c.image)


def test_photometric_distortion_range_and_effect():
    img = scene().image
    outs = [photometric_distort(img, np.random.default_rng(s)) for s in range(10)]
    assert all(o.dtype == np.float32 and o.min() >= 0 and o.max() <= 255 for o in outs)
    assert sum(not np.allclose(o, img) for o in outs) >= 5


def test_motion_blur_kernel_and_blur():
    k = motion_blur_kernel(5, 0.0)
    assert k.shape == (5, 5) and k.sum() == pytest.approx(1.0)
    assert k[2].sum() == pytest.approx(1.0)  # horizontal streak: all weight on the centre row
    assert (k[2] > 0).sum() == 5
    diagonal = motion_blur_kernel(7, np.pi / 4)
    # a 45° streak of 7 px spans about 5 diagonal pixels
    assert diagonal.sum() == pytest.approx(1.0) and (np.diag(diagonal) > 0).sum() == 5
    assert diagonal[0, 6] == 0 and diagonal[6, 0] == 0
    flat = np.full((20, 20, 3), 77.0, np.float32)
    assert np.allclose(motion_blur(flat, np.random.default_rng(0), max_length_px=9), 77.0, atol=1e-3)
    edge = np.zeros((20, 20, 3), np.float32)
    edge[:, 10:] = 255
    assert 0 < motion_blur(edge, np.random.default_rng(0), max_length_px=9)[10, 10, 0] < 255


def test_gaussian_noise_level():
    flat = np.full((200, 200, 3), 128.0, np.float32)
    stds = [float((gaussian_noise(flat, np.random.default_rng(s), max_std=8.0) - 128).std()) for s in range(10)]
    assert max(stds) <= 8.2 and max(stds) > 1.0


@pytest.mark.parametrize("seed", range(20))
def test_ignore_mask_is_transformed_as_the_plane_masks(seed):
    # an ignore region equal to plane 2's mask must come out equal to plane 2's warped mask, whatever the
    # expand / crop / mirror drawn (both go through the same warp)
    from dataclasses import replace

    src = scene()
    src = replace(src, ignore=src.masks[2].copy())
    out = augment_sample(src, np.random.default_rng(seed), cfg=GEOMETRY_ONLY, input_size=(96, 128),
                         min_instance_area_px=1)
    plain = augment_sample(replace(src, ignore=None), np.random.default_rng(seed), cfg=GEOMETRY_ONLY,
                           input_size=(96, 128), min_instance_area_px=1)
    assert plain.ignore is None and np.array_equal(plain.masks, out.masks)  # the ignore mask draws no randomness
    assert out.ignore.shape == (96, 128) and out.ignore.dtype == bool
    # plane 2 is the only blue one: find it among the kept planes by its colour at the warped mask
    blue = [k for k in range(len(out)) if out.masks[k].any() and
            np.abs(out.image[out.masks[k]].astype(int).mean(0) - COLOURS[2]).max() < 30]
    if blue:
        assert np.array_equal(out.ignore, out.masks[blue[0]])
    else:  # cropped away (no pixel left): then so is the ignore region
        assert not out.ignore.any()
    lb = letterbox_sample(src, input_size=(96, 128))
    assert np.array_equal(lb.ignore, lb.masks[2])
