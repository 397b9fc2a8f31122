"""Segmentation metrics for plane instance maps: VOI, RI and SC as PlaneRCNN defines them.

Both label maps are partitions of the image: 0 = non-planar, k > 0 = plane k. The non-planar pixels form one
more segment on each side (PlaneRCNN appends ``1 - Σ masks`` to both mask stacks), and every count is restricted
to a validity mask V of N pixels. With n_ij = |A_i ∩ B_j ∩ V| (the joint histogram, A = ground truth,
B = prediction), a_i = Σ_j n_ij and b_j = Σ_i n_ij:

- VOI = H(A|B) + H(B|A) = 2 H(A,B) − H(A) − H(B), entropies of the empirical distributions n/N in bits (log 2).
  0 for identical partitions, lower is better.
- RI = fraction of the N(N−1)/2 unordered pixel pairs on which the two partitions agree (both "same segment" or
  both "different segments"): RI = 1 − [(Σ a_i² + Σ b_j²)/2 − Σ n_ij²] / (N(N−1)/2).
- SC = ½ [C(A→B) + C(B→A)], covering C(A→B) = Σ_i (a_i / N) · max_j IoU(A_i, B_j) with
  IoU = n_ij / (a_i + b_j − n_ij), all counted inside V.

Pixel conventions (which pixels V holds) — name one in every report:

- ``valid_depth``: pixels with valid ground-truth depth (PlaneRCNN, Liu et al. CVPR 2019,
  NVlabs/planercnn ``evaluate_utils.py: evaluateMasksTensor``, called with ``depth > 1e-4``).
- ``all_pixels``: every pixel; what ``valid_depth`` becomes when no depth is available.
- ``gt_planar``: ground-truth planar pixels only (PlaneTR, Tan et al. ICCV 2021, ``utils/metric.py:
  evaluateMasks``; PlaneRecTR, Shi et al. ICCV 2023 reuses it). The ground-truth non-planar segment is then empty,
  but predicted non-planar pixels inside V still form a segment of the prediction.

Differences from the reference code, all deliberate: (1) PlaneRCNN weights its covering by the *unrestricted* ground
truth mask areas while dividing by the restricted N, which can exceed 1 when planes have depth holes; here every
count is restricted to V (as PlaneTR does). (2) The references build their non-planar segment from possibly
overlapping soft masks; here both sides are label maps (a pixel belongs to exactly one segment; for predictions the
highest-scoring mask wins, see ``Planes.to_label_map``). (3) An image whose V is empty has no defined score and is
left out of the mean (the references would divide by zero); with N = 1 there are no pixel pairs and RI = 1.
Per-dataset numbers are the mean of the per-image scores, as in both references.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

#: Human-readable definition of each pixel convention, for reports.
CONVENTIONS = {
    "valid_depth": "pixels with valid ground-truth depth (PlaneRCNN, Liu et al. 2019)",
    "all_pixels": "all pixels (PlaneRCNN's convention when no depth is given)",
    "gt_planar": "ground-truth planar pixels only (PlaneTR, Tan et al. 2021; PlaneRecTR, Shi et al. 2023)",
}


#: largest (max label + 1)² joint histogram built directly by bincount (label maps hold small consecutive ids)
_DENSE_TABLE_LIMIT = 1 << 22


@dataclass(frozen=True)
class SegmentationScores:
    """VOI (bits, lower is better), RI and SC (both in [0, 1], higher is better) over ``pixels`` valid pixels."""

    voi: float
    ri: float
    sc: float
    pixels: int


def contingency_table(gt_labels: np.ndarray, pred_labels: np.ndarray,
                      valid_mask: Optional[np.ndarray] = None) -> np.ndarray:
    """Joint histogram of two label maps over the valid pixels.

    Args:
        gt_labels, pred_labels: (H, W) integer label maps (0 = non-planar, which is a segment like any other).
        valid_mask: (H, W) bool, or None for all pixels.
    Returns:
        (G, P) int64 counts n_ij, one row per ground-truth label and one column per predicted label that occurs
        inside the valid pixels (labels absent there have no row/column: their weight is zero in every metric).
    """
    gt_labels = np.asarray(gt_labels)
    pred_labels = np.asarray(pred_labels)
    if gt_labels.shape != pred_labels.shape:
        raise ValueError(f"label maps differ in size: {gt_labels.shape} vs {pred_labels.shape}")
    if valid_mask is not None:
        valid_mask = np.asarray(valid_mask, dtype=bool)
        if valid_mask.shape != gt_labels.shape:
            raise ValueError(f"valid mask is {valid_mask.shape}, label maps are {gt_labels.shape}")
        gt_values, pred_values = gt_labels[valid_mask], pred_labels[valid_mask]
    else:
        gt_values, pred_values = gt_labels.ravel(), pred_labels.ravel()
    if gt_values.size == 0:
        return np.zeros((0, 0), dtype=np.int64)
    if gt_values.min() < 0 or pred_values.min() < 0:
        raise ValueError("label maps must be non-negative")
    g, p = int(gt_values.max()) + 1, int(pred_values.max()) + 1
    if g * p > _DENSE_TABLE_LIMIT:
        # sparse label values (e.g. 16-bit ids): compact them to 0..G-1 / 0..P-1 first (a sort, slower)
        _, gt_values = np.unique(gt_values, return_inverse=True)
        _, pred_values = np.unique(pred_values, return_inverse=True)
        g, p = int(gt_values.max()) + 1, int(pred_values.max()) + 1
    counts = np.bincount(gt_values.ravel().astype(np.int64) * p + pred_values.ravel(), minlength=g * p)
    table = counts.reshape(g, p)
    # labels absent from the valid pixels have no row/column
    return table[table.any(1)][:, table.any(0)].astype(np.int64)


def _entropy_bits(counts: np.ndarray, total: float) -> float:
    p = counts[counts > 0].astype(np.float64) / total
    return float(-(p * np.log2(p)).sum())


def variation_of_information(table: np.ndarray) -> float:
    """VOI = H(A|B) + H(B|A) in bits from a (G, P) contingency table; 0 for identical partitions."""
    n = float(table.sum())
    if n == 0:
        raise ValueError("empty contingency table: no valid pixels")
    joint = _entropy_bits(table.ravel(), n)
    h_gt = _entropy_bits(table.sum(1), n)
    h_pred = _entropy_bits(table.sum(0), n)
    return max(0.0, 2.0 * joint - h_gt - h_pred)  # clamp the -1e-16 of rounding


def rand_index(table: np.ndarray) -> float:
    """Fraction of unordered pixel pairs on which both partitions agree, from a (G, P) contingency table."""
    n = float(table.sum())
    if n == 0:
        raise ValueError("empty contingency table: no valid pixels")
    if n < 2:
        return 1.0  # no pairs to disagree on
    t = table.astype(np.float64)
    sum_joint_sq = (t ** 2).sum()
    sum_gt_sq = (t.sum(1) ** 2).sum()
    sum_pred_sq = (t.sum(0) ** 2).sum()
    # pairs together in one partition and apart in the other
    disagreeing_pairs = 0.5 * (sum_gt_sq + sum_pred_sq) - sum_joint_sq
    return float(1.0 - disagreeing_pairs / (n * (n - 1) / 2.0))


def covering(table: np.ndarray) -> float:
    """Directed covering of the rows by the columns: Σ_i (a_i / N) · max_j IoU(row i, column j)."""
    n = float(table.sum())
    if n == 0:
        raise ValueError("empty contingency table: no valid pixels")
    t = table.astype(np.float64)
    row_sizes = t.sum(1, keepdims=True)  # (G, 1)
    col_sizes = t.sum(0, keepdims=True)  # (1, P)
    iou = t / (row_sizes + col_sizes - t)  # every row and column is non-empty, so the union is > 0
    return float((row_sizes[:, 0] * iou.max(1)).sum() / n)


def segmentation_covering(table: np.ndarray) -> float:
    """SC = mean of the covering of ground truth by prediction and of prediction by ground truth."""
    return 0.5 * (covering(table) + covering(table.T))


def segmentation_scores(gt_labels: np.ndarray, pred_labels: np.ndarray, *,
                        valid_mask: Optional[np.ndarray] = None) -> Optional[SegmentationScores]:
    """VOI, RI, SC of two (H, W) label maps (0 = non-planar) over ``valid_mask`` ((H, W) bool, None = all).

    Returns None when no pixel is valid (the scores are undefined there).
    """
    table = contingency_table(gt_labels, pred_labels, valid_mask)
    if table.size == 0:
        return None
    return SegmentationScores(voi=variation_of_information(table), ri=rand_index(table),
                              sc=segmentation_covering(table), pixels=int(table.sum()))


def convention_masks(gt_labels: np.ndarray, *, valid_depth: Optional[np.ndarray] = None
                     ) -> dict[str, np.ndarray]:
    """The validity mask V of each pixel convention for one image.

    Args:
        gt_labels: (H, W) ground-truth label map, 0 = non-planar.
        valid_depth: (H, W) bool, True where the ground-truth depth is valid; None if no depth is known.
    Returns:
        {"valid_depth" or "all_pixels": (H, W) bool, "gt_planar": (H, W) bool}
    """
    gt_labels = np.asarray(gt_labels)
    if valid_depth is None:
        first = ("all_pixels", np.ones(gt_labels.shape, dtype=bool))
    else:
        valid_depth = np.asarray(valid_depth, dtype=bool)
        if valid_depth.shape != gt_labels.shape:
            raise ValueError(f"depth validity mask is {valid_depth.shape}, labels are {gt_labels.shape}")
        first = ("valid_depth", valid_depth)
    return {first[0]: first[1], "gt_planar": gt_labels != 0}
