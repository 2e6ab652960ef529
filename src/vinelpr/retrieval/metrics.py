"""Recall@N and Recall@1% (METHOD.md section 6).

A database scan is a true match for a query when their positions are within
``radius`` metres (inclusive). Queries without any true match in the database are
skipped and counted. Recall@N is the percentage of evaluated queries whose first true
match is among the top N retrieved; Recall@1% uses N = max(round(len(database) / 100), 1),
with Python's round (half to even), as the reference evaluation code does: 50 -> 1,
150 -> 2, 250 -> 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import IndexConfig, as_descriptors, build_index
from vinelpr.retrieval.sets import as_positions

__all__ = [
    "DEFAULT_MAX_N",
    "TRUE_MATCH_RADIUS",
    "RankingEvaluation",
    "RecallResult",
    "evaluate_ranking",
    "has_true_match",
    "one_percent_n",
    "recall_at_n",
    "required_k",
]

TRUE_MATCH_RADIUS = 5.0
DEFAULT_MAX_N = 25


def one_percent_n(num_database: int) -> int:
    """N of Recall@1%: ``max(round(num_database / 100), 1)`` (round half to even)."""
    return max(round(int(num_database) / 100), 1)


def required_k(num_database: int, max_n: int = DEFAULT_MAX_N) -> int:
    """How many neighbours a search must return for Recall@1..max_n and Recall@1%."""
    return min(max(int(max_n), one_percent_n(num_database)), max(int(num_database), 1))


@dataclass(frozen=True)
class RecallResult:
    """Recall of one (database, queries) evaluation.

    ``recall[n - 1]`` is Recall@n in percent for n = 1..max_n; ``recall_at_1pct`` is
    Recall@``n_1pct``. ``num_queries`` counts the evaluated queries (those with a true
    match), ``num_skipped`` the others. With no evaluated query all recalls are NaN.
    """

    recall: np.ndarray
    recall_at_1: float
    recall_at_1pct: float
    n_1pct: int
    num_queries: int
    num_skipped: int
    num_database: int
    radius: float

    @property
    def max_n(self) -> int:
        """Largest N of ``recall``."""
        return len(self.recall)

    def to_dict(self) -> dict[str, object]:
        """Plain JSON-able summary (NaN written as None)."""
        return {
            "recall": [_finite_or_none(v) for v in self.recall.tolist()],
            "recall_at_1": _finite_or_none(self.recall_at_1),
            "recall_at_1pct": _finite_or_none(self.recall_at_1pct),
            "n_1pct": self.n_1pct,
            "num_queries": self.num_queries,
            "num_skipped": self.num_skipped,
            "num_database": self.num_database,
            "radius": self.radius,
        }


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@dataclass(frozen=True)
class RankingEvaluation:
    """Per-query detail of a ranking, with its :class:`RecallResult`.

    ``evaluated`` (Q,) bool: the query has a true match; ``correct`` (Q, K) bool: the
    retrieved id is a true match; ``first_rank`` (Q,) 0-based rank of the first true
    match in the ranking, -1 when none was retrieved; ``top1_error`` (Q,) metres between
    the query and its top-1 (NaN when nothing was retrieved).
    """

    result: RecallResult
    ids: np.ndarray
    distances: np.ndarray | None
    evaluated: np.ndarray
    correct: np.ndarray
    first_rank: np.ndarray
    top1_error: np.ndarray


def has_true_match(db_xy: np.ndarray, q_xy: np.ndarray, radius: float) -> np.ndarray:
    """(Q,) True where some database position lies within ``radius`` of the query."""
    if len(db_xy) == 0:
        return np.zeros(len(q_xy), dtype=bool)
    if len(q_xy) == 0:
        return np.zeros(0, dtype=bool)
    nearest, _ = cKDTree(db_xy).query(q_xy, k=1)
    return np.asarray(nearest <= radius)


def evaluate_ranking(
    ids: np.ndarray,
    db_xy: np.ndarray,
    q_xy: np.ndarray,
    radius: float = TRUE_MATCH_RADIUS,
    max_n: int = DEFAULT_MAX_N,
    distances: np.ndarray | None = None,
    evaluated: np.ndarray | None = None,
) -> RankingEvaluation:
    """Recall of a given ranking: ``ids`` (Q, K) database indices, best first (-1 = none).

    K must cover ``required_k(len(db_xy), max_n)`` neighbours (fewer only when the
    database is smaller); ranks beyond K count as not retrieved. Queries count when some
    database scan lies within ``radius`` (``evaluated`` (Q,) overrides which count, e.g.
    only scans old enough for loop closure).
    """
    db = as_positions(db_xy, "database positions")
    queries = as_positions(q_xy, "query positions")
    ranked = np.asarray(ids)
    if ranked.ndim != 2 or len(ranked) != len(queries) or ranked.dtype.kind not in "iu":
        raise RetrievalError(
            f"ranking must be an integer (Q, K) array with Q = {len(queries)} queries, "
            f"got {ranked.dtype} {ranked.shape}"
        )
    if int(max_n) < 1:
        raise RetrievalError(f"max_n must be >= 1, got {max_n}")
    if radius < 0:
        raise RetrievalError(f"radius must be >= 0, got {radius}")
    n_db = len(db)
    need = required_k(n_db, max_n) if n_db else 0
    if ranked.shape[1] < need:
        raise RetrievalError(
            f"ranking has {ranked.shape[1]} neighbours per query; Recall@1..{max_n} and "
            f"Recall@1% (N = {one_percent_n(n_db)}) need {need}"
        )
    if ranked.size and (ranked.max() >= n_db or ranked.min() < -1):
        raise RetrievalError(f"ranking ids must be in [-1, {n_db}), got {ranked.min()}..")
    valid = ranked >= 0
    safe = np.where(valid, ranked, 0)
    if n_db:
        offsets = db[safe] - queries[:, None, :]
        metres = np.sqrt((offsets**2).sum(axis=2))
    else:
        metres = np.full(ranked.shape, np.inf)
    metres = np.where(valid, metres, np.inf)
    correct = valid & (metres <= radius)
    if evaluated is None:
        evaluated = has_true_match(db, queries, radius)
    else:
        evaluated = np.asarray(evaluated, dtype=bool).reshape(len(queries))
    any_hit = correct.any(axis=1)
    first_rank = np.where(any_hit, np.argmax(correct, axis=1), -1).astype(np.int64)
    top1_error = metres[:, 0] if ranked.shape[1] else np.full(len(queries), np.inf)
    top1_error = np.where(np.isfinite(top1_error), top1_error, np.nan)

    n_1pct = one_percent_n(n_db)
    count = int(evaluated.sum())
    ranks = first_rank[evaluated]
    length = max(int(max_n), n_1pct)
    cumulative = np.cumsum(np.bincount(ranks[ranks >= 0], minlength=length))[:length]
    curve = 100.0 * cumulative / count if count else np.full(len(cumulative), np.nan)
    result = RecallResult(
        recall=curve[: int(max_n)].astype(np.float64),
        recall_at_1=float(curve[0]),
        recall_at_1pct=float(curve[n_1pct - 1]),
        n_1pct=n_1pct,
        num_queries=count,
        num_skipped=len(queries) - count,
        num_database=n_db,
        radius=float(radius),
    )
    return RankingEvaluation(
        result=result,
        ids=ranked,
        distances=None if distances is None else np.asarray(distances),
        evaluated=evaluated,
        correct=correct,
        first_rank=first_rank,
        top1_error=top1_error,
    )


def recall_at_n(
    db_desc: np.ndarray,
    db_xy: np.ndarray,
    q_desc: np.ndarray,
    q_xy: np.ndarray,
    radius: float = TRUE_MATCH_RADIUS,
    max_n: int = DEFAULT_MAX_N,
    *,
    index: IndexConfig | str | None = None,
) -> RecallResult:
    """Recall@1..max_n and Recall@1% of queries searched against a database.

    Descriptors are (N, D) / (Q, D), positions (N, 2) / (Q, 2) metres. ``index`` picks
    the search backend (default: exact L2, see :func:`build_index`).
    """
    db = as_descriptors(db_desc, "database descriptors")
    q = as_descriptors(q_desc, "query descriptors")
    if len(q) and len(db) and q.shape[1] != db.shape[1]:
        raise RetrievalError(f"query descriptors are {q.shape[1]}-d, database {db.shape[1]}-d")
    db_pos = as_positions(db_xy, "database positions", len(db))
    q_pos = as_positions(q_xy, "query positions", len(q))
    k = required_k(len(db), max_n)
    if len(db) and len(q):
        found = build_index(db, index).search(q, k)
        ids, dist = found.ids, found.distances
    else:
        ids = np.full((len(q), k), -1, dtype=np.int64)
        dist = np.full((len(q), k), np.inf, dtype=np.float32)
    return evaluate_ranking(ids, db_pos, q_pos, radius, max_n, distances=dist).result
