"""Training candidates for the re-ranking head, mined with the frozen backbone.

Every training query retrieves its top-K from the training database made of the *other*
runs (never its own run, which would hand it trivially near scans of the same drive).
A candidate is labelled 1 within ``positive_radius`` metres, 0 beyond
``negative_radius``; candidates in between are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import IndexConfig, build_index
from vinelpr.retrieval.sets import DescriptorSet

__all__ = [
    "DEFAULT_K",
    "NEGATIVE_RADIUS",
    "POSITIVE_RADIUS",
    "CandidatePairs",
    "mine_candidates",
]

DEFAULT_K = 25
POSITIVE_RADIUS = 5.0
NEGATIVE_RADIUS = 13.0


@dataclass(frozen=True)
class CandidatePairs:
    """Labelled (query, candidate) pairs; indices refer to the mined :class:`DescriptorSet`.

    ``rank`` is the candidate's 0-based place in the query's top-K, ``metres`` its GPS
    distance to the query and ``label`` 1.0 (same place) or 0.0 (other place).
    """

    query: np.ndarray
    candidate: np.ndarray
    rank: np.ndarray
    metres: np.ndarray
    label: np.ndarray
    num_queries: int
    num_skipped: int
    k: int
    positive_radius: float
    negative_radius: float
    queries_with_positive: int

    def __len__(self) -> int:
        return len(self.label)

    @property
    def positives(self) -> int:
        """Number of pairs labelled 1."""
        return int((self.label > 0.5).sum())

    @property
    def negatives(self) -> int:
        """Number of pairs labelled 0."""
        return len(self) - self.positives

    def class_balance(self) -> dict[str, Any]:
        """Counts and shares of the labels, and of the skipped in-between candidates."""
        total = len(self)
        return {
            "pairs": total,
            "positives": self.positives,
            "negatives": self.negatives,
            "positive_fraction": self.positives / total if total else float("nan"),
            "skipped_between_radii": self.num_skipped,
            "queries": self.num_queries,
            "queries_with_positive": self.queries_with_positive,
            "k": self.k,
        }


def mine_candidates(
    train: DescriptorSet,
    k: int = DEFAULT_K,
    positive_radius: float = POSITIVE_RADIUS,
    negative_radius: float = NEGATIVE_RADIUS,
    index: IndexConfig | str | None = None,
) -> CandidatePairs:
    """Top-``k`` candidates of every row of ``train`` among the rows of other runs.

    ``train.runs`` identifies the run of each row (``DescriptorSet.from_manifest`` fills
    it from dataset/site/campaign/run); at least two runs are needed.
    """
    if int(k) < 1:
        raise RetrievalError(f"k must be >= 1, got {k}")
    if not 0 <= positive_radius <= negative_radius:
        raise RetrievalError(
            f"need 0 <= positive_radius <= negative_radius, got {positive_radius}, "
            f"{negative_radius}"
        )
    runs, run_of_row = np.unique(train.runs, return_inverse=True)
    if len(runs) < 2:
        raise RetrievalError(
            f"mining needs training scans of at least two runs, got {runs.tolist()}: a query "
            "never retrieves from its own run"
        )
    parts_q, parts_c, parts_r = [], [], []
    for run in range(len(runs)):
        own = np.flatnonzero(run_of_row == run)
        others = np.flatnonzero(run_of_row != run)
        found = build_index(train.descriptors[others], index).search(train.descriptors[own], int(k))
        valid = found.ids >= 0
        rows, ranks = np.nonzero(valid)
        parts_q.append(own[rows])
        parts_c.append(others[found.ids[rows, ranks]])
        parts_r.append(ranks)
    query = np.concatenate(parts_q).astype(np.int64)
    candidate = np.concatenate(parts_c).astype(np.int64)
    rank = np.concatenate(parts_r).astype(np.int64)
    metres = np.linalg.norm(train.positions[query] - train.positions[candidate], axis=1)
    positive = metres <= positive_radius
    keep = positive | (metres > negative_radius)
    with_positive = len(np.unique(query[positive]))
    order = np.lexsort((rank[keep], query[keep]))
    return CandidatePairs(
        query=query[keep][order],
        candidate=candidate[keep][order],
        rank=rank[keep][order],
        metres=metres[keep][order],
        label=positive[keep][order].astype(np.float32),
        num_queries=len(train),
        num_skipped=int((~keep).sum()),
        k=int(k),
        positive_radius=float(positive_radius),
        negative_radius=float(negative_radius),
        queries_with_positive=int(with_positive),
    )
