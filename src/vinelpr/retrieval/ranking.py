"""Re-ordering a retrieved top-K by candidate scores (the re-ranking step).

A *candidate scorer* is anything with ``score_candidates(queries, candidates)``:
queries (Q, D), candidates (Q, K, D) -> (Q, K) scores, higher meaning more likely the
same place (:class:`vinelpr.rerank.RerankHead` is one). Only the first ``k`` ranks are
re-ordered; ranks beyond ``k`` are unchanged. A scorer whose ``uses_geometry`` is true
also takes the Scan Context matrices of the queries (Q, R, S) and of their candidates
(Q, K, R, S).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import SearchResult

__all__ = ["CandidateScorer", "reorder_top_k", "rerank_search", "score_top_k"]


@runtime_checkable
class CandidateScorer(Protocol):
    """Scores (Q, K) of candidates (Q, K, D) for queries (Q, D); higher is better."""

    def score_candidates(self, queries: np.ndarray, candidates: np.ndarray) -> np.ndarray: ...


def reorder_top_k(
    ids: np.ndarray, scores: np.ndarray, k: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Order of the first ``k`` columns by descending score (stable: equal scores keep the
    retrieval order); missing ids (-1) and NaN scores go last. Returns ``(new_ids,
    order)`` where ``order`` (Q, K) maps new column -> old column."""
    ids = np.asarray(ids)
    scores = np.asarray(scores, dtype=np.float64)
    k = ids.shape[1] if k is None else min(int(k), ids.shape[1])
    if scores.shape != (ids.shape[0], k):
        raise RetrievalError(f"scores must have shape {(ids.shape[0], k)}, got {scores.shape}")
    usable = np.where((ids[:, :k] >= 0) & ~np.isnan(scores), scores, -np.inf)
    head = np.argsort(-usable, axis=1, kind="stable")
    tail = np.broadcast_to(np.arange(k, ids.shape[1]), (ids.shape[0], ids.shape[1] - k))
    order = np.concatenate([head, tail], axis=1).astype(np.int64)
    return np.take_along_axis(ids, order, axis=1), order


def score_top_k(
    scorer: CandidateScorer,
    query_descriptors: np.ndarray,
    database_descriptors: np.ndarray,
    ids: np.ndarray,
    k: int,
    batch: int = 1024,
    query_geometry: np.ndarray | None = None,
    database_geometry: np.ndarray | None = None,
) -> np.ndarray:
    """Scores (Q, k) of the first ``k`` retrieved candidates (NaN where the id is -1);
    the Scan Context matrices are passed on to a scorer that uses them."""
    k = min(int(k), ids.shape[1])
    scores = np.full((len(ids), k), np.nan)
    if k == 0 or len(database_descriptors) == 0:
        return scores
    geometric = bool(getattr(scorer, "uses_geometry", False))
    if geometric and (query_geometry is None or database_geometry is None):
        raise RetrievalError(
            "the re-ranking head takes the pairs' Scan Context distances ('sc'): the "
            "queries and the database need their Scan Context matrices"
        )
    for lo in range(0, len(ids), max(1, int(batch))):
        block = ids[lo : lo + batch, :k]
        rows = np.maximum(block, 0)
        candidates = database_descriptors[rows]
        queries = query_descriptors[lo : lo + batch]
        if geometric:
            out = scorer.score_candidates(  # type: ignore[call-arg]
                queries, candidates, query_geometry[lo : lo + batch], database_geometry[rows]
            )
        else:
            out = scorer.score_candidates(queries, candidates)
        out = np.asarray(out)
        if out.shape != block.shape:
            raise RetrievalError(f"scorer returned shape {out.shape}, expected {block.shape}")
        scores[lo : lo + batch] = np.where(block >= 0, out, np.nan)
    return scores


def rerank_search(
    found: SearchResult,
    query_descriptors: np.ndarray,
    database_descriptors: np.ndarray,
    scorer: CandidateScorer,
    k: int = 25,
    batch: int = 1024,
    query_geometry: np.ndarray | None = None,
    database_geometry: np.ndarray | None = None,
) -> tuple[SearchResult, np.ndarray]:
    """Re-order the first ``k`` neighbours of ``found`` by the scorer; returns the new
    result (distances follow their ids) and the (Q, k) scores in the new order."""
    scores = score_top_k(
        scorer,
        query_descriptors,
        database_descriptors,
        found.ids,
        k,
        batch,
        query_geometry,
        database_geometry,
    )
    ids, order = reorder_top_k(found.ids, scores, k)
    distances = np.take_along_axis(found.distances, order, axis=1)
    reordered = np.take_along_axis(scores, order[:, : scores.shape[1]], axis=1)
    return SearchResult(ids, distances), reordered
