"""Pairing the planes of two float32 runs of one network (torch vs onnxruntime) for tests.

Two runtimes round differently (oneDNN vs MLAS kernels, AVX2 vs AVX-512: ~1e-6 relative), so planes whose scores
tie within that can swap order, and the plane at the cut (the score threshold, or the max_detections cap when it
is full) can be kept by one run only. Neither is a disagreement: planes are paired by box, and only those that
score clearly (``score_tol``) above both runs' cut must be on both sides."""
from __future__ import annotations


def _cut(planes, threshold: float, cap: int) -> float:
    """The score below which a run drops planes: the threshold, or its weakest kept plane when the cap is full."""
    return float(planes.scores[-1]) if cap and len(planes.scores) >= cap else threshold


def pair_planes(ref, got, *, threshold: float, cap: int, score_tol: float, box_px: float):
    """ref, got: Planes (or anything with .boxes (N, 4) xyxy and .scores (N,), sorted by score) -> (pairs [(ref
    index, got index, box L-inf distance in px)], ref planes that should have a partner and have none, the same for
    got). Pairs are made greedily, nearest boxes first, and only within ``box_px``."""
    pairs, used_ref, used_got = [], set(), set()
    n_ref, n_got = len(ref.scores), len(got.scores)
    if n_ref and n_got:
        dist = (ref.boxes[:, None, :] - got.boxes[None, :, :]).abs().max(dim=2).values  # (n_ref, n_got)
        for k in dist.flatten().argsort().tolist():
            i, j = divmod(k, dist.shape[1])
            if float(dist[i, j]) > box_px:
                break
            if i not in used_ref and j not in used_got:
                pairs.append((i, j, float(dist[i, j])))
                used_ref.add(i)
                used_got.add(j)
    cut = max(_cut(ref, threshold, cap), _cut(got, threshold, cap)) + score_tol
    missing_ref = [i for i in range(n_ref) if i not in used_ref and float(ref.scores[i]) >= cut]
    missing_got = [j for j in range(n_got) if j not in used_got and float(got.scores[j]) >= cut]
    return pairs, missing_ref, missing_got
