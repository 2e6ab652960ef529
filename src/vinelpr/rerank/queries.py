"""Which scans a re-ranking head mines its training and validation queries from.

At test time the queries are scans the backbone never trained on, searched against a
database it did train on. Two sources are offered:

- ``train`` (default): the backbone's own training scans as training queries, the
  validation-zone scans (never trained on) as validation queries, which stop the
  head's training and choose its blend with the retrieval distance.
- ``held_out``: only the scans of the backbone's validation zones. With two or more
  zones, alternate zones train and validate the head; a single zone is cut in two
  halves across its centre (west / east). Its queries are not memorised, but few: at
  demo scale 53 training and 53 validation queries, too few to train or to choose the
  blend, and it lowered R@1 where ``train`` kept it (docs/results).

Both search the training runs' scans as database (:func:`vinelpr.rerank.mine_candidates`
keeps each query to the other runs of its campaign).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.datasets.splits import zone_mask
from vinelpr.retrieval.errors import RetrievalError

if TYPE_CHECKING:
    from vinelpr.datasets.manifest import Manifest

__all__ = ["MINING_SOURCES", "HeadQueries", "head_queries"]

MINING_SOURCES: tuple[str, ...] = ("held_out", "train")


@dataclass(frozen=True)
class HeadQueries:
    """Training and validation queries of a head (rows of the same manifest)."""

    train: Manifest
    validation: Manifest
    note: str


def _zone_of_rows(xy: np.ndarray, centres: np.ndarray) -> np.ndarray:
    return cKDTree(centres).query(xy, k=1)[1].astype(np.int64)


def head_queries(
    scans: Manifest, zones: dict[str, Any] | None, source: str = "train"
) -> HeadQueries:
    """Split the training-run ``scans`` into the head's training and validation queries.

    ``zones``: the backbone's validation zones (``{"centres": [[x, y], ...], "radius":
    r}``, stored with the checkpoint); None when the backbone trained without them, in
    which case ``held_out`` is impossible and ``train`` has no validation queries.
    """

    if source not in MINING_SOURCES:
        raise RetrievalError(f"unknown mining source {source!r}; use one of {MINING_SOURCES}")
    centres = np.zeros((0, 2)) if zones is None else np.asarray(zones["centres"], float)
    radius = 0.0 if zones is None else float(zones["radius"])
    xy = scans.positions()
    inside = (
        zone_mask(xy, centres, radius)
        if len(centres) and radius > 0
        else np.zeros(len(scans), bool)
    )
    if source == "train":
        note = (
            f"mining: {int((~inside).sum())} backbone training scans as queries, "
            f"{int(inside.sum())} validation-zone scans validate"
        )
        return HeadQueries(scans.select(~inside), scans.select(inside), note)
    if not inside.any():
        raise RetrievalError(
            "mining from held-out scans needs the backbone's validation zones; this run "
            "trained without them (use the 'train' mining source)"
        )
    if len(centres) >= 2:
        part = _zone_of_rows(xy, centres) % 2
        how = f"alternate zones of {len(centres)}"
    else:
        part = (xy[:, 0] >= centres[0, 0]).astype(np.int64)
        how = "the west and east halves of its zone"
    first, second = inside & (part == 0), inside & (part == 1)
    note = (
        f"mining: {int(first.sum())} held-out scans train, {int(second.sum())} validate "
        f"({how}, radius {radius:.3g} m)"
    )
    return HeadQueries(scans.select(first), scans.select(second), note)
