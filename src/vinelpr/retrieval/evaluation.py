"""Evaluation over (database set, query set) pairs, with and without re-ranking.

:func:`evaluate_pairs` takes :class:`DescriptorPair` objects; :func:`evaluate_protocol`
takes a manifest, a descriptor array aligned with it and the protocol's
:class:`~vinelpr.datasets.splits.EvalPair` list (e.g. ``tempo_vine_test_pairs``). Both
return an :class:`~vinelpr.retrieval.results.EvaluationResult`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import IndexConfig, SearchResult, build_index
from vinelpr.retrieval.metrics import (
    DEFAULT_MAX_N,
    TRUE_MATCH_RADIUS,
    evaluate_ranking,
    required_k,
)
from vinelpr.retrieval.ranking import CandidateScorer, rerank_search
from vinelpr.retrieval.results import EvaluationResult, PairEvaluation
from vinelpr.retrieval.sets import DescriptorPair, DescriptorSet, ManifestLookup

if TYPE_CHECKING:
    from vinelpr.datasets.manifest import Manifest
    from vinelpr.datasets.splits import EvalPair

__all__ = [
    "DEFAULT_RERANK_K",
    "check_not_trained_on",
    "evaluate_pairs",
    "evaluate_protocol",
    "protocol_pairs",
]

DEFAULT_RERANK_K = 25


def check_not_trained_on(scorer: object, queries: DescriptorSet, name: str = "") -> None:
    """Raise RetrievalError when ``scorer`` records (``training_query_keys``) that it was
    trained on any of the ``queries`` (matched by :func:`scan_keys`)."""
    trained = getattr(scorer, "training_query_keys", None)
    if trained is None or len(trained) == 0:
        return
    known = queries.keys[queries.keys != 0]
    overlap = int(np.isin(known, np.asarray(trained, dtype=np.int64)).sum())
    if overlap:
        where = f" of pair {name!r}" if name else ""
        raise RetrievalError(
            f"the re-ranking head was trained on {overlap} of the {len(queries)} queries{where}; "
            "evaluate it only on scans it never saw"
        )


def _search(
    pair: DescriptorPair, k: int, index: IndexConfig | str | None
) -> tuple[SearchResult, str]:
    db, q = pair.database, pair.queries
    if len(db) == 0 or len(q) == 0:
        ids = np.full((len(q), k), -1, dtype=np.int64)
        return SearchResult(ids, np.full((len(q), k), np.inf, dtype=np.float32)), "none"
    if pair.min_age_ns is not None:
        return _search_older(pair, k), "numpy (loop closure)"
    built = build_index(db.descriptors, index)
    return built.search(q.descriptors, k), built.backend


def _eligible(pair: DescriptorPair, rows: slice = slice(None)) -> np.ndarray:
    """(Q, N) True where database scan j is at least ``min_age_ns`` older than query i."""
    assert pair.min_age_ns is not None
    limit = pair.queries.timestamps[rows, None] - int(pair.min_age_ns)
    return pair.database.timestamps[None, :] <= limit


def _search_older(pair: DescriptorPair, k: int, block: int = 512) -> SearchResult:
    """Exact search where each query sees only the database scans old enough for it."""
    db, q = pair.database, pair.queries
    k = min(k, len(db))
    ids = np.full((len(q), k), -1, dtype=np.int64)
    distances = np.full((len(q), k), np.inf, dtype=np.float32)
    db_desc = db.descriptors.astype(np.float64)
    db_norm = (db_desc**2).sum(axis=1)
    for lo in range(0, len(q), block):
        rows = slice(lo, lo + block)
        qd = q.descriptors[rows].astype(np.float64)
        d2 = (qd**2).sum(axis=1)[:, None] + db_norm[None, :] - 2.0 * qd @ db_desc.T
        d2 = np.where(_eligible(pair, rows), np.maximum(d2, 0.0), np.inf)
        order = np.argsort(d2, axis=1, kind="stable")[:, :k]
        best = np.take_along_axis(d2, order, axis=1)
        ids[rows] = np.where(np.isfinite(best), order, -1)
        distances[rows] = best
    return SearchResult(ids, distances)


def _eligible_true_match(pair: DescriptorPair, radius: float) -> np.ndarray | None:
    """Loop closure: queries with an old-enough database scan within ``radius``."""
    if pair.min_age_ns is None:
        return None
    found = np.zeros(len(pair.queries), dtype=bool)
    for lo in range(0, len(found), 512):
        rows = slice(lo, lo + 512)
        offsets = pair.queries.positions[rows, None, :] - pair.database.positions[None, :, :]
        near = (offsets**2).sum(axis=2) <= radius**2
        found[rows] = (near & _eligible(pair, rows)).any(axis=1)
    return found


def evaluate_pairs(
    pairs: Sequence[DescriptorPair],
    *,
    radius: float = TRUE_MATCH_RADIUS,
    max_n: int = DEFAULT_MAX_N,
    index: IndexConfig | str | None = None,
    rerank_head: CandidateScorer | None = None,
    rerank_k: int = DEFAULT_RERANK_K,
    rerank_batch: int = 1024,
) -> EvaluationResult:
    """Search every pair's queries against its database and measure recall.

    With ``rerank_head`` (any :class:`CandidateScorer`, e.g. a trained
    :class:`~vinelpr.rerank.RerankHead`) the top ``rerank_k`` are re-ordered by its
    scores and both the plain and the re-ranked recall are kept. A head that records
    its training queries refuses to be evaluated on them.
    """
    if not pairs:
        raise RetrievalError("no evaluation pairs given")
    if rerank_head is not None and not isinstance(rerank_head, CandidateScorer):
        raise RetrievalError(
            f"rerank_head must have score_candidates(queries, candidates), "
            f"got {type(rerank_head).__name__}"
        )
    if int(rerank_k) < 1:
        raise RetrievalError(f"rerank_k must be >= 1, got {rerank_k}")
    evaluations = []
    backends = set()
    for pair in pairs:
        db, q = pair.database, pair.queries
        if rerank_head is not None:
            check_not_trained_on(rerank_head, q, pair.name)
        k = required_k(len(db), max_n)
        if rerank_head is not None:
            k = max(k, min(int(rerank_k), max(len(db), 1)))
        found, backend = _search(pair, k, index)
        backends.add(backend)
        evaluated = _eligible_true_match(pair, radius)
        baseline = evaluate_ranking(
            found.ids,
            db.positions,
            q.positions,
            radius,
            max_n,
            distances=found.distances,
            evaluated=evaluated,
        )
        reranked = scores = None
        if rerank_head is not None and len(db) and len(q):
            new, scores = rerank_search(
                found,
                q.descriptors,
                db.descriptors,
                rerank_head,
                rerank_k,
                rerank_batch,
                q.geometry,
                db.geometry,
            )
            reranked = evaluate_ranking(
                new.ids,
                db.positions,
                q.positions,
                radius,
                max_n,
                distances=new.distances,
                evaluated=evaluated,
            )
        elif rerank_head is not None:
            reranked = baseline
        evaluations.append(PairEvaluation(pair.name, db, q, baseline, reranked, scores))
    backends.discard("none")
    info = {}
    if rerank_head is not None:
        describe = getattr(rerank_head, "config_dict", None)
        info = dict(describe()) if callable(describe) else {"scorer": type(rerank_head).__name__}
    return EvaluationResult(
        pairs=evaluations,
        radius=float(radius),
        max_n=int(max_n),
        backend=", ".join(sorted(backends)) or "none",
        rerank_k=int(rerank_k) if rerank_head is not None else None,
        rerank_info=info,
    )


def protocol_pairs(
    manifest: Manifest,
    descriptors: np.ndarray,
    pairs: Sequence[EvalPair],
    geometry: np.ndarray | None = None,
) -> list[DescriptorPair]:
    """Descriptor pairs of a protocol's manifest pairs (``descriptors[i]`` = manifest row
    i; so is ``geometry[i]``, the optional Scan Context matrices)."""
    lookup = ManifestLookup(manifest)
    out = []
    for pair in pairs:
        zones = {*pair.database.unique("zone").tolist(), *pair.queries.unique("zone").tolist()}
        if len(zones) > 1:
            raise RetrievalError(
                f"pair {pair.name!r}: positions in several UTM zones {sorted(zones)}"
            )
        database = DescriptorSet.from_rows(
            manifest, descriptors, lookup.rows(pair.database), geometry
        )
        queries = DescriptorSet.from_rows(
            manifest, descriptors, lookup.rows(pair.queries), geometry
        )
        age = None if pair.min_age_s is None else round(pair.min_age_s * 1e9)
        out.append(DescriptorPair(pair.name, database, queries, min_age_ns=age))
    return out


def evaluate_protocol(
    manifest: Manifest,
    descriptors: np.ndarray,
    pairs: Sequence[EvalPair],
    geometry: np.ndarray | None = None,
    **options: Any,
) -> EvaluationResult:
    """Evaluate a protocol's pairs (e.g. ``tempo_vine_test_pairs(manifest)``) with the
    descriptors of ``manifest`` (``descriptors[i]`` = row i) and, for a head with "sc",
    its rows' Scan Context matrices ``geometry``; ``options`` as in
    :func:`evaluate_pairs`."""
    return evaluate_pairs(protocol_pairs(manifest, descriptors, pairs, geometry), **options)
