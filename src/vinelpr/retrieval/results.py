"""Evaluation results: recall per (database, queries) pair, their mean, table and files.

:class:`EvaluationResult` holds one :class:`PairEvaluation` per pair (the plain
retrieval and, with a re-ranker, the re-ranked one) and their mean (unweighted, over
pairs with evaluated queries); it prints a table and writes JSON and a per-query CSV.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.metrics import RankingEvaluation, RecallResult
from vinelpr.retrieval.sets import DescriptorSet
from vinelpr.utils import atomic_write_text

__all__ = ["EVALUATION_FORMAT_VERSION", "EvaluationResult", "MeanRecall", "PairEvaluation"]

EVALUATION_FORMAT_VERSION = 1


@dataclass(frozen=True)
class PairEvaluation:
    """Result of one pair: the plain retrieval and, with a re-ranker, the re-ranked one."""

    name: str
    database: DescriptorSet
    queries: DescriptorSet
    baseline: RankingEvaluation
    reranked: RankingEvaluation | None = None
    rerank_scores: np.ndarray | None = None

    @property
    def recall(self) -> RecallResult:
        """The final recall: re-ranked when a re-ranker was used, else the baseline."""
        return (self.reranked or self.baseline).result

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary of the pair."""
        return {
            "name": self.name,
            "num_database": len(self.database),
            "num_query_scans": len(self.queries),
            "baseline": self.baseline.result.to_dict(),
            "reranked": None if self.reranked is None else self.reranked.result.to_dict(),
        }


@dataclass(frozen=True)
class MeanRecall:
    """Unweighted mean over the pairs that have evaluated queries."""

    recall: np.ndarray
    recall_at_1: float
    recall_at_1pct: float
    num_pairs: int
    num_queries: int
    num_skipped: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (NaN written as None)."""
        finite = [float(v) if np.isfinite(v) else None for v in self.recall.tolist()]
        return {
            "recall": finite,
            "recall_at_1": finite[0] if finite else None,
            "recall_at_1pct": (
                float(self.recall_at_1pct) if np.isfinite(self.recall_at_1pct) else None
            ),
            "num_pairs": self.num_pairs,
            "num_queries": self.num_queries,
            "num_skipped": self.num_skipped,
        }


def _mean(results: Sequence[RecallResult], max_n: int) -> MeanRecall:
    used = [r for r in results if r.num_queries > 0]
    if used:
        curve = np.mean([r.recall for r in used], axis=0)
        at_1pct = float(np.mean([r.recall_at_1pct for r in used]))
    else:
        curve, at_1pct = np.full(max_n, np.nan), float("nan")
    return MeanRecall(
        recall=curve,
        recall_at_1=float(curve[0]),
        recall_at_1pct=at_1pct,
        num_pairs=len(used),
        num_queries=sum(r.num_queries for r in results),
        num_skipped=sum(r.num_skipped for r in results),
    )


@dataclass(frozen=True)
class EvaluationResult:
    """Recall of every evaluated pair, their mean, and how they were computed."""

    pairs: list[PairEvaluation]
    radius: float
    max_n: int
    backend: str
    rerank_k: int | None = None
    rerank_info: dict[str, Any] = field(default_factory=dict)

    @property
    def reranked(self) -> bool:
        """True when a re-ranker was applied."""
        return self.rerank_k is not None

    def mean(self, reranked: bool | None = None) -> MeanRecall:
        """Mean over pairs of the re-ranked recall (``reranked=True``, default when a
        re-ranker was used) or of the plain retrieval (``False``)."""
        use_rerank = self.reranked if reranked is None else bool(reranked)
        if use_rerank and not self.reranked:
            raise RetrievalError("this evaluation has no re-ranked results")
        results = [
            (p.reranked.result if use_rerank and p.reranked else p.baseline.result)
            for p in self.pairs
        ]
        return _mean(results, self.max_n)

    # -- text ----------------------------------------------------------------------------
    def table(self) -> str:
        """Fixed-width table: one line per pair and the mean (recalls in percent)."""
        ns = [n for n in (1, 5, 10) if n <= self.max_n]
        header = ["pair", "database", "queries", "skipped"]
        header += [f"R@{n}" for n in ns] + ["R@1%", "N(1%)"]
        if self.reranked:
            header += ["rr R@1", "rr R@1%"]
        rows = []
        for pair in self.pairs:
            base = pair.baseline.result
            row = [pair.name, str(base.num_database), str(base.num_queries)]
            row += [str(base.num_skipped)] + [_pct(base.recall[n - 1]) for n in ns]
            row += [_pct(base.recall_at_1pct), str(base.n_1pct)]
            if self.reranked:
                assert pair.reranked is not None
                rr = pair.reranked.result
                row += [_pct(rr.recall_at_1), _pct(rr.recall_at_1pct)]
            rows.append(row)
        base_mean = self.mean(reranked=False)
        mean_row = [f"mean of {base_mean.num_pairs} pairs", "", str(base_mean.num_queries)]
        mean_row += [str(base_mean.num_skipped)] + [_pct(base_mean.recall[n - 1]) for n in ns]
        mean_row += [_pct(base_mean.recall_at_1pct), ""]
        if self.reranked:
            rr_mean = self.mean(reranked=True)
            mean_row += [_pct(rr_mean.recall_at_1), _pct(rr_mean.recall_at_1pct)]
        widths = [max(len(r[i]) for r in [header, *rows, mean_row]) for i in range(len(header))]

        def line(cells: list[str]) -> str:
            rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
            return "  ".join([cells[0].ljust(widths[0]), *rest])

        rule = "-" * len(line(header))
        title = f"Recall (%), true match within {self.radius:g} m, search: {self.backend}"
        if self.reranked:
            title += f"; rr = re-ranked top {self.rerank_k}"
        return "\n".join([title, line(header), rule, *map(line, rows), rule, line(mean_row)])

    # -- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no per-query data)."""
        out: dict[str, Any] = {
            "format": "vinelpr-evaluation",
            "format_version": EVALUATION_FORMAT_VERSION,
            "radius": self.radius,
            "max_n": self.max_n,
            "search": self.backend,
            "rerank_k": self.rerank_k,
            "rerank": dict(self.rerank_info),
            "pairs": [pair.to_dict() for pair in self.pairs],
            "mean": {"baseline": self.mean(reranked=False).to_dict()},
        }
        if self.reranked:
            out["mean"]["reranked"] = self.mean(reranked=True).to_dict()
        return out

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dict` as JSON atomically."""
        text = json.dumps(self.to_dict(), indent=2, allow_nan=False)
        return atomic_write_text(path, text + "\n")

    def to_csv(self, path: str | os.PathLike[str], top_k: int | None = None) -> Path:
        """Write the per-query table atomically: one line per query of every pair.

        Columns: pair, query (row in the pair's query set), query_label, x, y,
        evaluated (has a true match), first_match_rank (1-based; empty: none in the
        ranking), top1_id, top1_label, top1_error_m, and space-separated lists of the
        top ``top_k`` (default ``max_n``) ids, descriptor distances and correct flags
        (1/0); with re-ranking the same again prefixed ``rr_`` plus the scores.
        """
        top_k = self.max_n if top_k is None else int(top_k)
        columns = [
            "pair",
            "query",
            "query_label",
            "x",
            "y",
            "evaluated",
            "first_match_rank",
            "top1_id",
            "top1_label",
            "top1_error_m",
            "ids",
            "distances",
            "correct",
        ]
        if self.reranked:
            columns += ["rr_first_match_rank", "rr_top1_id", "rr_top1_error_m"]
            columns += ["rr_ids", "rr_correct", "rr_scores"]
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(columns)
        for pair in self.pairs:
            writer.writerows(_pair_rows(pair, top_k))
        return atomic_write_text(path, buffer.getvalue())


def _pct(value: float) -> str:
    return f"{value:.2f}" if np.isfinite(value) else "-"


def _join(values: np.ndarray, fmt: str) -> str:
    return " ".join(format(v, fmt) for v in values.tolist())


def _pair_rows(pair: PairEvaluation, top_k: int) -> list[list[Any]]:
    base = pair.baseline
    labels = pair.database.labels
    out = []
    dist = base.distances
    for q in range(len(pair.queries)):
        ids = base.ids[q, :top_k]
        top1 = int(ids[0]) if len(ids) else -1
        row: list[Any] = [
            pair.name,
            q,
            pair.queries.labels[q],
            repr(float(pair.queries.positions[q, 0])),
            repr(float(pair.queries.positions[q, 1])),
            int(base.evaluated[q]),
            _rank(base.first_rank[q]),
            top1,
            labels[top1] if top1 >= 0 else "",
            _metres(base.top1_error[q]),
            _join(ids, "d"),
            "" if dist is None else _join(dist[q, :top_k], ".6g"),
            _join(base.correct[q, :top_k].astype(np.int64), "d"),
        ]
        if pair.reranked is not None:
            rr = pair.reranked
            rr_ids = rr.ids[q, :top_k]
            scores = np.array([]) if pair.rerank_scores is None else pair.rerank_scores[q]
            row += [
                _rank(rr.first_rank[q]),
                int(rr_ids[0]) if len(rr_ids) else -1,
                _metres(rr.top1_error[q]),
                _join(rr_ids, "d"),
                _join(rr.correct[q, :top_k].astype(np.int64), "d"),
                _join(scores[:top_k], ".6g"),
            ]
        out.append(row)
    return out


def _rank(first: int) -> str:
    return str(int(first) + 1) if first >= 0 else ""


def _metres(value: float) -> str:
    return f"{value:.3f}" if np.isfinite(value) else ""
