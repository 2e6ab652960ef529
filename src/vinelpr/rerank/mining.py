"""Training candidates for the re-ranking head, mined with the frozen backbone.

Mining mirrors the test: every query retrieves its top-K from a database made of the
*other* runs of its own campaign (never its own run, which would hand it trivially
near scans of the same drive; other campaigns join only with ``across_campaigns``).
A candidate within ``positive_radius`` metres is labelled 1, every other one 0: the
paper's negatives are all the false matches among the top K. ``negative_radius``
(optional) skips the candidates between the two radii instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vinelpr.rerank.geometry import pair_geometry
from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import IndexConfig, build_index
from vinelpr.retrieval.sets import DescriptorSet

__all__ = [
    "DEFAULT_K",
    "POSITIVE_RADIUS",
    "CandidatePairs",
    "campaign_of_runs",
    "mine_candidates",
]

DEFAULT_K = 25
POSITIVE_RADIUS = 5.0


@dataclass(frozen=True)
class CandidatePairs:
    """Labelled (query, candidate) pairs.

    ``query`` indexes ``query_descriptors`` (the mined queries), ``candidate`` indexes
    ``database_descriptors``; ``rank`` is the candidate's 0-based place in the query's
    top-K, ``metres`` its GPS distance to the query, ``distance`` its descriptor
    (Euclidean) distance and ``label`` 1.0 (same place) or 0.0 (other place). Pairs are
    sorted by query, then rank. ``geometry``: the pairs' Scan Context distances, when
    both descriptor sets carried Scan Context matrices (else None).
    """

    query: np.ndarray
    candidate: np.ndarray
    rank: np.ndarray
    metres: np.ndarray
    distance: np.ndarray
    label: np.ndarray
    query_descriptors: np.ndarray
    database_descriptors: np.ndarray
    num_queries: int
    num_skipped: int
    k: int
    positive_radius: float
    negative_radius: float | None
    queries_with_positive: int
    geometry: np.ndarray | None = None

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


def campaign_of_runs(runs: np.ndarray) -> np.ndarray:
    """The campaign part of run identities ``dataset/site/campaign/run`` (the text before
    the last ``/``; empty for identities without one)."""
    text = np.asarray(runs, dtype=np.str_)
    return np.array([value.rpartition("/")[0] for value in text.tolist()], dtype=np.str_)


def mine_candidates(
    queries: DescriptorSet,
    database: DescriptorSet | None = None,
    k: int = DEFAULT_K,
    positive_radius: float = POSITIVE_RADIUS,
    negative_radius: float | None = None,
    index: IndexConfig | str | None = None,
    *,
    across_campaigns: bool = False,
) -> CandidatePairs:
    """Top-``k`` candidates of every row of ``queries`` among the rows of ``database``
    (default: ``queries`` itself) that belong to another run of the same campaign.

    ``queries.runs`` / ``database.runs`` identify each row's run (``DescriptorSet.
    from_manifest`` fills them as dataset/site/campaign/run). ``across_campaigns``
    lets the other campaigns' runs join the database. When both sets carry Scan Context
    matrices (``DescriptorSet.geometry``), every pair gets its Scan Context distance
    (:func:`vinelpr.rerank.geometry.pair_geometry`).
    """
    database = queries if database is None else database
    if int(k) < 1:
        raise RetrievalError(f"k must be >= 1, got {k}")
    if positive_radius < 0 or (negative_radius is not None and negative_radius < positive_radius):
        raise RetrievalError(
            f"need 0 <= positive_radius <= negative_radius, got {positive_radius}, "
            f"{negative_radius}"
        )
    if queries.dim != database.dim:
        raise RetrievalError(
            f"query descriptors are {queries.dim}-d but database descriptors {database.dim}-d"
        )
    db_campaign = campaign_of_runs(database.runs)
    runs, run_of_row = np.unique(queries.runs, return_inverse=True)
    parts_q, parts_c, parts_r = [], [], []
    for run_index, run in enumerate(runs.tolist()):
        allowed = database.runs != run
        if not across_campaigns:
            allowed &= db_campaign == run.rpartition("/")[0]
        allowed_rows = np.flatnonzero(allowed)
        if len(allowed_rows) == 0:
            continue
        own = np.flatnonzero(run_of_row == run_index)
        built = build_index(database.descriptors[allowed_rows], index)
        found = built.search(queries.descriptors[own], min(int(k), len(allowed_rows)))
        rows, ranks = np.nonzero(found.ids >= 0)
        parts_q.append(own[rows])
        parts_c.append(allowed_rows[found.ids[rows, ranks]])
        parts_r.append(ranks)
    if not parts_q:
        scope = "any other run" if across_campaigns else "another run of the same campaign"
        raise RetrievalError(
            f"no database scans of {scope} for the {len(queries)} mining queries "
            f"(query runs {runs.tolist()}); a query never retrieves from its own run"
            + ("" if across_campaigns else "; let other campaigns join (across_campaigns)")
        )
    query = np.concatenate(parts_q).astype(np.int64)
    candidate = np.concatenate(parts_c).astype(np.int64)
    rank = np.concatenate(parts_r).astype(np.int64)
    metres = np.linalg.norm(queries.positions[query] - database.positions[candidate], axis=1)
    distance = np.linalg.norm(
        queries.descriptors[query].astype(np.float64)
        - database.descriptors[candidate].astype(np.float64),
        axis=1,
    )
    positive = metres <= positive_radius
    keep = np.ones(len(query), dtype=bool)
    if negative_radius is not None:
        keep = positive | (metres > negative_radius)
    order = np.lexsort((rank[keep], query[keep]))
    geometry = None
    if queries.geometry is not None and database.geometry is not None:
        chosen_q, chosen_c = query[keep][order], candidate[keep][order]
        geometry = pair_geometry(queries.geometry[chosen_q], database.geometry[chosen_c])
    return CandidatePairs(
        query=query[keep][order],
        candidate=candidate[keep][order],
        rank=rank[keep][order],
        metres=metres[keep][order],
        distance=distance[keep][order],
        label=positive[keep][order].astype(np.float32),
        query_descriptors=queries.descriptors,
        database_descriptors=database.descriptors,
        num_queries=len(queries),
        num_skipped=int((~keep).sum()),
        k=int(k),
        positive_radius=float(positive_radius),
        negative_radius=None if negative_radius is None else float(negative_radius),
        queries_with_positive=len(np.unique(query[positive])),
        geometry=geometry,
    )
