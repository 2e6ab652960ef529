"""The final order of a re-ranked top-K: the head's logit blended with retrieval.

A candidate's ordering score is ``logit - beta * (distance - nearest)``, where
``distance`` is its descriptor distance to the query and ``nearest`` the smallest one in
the query's top-K. ``beta = 0`` is the paper's order (by the head alone); a large
``beta`` keeps retrieval's order. ``beta`` is chosen on validation queries, so a weak
head cannot destroy a good ranking: a weight other than retrieval's order is taken only
when, on the validation queries, it fixes more queries than it breaks by more than
``min_evidence`` standard deviations of that paired difference (sqrt(fixed + broken),
a sign test); otherwise the head's order would be chosen on noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vinelpr.rerank.mining import CandidatePairs
from vinelpr.retrieval.errors import RetrievalError

__all__ = [
    "BETA_MULTIPLIERS",
    "blend_grid",
    "blend_recall_at_1",
    "blend_top1_correct",
    "blended_scores",
    "choose_blend",
]

#: Blend weights tried, in units of std(logit) / std(distance) of the validation pairs;
#: the last one keeps the retrieval order.
BETA_MULTIPLIERS: tuple[float, ...] = (0.0, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 1e4)


def blended_scores(logits: np.ndarray, distances: np.ndarray, beta: float) -> np.ndarray:
    """Ordering scores ``logit - beta * (distance - min distance of the row)`` for (..., K)
    arrays; higher is better."""
    logits = np.asarray(logits, dtype=np.float64)
    distances = np.asarray(distances, dtype=np.float64)
    if logits.shape != distances.shape:
        raise RetrievalError(f"logits {logits.shape} and distances {distances.shape} differ")
    if beta == 0.0 or distances.size == 0:
        return logits
    nearest = np.min(distances, axis=-1, keepdims=True)
    return logits - float(beta) * (distances - nearest)


def _padded(pairs: CandidatePairs, values: np.ndarray, fill: float) -> np.ndarray:
    queries, slot = np.unique(pairs.query, return_inverse=True)
    out = np.full((len(queries), pairs.k), fill, dtype=np.float64)
    out[slot, pairs.rank] = values
    return out


def blend_top1_correct(pairs: CandidatePairs, logits: np.ndarray, beta: float) -> np.ndarray:
    """Per mined query (in query order), whether its first candidate after re-ordering by
    :func:`blended_scores` is a true match (ties keep the retrieval order). A query with
    no true match among its candidates is False whatever the order."""
    logits = np.asarray(logits, dtype=np.float64)
    if logits.shape != (len(pairs),):
        raise RetrievalError(f"need one logit per pair ({len(pairs)}), got {logits.shape}")
    if len(pairs) == 0:
        return np.zeros(0, dtype=bool)
    padded_logits = _padded(pairs, logits, 0.0)
    padded_distance = _padded(pairs, pairs.distance, np.inf)
    present = np.isfinite(padded_distance)
    # missing slots (a short top-K) take the row's largest distance, then lose every tie
    fill = np.where(present, padded_distance, -np.inf).max(axis=1, keepdims=True)
    scores = blended_scores(padded_logits, np.where(present, padded_distance, fill), beta)
    scores = np.where(present, scores, -np.inf)
    labels = _padded(pairs, pairs.label, 0.0)
    best = np.argmax(scores, axis=1)  # first maximum: the earliest retrieval rank
    return labels[np.arange(len(best)), best] > 0.5


def blend_recall_at_1(pairs: CandidatePairs, logits: np.ndarray, beta: float) -> float:
    """Recall@1 (percent) over the mined queries when each query's top-K is re-ordered by
    :func:`blended_scores` (see :func:`blend_top1_correct`)."""
    if len(pairs) == 0:
        return float("nan")
    return float(100.0 * blend_top1_correct(pairs, logits, beta).mean())


def blend_grid(pairs: CandidatePairs, logits: np.ndarray) -> list[float]:
    """Blend weights tried: :data:`BETA_MULTIPLIERS` times std(logit) / std(distance)."""
    logit_spread = float(np.std(logits)) if len(logits) else 0.0
    distance_spread = float(np.std(pairs.distance)) if len(pairs) else 0.0
    unit = logit_spread / distance_spread if distance_spread > 0 and logit_spread > 0 else 1.0
    return [m * unit for m in BETA_MULTIPLIERS]


def choose_blend(
    pairs: CandidatePairs,
    logits: np.ndarray,
    grid: Sequence[float] | None = None,
    min_evidence: float = 1.0,
) -> tuple[float, list[tuple[float, float]]]:
    """The blend weight for the validation ``pairs`` and the (weight, Recall@1) of every
    weight tried.

    The last weight of ``grid`` (default :func:`blend_grid`, whose last weight keeps the
    retrieval order) is the reference. Another weight qualifies when it fixes ``f``
    queries and breaks ``b`` against the reference with ``f - b > min_evidence *
    sqrt(f + b)``; the qualifying weight with the best Recall@1 wins (ties: the larger
    weight, closer to retrieval), else the reference. ``min_evidence=0`` takes any
    strict gain."""
    weights = list(blend_grid(pairs, logits) if grid is None else grid)
    if not weights:
        raise RetrievalError("choose_blend needs at least one weight")
    if min_evidence < 0:
        raise RetrievalError(f"min_evidence must be >= 0, got {min_evidence}")
    correct = [blend_top1_correct(pairs, logits, beta) for beta in weights]
    table = [
        (float(beta), float(100.0 * c.mean()) if len(c) else float("nan"))
        for beta, c in zip(weights, correct, strict=True)
    ]
    reference = correct[-1]
    best_index = len(weights) - 1
    for index in range(len(weights) - 1):
        fixed = int((correct[index] & ~reference).sum())
        broken = int((~correct[index] & reference).sum())
        if fixed - broken <= min_evidence * np.sqrt(fixed + broken):
            continue
        if table[index][1] > table[best_index][1] or (
            table[index][1] == table[best_index][1] and weights[index] > weights[best_index]
        ):
            best_index = index
    return float(weights[best_index]), table
