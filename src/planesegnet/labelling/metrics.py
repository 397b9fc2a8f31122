"""Small segmentation metrics for judging the labeller against plane ground truth (bench/bench_labeller.py).

Kept deliberately small and private to the labeller benchmark; ``planesegnet.evaluation`` holds the metrics
used by ``planeseg eval``. Definitions (as PlaneRCNN evaluates plane segmentation):

* Evaluation pixels: ground-truth planar pixels (gt > 0) with valid depth. Unlabelled prediction pixels among
  them form one extra "no plane" prediction segment.
* VOI = H(G|P) + H(P|G) in bits (log2), from the joint distribution of (gt, pred) labels over those pixels.
* SC (segmentation covering) = ½ [ Σ_g |g|·max_p IoU(g, p) / N + Σ_p |p|·max_g IoU(p, g) / N ], IoU measured
  over the evaluation pixels.
* Plane recall @ IoU τ: fraction of ground-truth planes matched one-to-one (greedy by IoU) to a predicted
  instance with mask IoU ≥ τ, IoU over all pixels with valid depth (prediction pixels on non-planar
  ground truth count against it).
"""
from __future__ import annotations

from typing import Optional

import numpy as np


def contingency(gt: np.ndarray, pred: np.ndarray, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """(G+1, P+1) int64 pixel counts of (gt label, pred label) over ``mask`` (labels 0..max)."""
    gt = np.asarray(gt, np.int64)
    pred = np.asarray(pred, np.int64)
    if gt.shape != pred.shape:
        raise ValueError(f"label maps differ in shape: {gt.shape} vs {pred.shape}")
    if mask is not None:
        gt, pred = gt[mask], pred[mask]
    else:
        gt, pred = gt.reshape(-1), pred.reshape(-1)
    ng = int(gt.max(initial=0)) + 1
    npred = int(pred.max(initial=0)) + 1
    return np.bincount(gt * npred + pred, minlength=ng * npred).reshape(ng, npred)


def _drop_empty(table: np.ndarray) -> np.ndarray:
    return table[table.sum(1) > 0][:, table.sum(0) > 0]


def voi_bits(gt: np.ndarray, pred: np.ndarray, mask: Optional[np.ndarray] = None) -> float:
    """Variation of information (bits) between two label maps over ``mask``; 0 for identical partitions."""
    t = _drop_empty(contingency(gt, pred, mask)).astype(np.float64)
    n = t.sum()
    if n == 0:
        return 0.0
    pj = t / n
    pg, pp = pj.sum(1, keepdims=True), pj.sum(0, keepdims=True)
    nz = pj > 0
    # H(G|P) + H(P|G) = -Σ p(g,p) [log p(g,p)/p(p) + log p(g,p)/p(g)]
    return float(-(pj[nz] * (np.log2((pj / pp)[nz]) + np.log2((pj / pg)[nz]))).sum())


def segmentation_covering(gt: np.ndarray, pred: np.ndarray, mask: Optional[np.ndarray] = None) -> float:
    """Symmetric segmentation covering (SC) over ``mask``, in [0, 1]; 1 for identical partitions."""
    t = _drop_empty(contingency(gt, pred, mask)).astype(np.float64)
    n = t.sum()
    if n == 0:
        return 1.0
    sg, sp = t.sum(1), t.sum(0)
    iou = t / (sg[:, None] + sp[None, :] - t)
    return float(0.5 * ((sg * iou.max(1)).sum() / n + (sp * iou.max(0)).sum() / n))


def mask_iou_matrix(gt: np.ndarray, pred: np.ndarray, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """(G, P) IoU between ground-truth instances 1..G and predicted instances 1..P over ``mask``."""
    t = contingency(gt, pred, mask).astype(np.float64)
    sg, sp = t.sum(1), t.sum(0)
    inter = t[1:, 1:]
    union = sg[1:, None] + sp[None, 1:] - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def matched_planes(gt: np.ndarray, pred: np.ndarray, mask: Optional[np.ndarray] = None, *,
                   iou_threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(present (G,) bool: ground-truth plane k+1 has pixels in ``mask``; recalled (G,) bool: it is matched
    one-to-one, greedily by highest IoU, to a prediction with IoU ≥ iou_threshold)."""
    iou = mask_iou_matrix(gt, pred, mask)
    present = contingency(gt, np.zeros_like(gt), mask)[1:, 0] > 0
    recalled = np.zeros(len(present), bool)
    if iou.size:
        iou = np.where(present[:, None], iou, 0.0)
        gi, pi = np.nonzero(iou >= iou_threshold)
        order = np.argsort(-iou[gi, pi], kind="stable")
        used_p = set()
        for o in order:
            g, p = int(gi[o]), int(pi[o])
            if not recalled[g] and p not in used_p:
                used_p.add(p)
                recalled[g] = True
    return present, recalled


def plane_recall(gt: np.ndarray, pred: np.ndarray, mask: Optional[np.ndarray] = None, *,
                 iou_threshold: float = 0.5) -> tuple[int, int]:
    """(recalled, total): ground-truth planes present in ``mask`` matched one-to-one to a prediction with
    IoU ≥ iou_threshold (greedy, highest IoU first)."""
    present, recalled = matched_planes(gt, pred, mask, iou_threshold=iou_threshold)
    return int(recalled.sum()), int(present.sum())


def evaluate_frame(gt_labels: np.ndarray, pred_labels: np.ndarray, depth: np.ndarray, *,
                   iou_threshold: float = 0.5) -> dict:
    """All metrics for one frame (see the module docstring): {"recalled", "gt_planes", "voi", "sc", "pixels",
    "gt_area_fraction" (valid-depth area of each ground-truth plane / image area), "gt_recalled" (bool each)}."""
    valid = np.asarray(depth) > 0
    planar = valid & (np.asarray(gt_labels) > 0)
    present, recalled = matched_planes(gt_labels, pred_labels, valid, iou_threshold=iou_threshold)
    areas = contingency(gt_labels, np.zeros_like(gt_labels), valid)[1:, 0] / valid.size
    return {"recalled": int(recalled.sum()), "gt_planes": int(present.sum()),
            "voi": voi_bits(gt_labels, pred_labels, planar),
            "sc": segmentation_covering(gt_labels, pred_labels, planar), "pixels": int(planar.sum()),
            "gt_area_fraction": areas[present].tolist(), "gt_recalled": recalled[present].tolist()}
