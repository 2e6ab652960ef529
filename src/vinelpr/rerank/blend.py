"""The final order of a re-ranked top-K: the head's logit blended with retrieval.

A candidate's ordering score is ``logit - beta * (distance - nearest)``, where
``distance`` is its descriptor distance to the query and ``nearest`` the smallest one in
the query's top-K. ``beta = 0`` is the paper's order (by the head alone); a large
``beta`` keeps retrieval's order. ``beta`` is chosen on validation queries, so a weak
head cannot destroy a good ranking.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vinelpr.rerank.mining import CandidatePairs
from vinelpr.retrieval.errors import RetrievalError

__all__ = ["BETA_MULTIPLIERS", "blend_grid", "blend_recall_at_1", "blended_scores", "choose_blend"]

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


def blend_recall_at_1(pairs: CandidatePairs, logits: np.ndarray, beta: float) -> float:
    """Recall@1 (percent) over the mined queries when each query's top-K is re-ordered by
    :func:`blended_scores` (ties keep the retrieval order). A query with no true match
    among its candidates counts as a miss whatever the order."""
    if len(pairs) == 0:
        return float("nan")
    logits = np.asarray(logits, dtype=np.float64)
    if logits.shape != (len(pairs),):
        raise RetrievalError(f"need one logit per pair ({len(pairs)}), got {logits.shape}")
    padded_logits = _padded(pairs, logits, 0.0)
    padded_distance = _padded(pairs, pairs.distance, np.inf)
    present = np.isfinite(padded_distance)
    # missing slots (a short top-K) take the row's largest distance, then lose every tie
    fill = np.where(present, padded_distance, -np.inf).max(axis=1, keepdims=True)
    scores = blended_scores(padded_logits, np.where(present, padded_distance, fill), beta)
    scores = np.where(present, scores, -np.inf)
    labels = _padded(pairs, pairs.label, 0.0)
    best = np.argmax(scores, axis=1)  # first maximum: the earliest retrieval rank
    return float(100.0 * labels[np.arange(len(best)), best].mean())


def blend_grid(pairs: CandidatePairs, logits: np.ndarray) -> list[float]:
    """Blend weights tried: :data:`BETA_MULTIPLIERS` times std(logit) / std(distance)."""
    logit_spread = float(np.std(logits)) if len(logits) else 0.0
    distance_spread = float(np.std(pairs.distance)) if len(pairs) else 0.0
    unit = logit_spread / distance_spread if distance_spread > 0 and logit_spread > 0 else 1.0
    return [m * unit for m in BETA_MULTIPLIERS]


def choose_blend(
    pairs: CandidatePairs, logits: np.ndarray, grid: Sequence[float] | None = None
) -> tuple[float, list[tuple[float, float]]]:
    """The blend weight with the best validation Recall@1 (ties: the larger weight, the
    order closer to retrieval), and the (weight, Recall@1) of every weight tried."""
    weights = list(blend_grid(pairs, logits) if grid is None else grid)
    table = [(float(beta), blend_recall_at_1(pairs, logits, beta)) for beta in weights]
    best_beta, best_recall = table[0]
    for beta, recall in table[1:]:
        if recall >= best_recall:
            best_beta, best_recall = beta, recall
    return best_beta, table
