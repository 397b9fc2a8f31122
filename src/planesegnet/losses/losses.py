"""PlaneSegNet's training losses (YOLACT's, with the paper's weights), returned as a dict of named losses.

    L = (L_conf + α L_loc + β L_mask) / N_pos  (+ YOLACT's optional semantic-segmentation term)

``compute_losses`` returns each term already divided by its normaliser and *unweighted*; the training loop
weights them with ``loss_weights(cfg.train.loss)`` and sums (``weighted_sum``), so every term can be logged on
its own scale. The single-term functions below return plain sums so that each is testable by hand.

Targets per image follow the mask coordinate convention of ``planesegnet.ops.masks``: prototype pixel (i, j) covers
the input pixels [j·s, (j+1)·s) × [i·s, (i+1)·s), so a ground-truth mask at input resolution becomes a *soft*
target at prototype resolution: the fraction of each s × s cell it covers (``downsample_masks``). Soft targets
keep the exact area and boundary information that thresholding would throw away; BCE accepts them as they are.

Ignore regions (``Targets.ignore``, (H, W) bool: iscrowd annotations) take no part in any loss: their anchors are
IGNORE (``matching.ignore_anchors``, done by the caller's ``match_batch``), and their pixels leave the mask and
semantic losses. At a coarser grid a cell is weighted by the fraction of it outside the region, and its soft
target is the plane's share of that outside part (``ignore_weighted_targets``); cells without ignored pixels have
weight exactly 1 and their usual target, so an image without ignore regions gives exactly the losses it gave.
Where a target also has ``mask_ignore`` (kinds of ignore region that are background for masks,
``train.loss.mask_background``: a fragment of another planar surface is not part of any plane's mask), the mask
loss and the mask-IoU target use it instead; matching and the semantic loss keep ``ignore``.
"""
from __future__ import annotations

from typing import Mapping, Optional, Protocol, Sequence

import torch
import torch.nn.functional as F

from ..ops.boxes import crop_masks, encode_boxes
from ..ops.masks import assemble_mask_logits
from .matching import IGNORE

LOSS_NAMES = ("conf", "box", "mask", "dice", "semantic", "maskiou")
#: P3, where YOLACT's semantic head sits, is at stride 8 for every backbone
SEMANTIC_STRIDE = 8


class TargetsLike(Protocol):
    """Ground truth of one image at network-input resolution (see ``planesegnet.data.collate.Targets``)."""
    boxes: torch.Tensor  # (G, 4) float xyxy input pixels
    labels: torch.Tensor  # (G,) int64 in 1..C
    masks: torch.Tensor  # (G, H, W) bool


def loss_weights(loss_cfg) -> dict[str, float]:
    """{"conf": 1, "box": α, "mask": β, "dice": dice_weight, "semantic": semantic_weight,
    "maskiou": maskiou_weight} from a LossConfig."""
    return {"conf": 1.0, "box": float(loss_cfg.alpha), "mask": float(loss_cfg.beta),
            "dice": float(loss_cfg.dice_weight),
            "semantic": float(loss_cfg.semantic_weight), "maskiou": float(loss_cfg.maskiou_weight)}


def weighted_sum(losses: Mapping[str, torch.Tensor], weights: Mapping[str, float]) -> torch.Tensor:
    """Σ_k weights[k]·losses[k]; a key without a weight is an error (no loss is silently dropped)."""
    missing = [k for k in losses if k not in weights]
    if missing:
        raise KeyError(f"no weight for loss {missing[0]!r} (weights: {sorted(weights)})")
    return sum(weights[k] * v for k, v in losses.items())


# ---------------------------------------------------------------------------------------------- targets
def downsample_masks(masks: torch.Tensor, *, stride: int, out_size: tuple[int, int]) -> torch.Tensor:
    """Fraction of each stride × stride cell covered by each mask (soft targets at a coarser grid).

    masks (N, H, W) bool/uint8/float at input resolution -> (N, h, w) float32 in [0, 1], h, w = out_size.
    Cell (i, j) covers input pixels [j·s, (j+1)·s) × [i·s, (i+1)·s); the part of a cell beyond the input (when
    h·s > H) counts as not covered, as the padding of a letterboxed input is not plane.
    """
    n, height, width = masks.shape
    out_h, out_w = out_size
    ph, pw = out_h * stride, out_w * stride
    x = masks[:, :ph, :pw].to(torch.float32)
    if x.shape[1] < ph or x.shape[2] < pw:
        x = F.pad(x, (0, pw - x.shape[2], 0, ph - x.shape[1]))
    # (N, h·s, w·s) -> (N, h, s, w, s) -> mean over each s × s cell
    return x.reshape(n, out_h, stride, out_w, stride).mean(dim=(2, 4))


def ignore_weighted_targets(masks: torch.Tensor, ignore: torch.Tensor, *, stride: int, out_size: tuple[int, int]
                            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft targets and pixel weights at a coarser grid with the ignored input pixels left out.

    masks (N, H, W) bool, ignore (H, W) bool -> targets (N, h, w) = coverage of (mask and not ignored) / weight
    (0 where the weight is 0), weights (h, w) = 1 - coverage of ignore, both float32 in [0, 1].
    """
    weights = 1.0 - downsample_masks(ignore[None], stride=stride, out_size=out_size)[0]
    kept = downsample_masks(masks.bool() & ~ignore.bool(), stride=stride, out_size=out_size)
    targets = torch.where(weights > 0, kept / weights.clamp(min=1e-12), torch.zeros_like(kept)).clamp(0.0, 1.0)
    return targets, weights


# ---------------------------------------------------------------------------------------------- single terms
def confidence_loss(class_logits: torch.Tensor, target_classes: torch.Tensor, *, negpos_ratio: int = 3
                    ) -> torch.Tensor:
    """Softmax cross-entropy over the positives and the hardest negatives (OHEM), summed.

    class_logits: (B, A, C+1), index 0 = background; target_classes: (B, A) int64 with c in 1..C for a
    positive, 0 for background, -1 for an ignored anchor. In each image the ``negpos_ratio`` × max(n_pos, 1)
    background anchors of highest background loss are kept (so an image without planes still teaches the
    background), the other negatives and the ignored anchors contribute nothing. Returns a scalar (sum).
    """
    logits = class_logits.float()
    with torch.no_grad():
        # loss each anchor would have as background: logsumexp(logits) - logit_0 = -log softmax_0
        background_loss = torch.logsumexp(logits, dim=-1) - logits[..., 0]  # (B, A)
        candidates = target_classes == 0
        # cross-entropies are >= 0, so non-candidates at -1 rank after every candidate
        background_loss = background_loss.masked_fill(~candidates, -1.0)
        num_pos = (target_classes > 0).sum(dim=1)
        num_neg = torch.minimum(negpos_ratio * num_pos.clamp(min=1), candidates.sum(dim=1))  # (B,)
        order = torch.sort(background_loss, dim=1, descending=True, stable=True).indices
        rank = torch.argsort(order, dim=1)  # rank[b, a] = position of anchor a in that order
        negatives = (rank < num_neg[:, None]) & candidates
    selected = (target_classes > 0) | negatives
    if not bool(selected.any()):
        return logits.reshape(-1)[:1].sum() * 0.0  # keeps the graph connected (DDP needs every gradient)
    return F.cross_entropy(logits[selected], target_classes[selected], reduction="sum")


def box_loss(pred_deltas: torch.Tensor, target_deltas: torch.Tensor) -> torch.Tensor:
    """Smooth-L1 (β = 1) between predicted and target box deltas of the positives, summed.
    (P, 4), (P, 4) -> scalar (0 for P = 0, still connected to the graph)."""
    return F.smooth_l1_loss(pred_deltas.float(), target_deltas.float(), reduction="sum", beta=1.0)


def mask_loss(logits: torch.Tensor, target_masks: torch.Tensor, boxes: torch.Tensor,
              pixel_weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Per-pixel BCE of the assembled masks σ(P Cᵀ), cropped to the ground-truth box, per instance.

    logits (P, Hp, Wp): the assembled mask logits P Cᵀ (``assemble_mask_logits``), target_masks (P, Hp, Wp) in
    [0, 1], boxes (P, 4) xyxy of the ground truths in *prototype* pixels (input pixels / stride). Returns (P,):
    the BCE summed over the prototype pixels whose centre is inside the box, divided by their number (the box
    area), so large and small planes weigh the same. A box containing no prototype pixel centre gives 0.
    pixel_weights (Hp, Wp) in [0, 1]: each pixel's BCE is scaled by it (0 inside an ignore region); the
    normaliser stays the box area.
    """
    bce = F.binary_cross_entropy_with_logits(logits.float(), target_masks.float(), reduction="none")
    inside = crop_masks(torch.ones_like(bce), boxes.float())
    weighted = bce * inside if pixel_weights is None else bce * inside * pixel_weights.float()
    return weighted.sum(dim=(1, 2)) / inside.sum(dim=(1, 2)).clamp(min=1.0)


def dice_loss(logits: torch.Tensor, target_masks: torch.Tensor, boxes: torch.Tensor,
              pixel_weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """1 − the soft Dice coefficient of each assembled mask σ(P Cᵀ) with its target, inside the ground-truth box.

    The arguments are those of ``mask_loss``. With p = σ(P Cᵀ), t the soft target and w the pixel weight (1 without
    ``pixel_weights``), summed over the prototype pixels whose centre is inside the box:
    1 − 2 Σ w p t / (Σ w p² + Σ w t²)  ->  (P,) in [0, 1]; 0 when prediction and target agree exactly, 1 when
    they do not overlap. Unlike the per-pixel BCE, which weighs every box pixel alike, it scores the mask as a
    whole, as the evaluation's IoU does: the same few wrong pixels cost a small plane more than a large one, and a
    cautious mask (high precision, low recall) is pulled out as hard as a spilling one is pulled in. A box with no
    pixel centre, or a pair that is empty everywhere it counts, gives 0.
    """
    prob = torch.sigmoid(logits.float())
    inside = crop_masks(torch.ones_like(prob), boxes.float())
    w = inside if pixel_weights is None else inside * pixel_weights.float()
    t = target_masks.float()
    inter = (w * prob * t).sum(dim=(1, 2))
    denom = (w * prob * prob).sum(dim=(1, 2)) + (w * t * t).sum(dim=(1, 2))
    return torch.where(denom > 1e-6, 1.0 - 2.0 * inter / denom.clamp(min=1e-6), torch.zeros_like(denom))


def mask_iou_targets(logits: torch.Tensor, target_masks: torch.Tensor, boxes: torch.Tensor,
                     pixel_weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The true IoU of each predicted mask, the mask-IoU head's regression target (YOLACT++).

    logits (P, Hp, Wp) of the assembled masks, target_masks (P, Hp, Wp) soft ground truth in [0, 1], boxes (P, 4)
    xyxy prototype pixels -> (P,): IoU at prototype resolution of (logit > 0 inside the box) with (target > 0.5);
    pixels of weight < 0.5 (mostly inside an ignore region) count for neither; 0 when both are empty.
    """
    pred = crop_masks(logits > 0, boxes)
    gt = target_masks > 0.5
    if pixel_weights is not None:
        valid = (pixel_weights >= 0.5)[None]
        pred, gt = pred & valid, gt & valid
    inter = (pred & gt).sum(dim=(1, 2)).float()
    union = (pred | gt).sum(dim=(1, 2)).float()
    return torch.where(union > 0, inter / union.clamp(min=1.0), torch.zeros_like(union))


def semantic_loss(logits: torch.Tensor, targets: torch.Tensor, pixel_weights: Optional[torch.Tensor] = None
                  ) -> torch.Tensor:
    """YOLACT's auxiliary semantic segmentation loss: per image, BCE summed over classes, averaged over pixels;
    summed over the batch. logits, targets (B, C, h, w) -> scalar. pixel_weights (B, 1, h, w) in [0, 1] scale each
    pixel's BCE (0 inside an ignore region); the average stays over all h·w pixels."""
    b, c, h, w = logits.shape
    if pixel_weights is None:
        bce = F.binary_cross_entropy_with_logits(logits.float(), targets.float(), reduction="sum")
    else:
        bce = (F.binary_cross_entropy_with_logits(logits.float(), targets.float(), reduction="none")
               * pixel_weights.float()).sum()
    return bce / float(h * w)


def semantic_targets(masks: torch.Tensor, labels: torch.Tensor, *, num_classes: int, out_size: tuple[int, int],
                     stride: int = SEMANTIC_STRIDE, ignore: Optional[torch.Tensor] = None):
    """(G, H, W) masks, (G,) labels 1..C -> (C, h, w): soft coverage of the union of each class's masks.
    With an ignore mask (H, W) bool: -> (targets (C, h, w), weights (h, w)), see ``ignore_weighted_targets``."""
    height, width = masks.shape[1:]
    union = torch.zeros((num_classes, height, width), dtype=torch.bool, device=masks.device)
    for c in range(num_classes):
        chosen = labels == c + 1
        if bool(chosen.any()):
            union[c] = masks[chosen].bool().any(dim=0)
    if ignore is not None:
        return ignore_weighted_targets(union, ignore, stride=stride, out_size=out_size)
    return downsample_masks(union, stride=stride, out_size=out_size)


# ---------------------------------------------------------------------------------------------- all together
def compute_losses(out, targets: Sequence[TargetsLike], matched_idxs: torch.Tensor, anchors: torch.Tensor, *,
                   proto_stride: int, negpos_ratio: int = 3, masks_to_train: int = 100,
                   num_positives: Optional[float] = None, dice: bool = False,
                   generator: Optional[torch.Generator] = None, maskiou_head=None) -> dict[str, torch.Tensor]:
    """The named, normalised, unweighted losses of one batch.

    out: NetworkOutput (box_deltas (B, A, 4), class_logits (B, A, C+1), coefficients (B, A, k),
    prototypes (B, Hp, Wp, k), semantic_logits (B, C, h, w) or None); targets: B per-image ground truths;
    matched_idxs: (B, A) from ``match_batch`` (with the targets' ignore masks, so that anchors in ignore regions
    are IGNORE); anchors: (A, 4) cx, cy, w, h input pixels. A target's ``ignore`` (H, W) bool (optional attribute)
    takes its pixels out of "mask" and "semantic".

    - "conf", "box", "mask" are divided by N_pos = ``num_positives`` (default: the positives of this batch;
      pass the mean over processes under DDP so that every process normalises alike), at least 1.
    - "mask" uses at most ``masks_to_train`` positives per image (a random subset drawn with ``generator``),
      scaled up by n_pos / n_used so that it estimates the sum over every positive.
    - "semantic" (only when ``out.semantic_logits`` is given) is divided by the batch size.
    - "dice" (only with ``dice``: ``train.loss.dice_weight`` > 0): ``dice_loss`` of the same positives as "mask",
      scaled and normalised the same way.
    - "maskiou" (only with a ``maskiou_head``, model/maskiou.py): smooth-L1 between the head's predicted IoU of each
      trained positive's detached mask and its true IoU (``mask_iou_targets``), averaged over those positives.
    """
    b, a = matched_idxs.shape
    device = out.class_logits.device
    positive = matched_idxs >= 0  # (B, A)
    n_pos = int(positive.sum())
    normalizer = max(float(n_pos if num_positives is None else num_positives), 1.0)

    target_classes = torch.zeros((b, a), dtype=torch.long, device=device)
    target_classes[matched_idxs == IGNORE] = -1
    gt_boxes_pos = []
    for i, t in enumerate(targets):
        gt_of_pos = matched_idxs[i][positive[i]]  # (P_i,) ground-truth index of each positive
        if gt_of_pos.numel():
            target_classes[i, positive[i]] = t.labels.to(device)[gt_of_pos]
            gt_boxes_pos.append(t.boxes.to(device, torch.float32)[gt_of_pos])
    losses = {"conf": confidence_loss(out.class_logits, target_classes, negpos_ratio=negpos_ratio) / normalizer}

    # boolean indexing of (B, A) runs image by image, anchor by anchor: the same order as gt_boxes_pos
    anchors_pos = anchors.to(device, torch.float32).expand(b, a, 4)[positive]
    gt_boxes_pos = torch.cat(gt_boxes_pos) if gt_boxes_pos else anchors_pos.new_zeros((0, 4))
    losses["box"] = box_loss(out.box_deltas[positive], encode_boxes(gt_boxes_pos, anchors_pos)) / normalizer

    hp, wp = out.prototypes.shape[1:3]
    # 0 · (one prototype value + one coefficient): keeps ProtoNet and the coefficient branch in the graph even
    # without positives (DDP needs a gradient for every parameter); one element each, so fp16 cannot overflow
    mask_sum = (out.prototypes.reshape(-1)[:1].float().sum() + out.coefficients.reshape(-1)[:1].float().sum()) * 0.0
    dice_sum = mask_sum.clone() if dice else None
    iou_sum, iou_count = None, 0
    if maskiou_head is not None:  # the same: every parameter of the head in the graph, positives or not
        iou_sum = sum(p.reshape(-1)[:1].sum() for p in maskiou_head.parameters()) * 0.0
    for i, t in enumerate(targets):
        pos_idx = torch.nonzero(positive[i]).squeeze(1)
        n_i = pos_idx.numel()
        if n_i == 0:
            continue
        if n_i > masks_to_train:
            pick = torch.randperm(n_i, generator=generator, device="cpu")[:masks_to_train].to(device)
            pos_idx = pos_idx[pick]
        gt_idx = matched_idxs[i, pos_idx]
        ignore, pixel_weights = _ignore_mask(t, device, masks=True), None
        if ignore is None:
            gt_masks = downsample_masks(t.masks.to(device), stride=proto_stride, out_size=(hp, wp))  # (G, Hp, Wp)
        else:
            gt_masks, pixel_weights = ignore_weighted_targets(t.masks.to(device), ignore, stride=proto_stride,
                                                              out_size=(hp, wp))
        boxes = t.boxes.to(device, torch.float32)[gt_idx] / proto_stride
        # assembled once: the BCE, the Dice term and the mask-IoU head's target all read these logits
        logits = assemble_mask_logits(out.prototypes[i].float(), out.coefficients[i, pos_idx].float())
        scale = n_i / pos_idx.numel()
        mask_sum = mask_sum + mask_loss(logits, gt_masks[gt_idx], boxes, pixel_weights).sum() * scale
        if dice:
            dice_sum = dice_sum + dice_loss(logits, gt_masks[gt_idx], boxes, pixel_weights).sum() * scale
        if maskiou_head is not None:
            detached = logits.detach()
            with torch.no_grad():
                target = mask_iou_targets(detached, gt_masks[gt_idx], boxes, pixel_weights)
            pred = maskiou_head.score(detached, boxes)
            iou_sum = iou_sum + F.smooth_l1_loss(pred, target, reduction="sum", beta=0.1)
            iou_count += int(pos_idx.numel())
    losses["mask"] = mask_sum / normalizer
    if dice:
        losses["dice"] = dice_sum / normalizer
    if maskiou_head is not None:
        losses["maskiou"] = iou_sum / max(iou_count, 1)

    if out.semantic_logits is not None:
        num_classes, h, w = out.semantic_logits.shape[1:]
        ignores = [_ignore_mask(t, device) for t in targets]
        sem_targets, sem_weights = [], None
        if any(m is not None for m in ignores):
            sem_weights = torch.ones((b, 1, h, w), dtype=torch.float32, device=device)
        for i, (t, ignore) in enumerate(zip(targets, ignores)):
            kw = dict(num_classes=num_classes, out_size=(h, w))
            if ignore is None:
                sem_targets.append(semantic_targets(t.masks.to(device), t.labels.to(device), **kw))
            else:
                target, sem_weights[i, 0] = semantic_targets(t.masks.to(device), t.labels.to(device), ignore=ignore,
                                                             **kw)
                sem_targets.append(target)
        losses["semantic"] = semantic_loss(out.semantic_logits, torch.stack(sem_targets), sem_weights) / max(b, 1)
    return losses


def _ignore_mask(targets: TargetsLike, device, *, masks: bool = False) -> Optional[torch.Tensor]:
    """The target's ignore mask (H, W) bool on ``device``, or None when it has none (or an empty one). ``masks``:
    the one of the mask losses, ``mask_ignore`` where the target has one (some kinds of ignore region are
    background there, ``train.loss.mask_background``)."""
    ignore = getattr(targets, "mask_ignore", None) if masks else None
    if ignore is None:
        ignore = getattr(targets, "ignore", None)
    if ignore is None or not bool(ignore.any()):
        return None
    return ignore.to(device).bool()
