"""The fast paths of pre- and post-processing give the same bits as the plain formulas they replaced: normalisation
by look-up table (vs float arithmetic in torch), box IoU one coordinate at a time (vs broadcasting xy pairs),
greedy NMS with its loop in numpy (vs torch). Each compares IEEE-exact elementwise arithmetic done in the same
order, so equality is exact on any CPU (no tolerance)."""
import numpy as np
import torch

from planesegnet.ops.boxes import box_area, box_iou
from planesegnet.ops.letterbox import letterbox_image, letterbox_resize, to_input_tensor
from planesegnet.ops.nms import nms

MEAN, STD = [123.675, 116.28, 103.53], [58.395, 57.12, 57.375]


def reference_input(images, lbs, mean, std):
    """The former to_input_tensor: torch float arithmetic on the whole padded image, then the padding zeroed."""
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
    x = (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)
    for i, lb in enumerate(lbs):
        x[i, :, lb.resized_height:, :] = 0
        x[i, :, :, lb.resized_width:] = 0
    return x


def test_lut_normalisation_is_bit_exact_in_both_layouts_with_padding():
    rng = np.random.default_rng(0)
    shapes = [(30, 50), (50, 30), (48, 64)]  # padded right, padded below, exact fit of a 48x64 input
    boxed, lbs = zip(*(letterbox_image(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), 48, 64) for h, w in shapes))
    images = np.stack(boxed)
    images[:, -1, -1] = 255  # padding pixels that are not black must still become exactly 0
    ref = reference_input(images, lbs, MEAN, STD)
    fast = to_input_tensor(images, lbs, MEAN, STD)
    dense = to_input_tensor(images, lbs, MEAN, STD, channels_last=False)
    assert fast.is_contiguous(memory_format=torch.channels_last) and dense.is_contiguous()
    assert torch.equal(fast, ref) and torch.equal(dense, ref)
    assert lbs[0].resized_height < 48 and lbs[1].resized_width < 64  # both kinds of padding were exercised


def test_letterbox_resize_is_the_unpadded_part_of_letterbox_image():
    rgb = np.random.default_rng(1).integers(0, 256, (37, 91, 3), dtype=np.uint8)
    resized, lb = letterbox_resize(rgb, 48, 64)
    boxed, lb2 = letterbox_image(rgb, 48, 64)
    assert lb == lb2 and resized.shape == (lb.resized_height, lb.resized_width, 3)
    assert np.array_equal(boxed[:lb.resized_height, :lb.resized_width], resized)
    assert not boxed[lb.resized_height:].any()


def reference_iou(a, b):
    """The former box_iou: xy pairs broadcast against each other."""
    lt = torch.maximum(a[..., :, None, :2], b[..., None, :, :2])
    rb = torch.minimum(a[..., :, None, 2:], b[..., None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    union = box_area(a)[..., :, None] + box_area(b)[..., None, :] - inter
    return inter / union.clamp(min=1e-9)


def random_boxes(n, g, *batch):
    xy = torch.rand(*batch, n, 2, generator=g) * 200
    wh = torch.rand(*batch, n, 2, generator=g) * 80
    wh[..., :3, :] = 0  # degenerate boxes (zero area) included
    return torch.cat([xy, xy + wh], -1)


def test_box_iou_equals_the_broadcast_formula_bit_for_bit():
    g = torch.Generator().manual_seed(0)
    a, b = random_boxes(57, g), random_boxes(23, g)
    assert torch.equal(box_iou(a, b), reference_iou(a, b))
    ba, bb = random_boxes(40, g, 3), random_boxes(9, g, 3)
    assert torch.equal(box_iou(ba, bb), reference_iou(ba, bb))
    assert box_iou(a[:0], b).shape == (0, 23) and box_iou(ba[:, :0], bb).shape == (3, 0, 9)


def reference_greedy(boxes, scores, iou_threshold):
    order = torch.argsort(scores, descending=True, stable=True)
    over = reference_iou(boxes[order], boxes[order]) > iou_threshold
    suppressed = torch.zeros(len(order), dtype=torch.bool)
    keep = []
    for i in range(len(order)):
        if not suppressed[i]:
            keep.append(i)
            suppressed |= over[i]
    return order[keep]


def test_greedy_nms_equals_the_torch_loop():
    g = torch.Generator().manual_seed(2)
    for n in (0, 1, 30, 200):
        boxes, scores = random_boxes(n, g) * 0.5, torch.rand(n, generator=g)
        for thr in (0.3, 0.5, 0.7):
            assert torch.equal(nms(boxes, scores, iou_threshold=thr), reference_greedy(boxes, scores, thr))


def test_detect_scores_only_the_rows_that_can_pass_with_the_same_bits():
    """detect() computes the softmax only on anchors whose logit difference can clear conf_threshold: the
    candidates and their scores must be exactly those of the softmax over every anchor, including anchors whose
    logit difference sits within 1e-6 of the cut (softmax is computed row by row, so a subset of rows gives the
    same bits)."""
    import math

    from planesegnet.ops.postprocess import _possible_candidates, detect

    g = torch.Generator().manual_seed(3)
    t = 0.05
    logits = torch.randn(3000, 2, generator=g) * 3
    cut = math.log(t / (1 - t))
    logits[:200, 1] = logits[:200, 0] + cut + (torch.rand(200, generator=g) - 0.5) * 2e-6
    rows = _possible_candidates(logits, t)
    full = torch.softmax(logits, dim=-1)[:, 1]
    expected = torch.nonzero(full > t).squeeze(1)
    sub = torch.softmax(logits[rows], dim=-1)[:, 1]
    got = rows[torch.nonzero(sub > t).squeeze(1)]
    assert torch.equal(got, expected) and torch.equal(full[expected], sub[torch.nonzero(sub > t).squeeze(1)])
    assert 0 < len(expected) < len(rows) < len(logits)  # the filter skipped rows, and it was not trivial
    # detect end to end: the kept scores are the full softmax's values of those anchors
    anchors = torch.cat([torch.rand(3000, 2, generator=g) * 100, torch.full((3000, 2), 20.0)], 1)
    det = detect(torch.zeros(3000, 4), logits, torch.randn(3000, 8, generator=g), anchors, nms="fast", top_k=200)
    assert len(det) > 0 and all(bool((full == s).any()) for s in det.scores)
    # several classes: every anchor is scored
    assert torch.equal(_possible_candidates(torch.zeros(5, 3), t), torch.arange(5))
