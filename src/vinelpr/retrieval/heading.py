"""Recall by driving direction: was the nearest database scan driven the same way?

Vineyard rows are driven both ways. TEMPO-VINE's run2 drives its last rows against
run1, and so does the simulator's. A descriptor that is not invariant to a half turn
finds those queries harder. :func:`recall_by_direction` splits a pair's evaluated
queries by the angle between a query's direction of travel and that of its nearest
database scan, and gives the Recall@1 of each group.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.retrieval.results import PairEvaluation

__all__ = ["OPPOSITE_DEG", "DirectionRecall", "recall_by_direction", "travel_headings"]

#: A query whose direction differs from its nearest database scan's by more than this
#: many degrees was driven the other way.
OPPOSITE_DEG = 90.0


def travel_headings(positions: np.ndarray, timestamps: np.ndarray, runs: np.ndarray) -> np.ndarray:
    """(N,) direction of travel in degrees (counter-clockwise from +x) of every scan,
    from the positions of its neighbours in time within its run (one-sided at a run's
    ends); NaN for a run of one scan or where the neighbours coincide."""
    xy = np.asarray(positions, dtype=np.float64)[:, :2]
    times = np.asarray(timestamps)
    labels = np.asarray(runs)
    out = np.full(len(xy), np.nan)
    for run in np.unique(labels):
        rows = np.flatnonzero(labels == run)
        rows = rows[np.argsort(times[rows], kind="stable")]
        if len(rows) < 2:
            continue
        step = np.gradient(xy[rows], axis=0)
        moving = np.hypot(step[:, 0], step[:, 1]) > 1e-9
        out[rows[moving]] = np.degrees(np.arctan2(step[moving, 1], step[moving, 0]))
    return out


@dataclass(frozen=True)
class DirectionRecall:
    """Evaluated queries and their Recall@1 (percent; NaN for no query), by whether the
    nearest database scan was driven the same way or the other way; ``unknown``: the
    evaluated queries whose direction (or their neighbour's) is undefined."""

    same_queries: int
    same_recall_at_1: float
    opposite_queries: int
    opposite_recall_at_1: float
    unknown: int

    def line(self) -> str:
        """One line for the evaluation output."""
        text = (
            "R@1 by direction of the nearest database scan: same way "
            f"{self.same_recall_at_1:.2f} ({self.same_queries} queries), other way "
            f"{self.opposite_recall_at_1:.2f} ({self.opposite_queries})"
        )
        return text + (f", {self.unknown} of unknown direction" if self.unknown else "")


def _share(hits: np.ndarray) -> float:
    return float(100.0 * hits.mean()) if len(hits) else float("nan")


def recall_by_direction(
    pairs: Sequence[PairEvaluation], reranked: bool = False, opposite_deg: float = OPPOSITE_DEG
) -> DirectionRecall:
    """Recall@1 of the evaluated queries of ``pairs`` (pooled), split by direction.

    ``reranked`` uses the re-ranked order where a pair has one."""
    same: list[np.ndarray] = []
    opposite: list[np.ndarray] = []
    unknown = 0
    for pair in pairs:
        db, queries = pair.database, pair.queries
        ranking = pair.reranked if reranked and pair.reranked is not None else pair.baseline
        evaluated = np.asarray(ranking.evaluated, dtype=bool)
        if not len(db) or not evaluated.any():
            continue
        query_heading = travel_headings(queries.positions, queries.timestamps, queries.runs)
        db_heading = travel_headings(db.positions, db.timestamps, db.runs)
        _, nearest = cKDTree(np.asarray(db.positions)[:, :2]).query(
            np.asarray(queries.positions)[:, :2], k=1
        )
        turn = np.abs((query_heading - db_heading[nearest] + 180.0) % 360.0 - 180.0)
        top1 = np.asarray(ranking.first_rank) == 0
        known = evaluated & np.isfinite(turn)
        unknown += int((evaluated & ~known).sum())
        away = known & (turn > opposite_deg)
        same.append(top1[known & ~away])
        opposite.append(top1[away])
    same_hits = np.concatenate(same) if same else np.zeros(0, bool)
    opposite_hits = np.concatenate(opposite) if opposite else np.zeros(0, bool)
    return DirectionRecall(
        same_queries=len(same_hits),
        same_recall_at_1=_share(same_hits),
        opposite_queries=len(opposite_hits),
        opposite_recall_at_1=_share(opposite_hits),
        unknown=unknown,
    )
