"""Query trajectories coloured by whether the top-1 retrieved place is correct."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vinelpr.utils import atomic_path

if TYPE_CHECKING:
    from vinelpr.retrieval.results import PairEvaluation

__all__ = ["plot_pair_trajectory", "plot_trajectory_matches"]

CORRECT_COLOUR = "#2ca02c"
WRONG_COLOUR = "#d62728"
SKIPPED_COLOUR = "#7f7f7f"


def plot_trajectory_matches(
    query_xy: np.ndarray,
    correct: np.ndarray,
    path: str | Path,
    *,
    evaluated: np.ndarray | None = None,
    database_xy: np.ndarray | None = None,
    top1_xy: np.ndarray | None = None,
    title: str = "top-1 retrieval along the query trajectory",
) -> Path:
    """Save a map of the queries, green where the top-1 is a true match, red where not,
    grey where the query has no true match (skipped); the database trajectory is drawn
    faintly and, with ``top1_xy``, wrong matches are joined to the place retrieved."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    xy = np.asarray(query_xy, dtype=np.float64).reshape(-1, 2)
    good = np.asarray(correct, dtype=bool).reshape(-1)
    used = np.ones(len(xy), bool) if evaluated is None else np.asarray(evaluated, bool)
    origin = xy.min(axis=0) if len(xy) else np.zeros(2)
    figure, axes = plt.subplots(figsize=(7, 6), constrained_layout=True)
    if database_xy is not None and len(database_xy):
        db = np.asarray(database_xy, dtype=np.float64) - origin
        axes.scatter(*db.T, s=4, c="#c7c7c7", linewidths=0, label=f"database ({len(db)})")
    local = xy - origin
    wrong = used & ~good
    if top1_xy is not None and wrong.any():
        targets = np.asarray(top1_xy, dtype=np.float64)[wrong] - origin
        finite = np.all(np.isfinite(targets), axis=1)
        for start, end in zip(local[wrong][finite], targets[finite], strict=True):
            axes.plot(*np.stack([start, end]).T, color=WRONG_COLOUR, alpha=0.25, linewidth=0.6)
    hits = used & good
    for mask, colour, name in (
        (~used, SKIPPED_COLOUR, "no true match (skipped)"),
        (wrong, WRONG_COLOUR, "top-1 wrong"),
        (hits, CORRECT_COLOUR, "top-1 correct"),
    ):
        if mask.any():
            axes.scatter(*local[mask].T, s=9, c=colour, linewidths=0, label=f"{name}: {mask.sum()}")
    axes.set(xlabel="easting - min (m)", ylabel="northing - min (m)")
    axes.set_aspect("equal", adjustable="datalim")
    share = 100.0 * hits.sum() / used.sum() if used.any() else float("nan")
    axes.set_title(f"{title}\nRecall@1 {share:.1f}% of {int(used.sum())} evaluated queries")
    axes.legend(loc="best", fontsize=8, markerscale=2)
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=120, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target


def plot_pair_trajectory(
    pair: PairEvaluation, path: str | Path, reranked: bool | None = None
) -> Path:
    """Trajectory map of one evaluated pair (re-ranked top-1 when available, by default)."""
    use = pair.reranked if (reranked is None or reranked) and pair.reranked else pair.baseline
    top1 = use.ids[:, 0] if use.ids.shape[1] else np.full(len(pair.queries), -1)
    top1_xy = np.full((len(top1), 2), np.nan)
    found = top1 >= 0
    top1_xy[found] = pair.database.positions[top1[found]]
    label = "re-ranked" if use is pair.reranked and pair.reranked is not None else "retrieval"
    return plot_trajectory_matches(
        pair.queries.positions,
        use.first_rank == 0,
        path,
        evaluated=use.evaluated,
        database_xy=pair.database.positions,
        top1_xy=top1_xy,
        title=f"{pair.name}: top-1 {label}",
    )
