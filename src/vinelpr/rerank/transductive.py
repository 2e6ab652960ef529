"""A diagnostic, never a default: a re-ranking head fitted on the evaluated queries.

The paper trains its head "in inference time". One reading is a head fitted on the
labelled top-K lists of the very queries it is then scored on, labels taken from their
GPS. vinelpr never does that when it evaluates. This diagnostic measures what that
reading gives. The test queries of each (database, query) pair are split in space, at
the median along the longest axis of their positions: one half is *fitted*, with its
ground truth, and the other is *held out*. A held-out query that lies within ``guard``
metres of a fitted one is dropped, so the two zones are disjoint. The head is scored on
both halves, each against retrieval's own order. A gain on the fitted half that does
not carry over to the held-out half is fitting, not re-ranking.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.datasets.manifest import Manifest
from vinelpr.rerank.blend import blend_recall_at_1
from vinelpr.rerank.head import RerankHead
from vinelpr.rerank.mining import DEFAULT_K, POSITIVE_RADIUS, CandidatePairs, mine_candidates
from vinelpr.rerank.train import RerankTrainConfig, pair_logits, train_rerank_head
from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.sets import DescriptorSet

__all__ = ["TransductiveResult", "split_fitted_held", "transductive_diagnostic"]


@dataclass(frozen=True)
class TransductiveResult:
    """Recall@1 (percent, over the mined queries) of retrieval and of the head alone,
    on the fitted queries and on the held-out ones."""

    fitted_queries: int
    held_queries: int
    dropped_queries: int
    retrieval_fitted: float
    head_fitted: float
    retrieval_held: float
    head_held: float

    def summary(self) -> str:
        """A small table of the four figures."""
        return "\n".join(
            [
                "head fitted on evaluated queries (a diagnostic; never used by evaluate)",
                f"{'queries':<30}{'count':>7}{'retrieval R@1':>15}{'head R@1':>10}",
                f"{'fitted (their labels used)':<30}{self.fitted_queries:>7}"
                f"{self.retrieval_fitted:>15.2f}{self.head_fitted:>10.2f}",
                f"{'held out (disjoint zones)':<30}{self.held_queries:>7}"
                f"{self.retrieval_held:>15.2f}{self.head_held:>10.2f}",
                f"({self.dropped_queries} held-out queries dropped within the guard distance)",
            ]
        )


def split_fitted_held(queries: Manifest, guard: float) -> tuple[Manifest, Manifest, int]:
    """(fitted, held, dropped): the queries on one side of the median along the longest
    axis of their positions (the row direction in a vineyard block) are fitted, the
    others held out unless they lie within ``guard`` metres of a fitted query."""
    if guard < 0:
        raise RetrievalError(f"guard must be >= 0 m, got {guard}")
    xy = np.column_stack([queries.easting, queries.northing])
    if len(xy) < 2:
        raise RetrievalError(f"the diagnostic needs at least 2 queries, got {len(xy)}")
    centred = xy - xy.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    along = centred @ axis
    fitted = along <= np.median(along)
    held = ~fitted
    if held.any():
        nearest, _ = cKDTree(xy[fitted]).query(xy[held], k=1)
        held_rows = np.flatnonzero(held)
        held[held_rows[nearest <= guard]] = False
    dropped = int((~fitted).sum() - held.sum())
    return queries.select(fitted), queries.select(held), dropped


def _recalls(pairs: CandidatePairs, head: RerankHead, device: str) -> tuple[float, float]:
    """(retrieval R@1, head-alone R@1) over the mined queries of ``pairs``."""
    if len(pairs) == 0:
        return float("nan"), float("nan")
    logits = pair_logits(head, pairs, device=device)
    return (
        blend_recall_at_1(pairs, -pairs.distance, 0.0),
        blend_recall_at_1(pairs, logits, 0.0),
    )


def transductive_diagnostic(
    manifest: Manifest,
    descriptors: np.ndarray,
    queries: Manifest,
    database: Manifest,
    *,
    inputs: Sequence[str] = ("q", "d"),
    k: int = DEFAULT_K,
    positive_radius: float = POSITIVE_RADIUS,
    guard: float | None = None,
    config: RerankTrainConfig | None = None,
) -> TransductiveResult:
    """Fit a head on the first half of ``queries`` (against ``database``, labels from
    GPS) and score it, ordering by the head alone, on both halves.

    ``descriptors[i]`` belongs to ``manifest`` row ``i``; ``guard`` defaults to twice the
    positive radius (no held-out query shares a true match with a fitted one)."""
    guard = 2.0 * positive_radius if guard is None else float(guard)
    fitted, held, dropped = split_fitted_held(queries, guard)
    if not len(fitted) or not len(held):
        raise RetrievalError(
            f"the diagnostic needs fitted and held-out queries, got {len(fitted)} and {len(held)}"
        )
    settings = replace(config or RerankTrainConfig(), blend=False)
    head, _ = train_rerank_head(
        manifest,
        descriptors,
        fitted,
        database,
        inputs=inputs,
        k=k,
        positive_radius=positive_radius,
        across_campaigns=False,
        config=settings,
    )
    db = DescriptorSet.from_manifest(manifest, descriptors, database)
    scores = []
    for part in (fitted, held):
        pairs = mine_candidates(
            DescriptorSet.from_manifest(manifest, descriptors, part),
            db,
            k=k,
            positive_radius=positive_radius,
        )
        scores.append(_recalls(pairs, head, settings.device))
    return TransductiveResult(
        fitted_queries=len(fitted),
        held_queries=len(held),
        dropped_queries=dropped,
        retrieval_fitted=scores[0][0],
        head_fitted=scores[0][1],
        retrieval_held=scores[1][0],
        head_held=scores[1][1],
    )
