"""Recall@N curves, with and without re-ranking."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vinelpr.utils import atomic_path

if TYPE_CHECKING:
    from vinelpr.retrieval.results import EvaluationResult

__all__ = ["evaluation_curves", "plot_evaluation_recall", "plot_recall_curves"]


def plot_recall_curves(
    curves: Mapping[str, Sequence[float] | np.ndarray],
    path: str | Path,
    title: str = "Recall@N",
    dashed: Sequence[str] = (),
) -> Path:
    """Save Recall@N (percent, N = 1..len) curves, one per label; labels in ``dashed``
    are drawn dashed and thin (e.g. per-pair curves behind their mean)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6.4, 4.4), constrained_layout=True)
    longest = 1
    for label, values in curves.items():
        curve = np.asarray(values, dtype=np.float64)
        n = np.arange(1, len(curve) + 1)
        longest = max(longest, len(curve))
        thin = label in dashed
        axes.plot(
            n,
            curve,
            linestyle="--" if thin else "-",
            linewidth=0.9 if thin else 2.0,
            marker=None if thin else "o",
            markersize=3,
            label=label,
        )
    axes.set(xlabel="N (top-N candidates)", ylabel="Recall@N (%)", ylim=(0, 100.5))
    axes.set_xlim(1, longest)
    axes.grid(True, alpha=0.3)
    axes.set_title(title)
    if curves:
        axes.legend(loc="lower right", fontsize=8)
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=120, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target


def evaluation_curves(
    result: EvaluationResult, per_pair: bool = True
) -> tuple[dict[str, np.ndarray], list[str]]:
    """Curves of an evaluation: the mean without (and with) re-ranking, and per pair.

    Returns ``(curves, dashed_labels)`` for :func:`plot_recall_curves`.
    """
    curves: dict[str, np.ndarray] = {}
    dashed: list[str] = []
    if per_pair and len(result.pairs) > 1:
        for pair in result.pairs:
            label = f"{pair.name} ({pair.baseline.result.num_queries} q)"
            curves[label] = pair.baseline.result.recall
            dashed.append(label)
    base = result.mean(reranked=False)
    curves[f"mean, no re-ranking ({base.num_queries} queries)"] = base.recall
    if result.reranked:
        rr = result.mean(reranked=True)
        curves[f"mean, re-ranked top {result.rerank_k}"] = rr.recall
    return curves, dashed


def plot_evaluation_recall(result: EvaluationResult, path: str | Path, title: str = "") -> Path:
    """Save the Recall@N curves of an :class:`EvaluationResult`."""
    curves, dashed = evaluation_curves(result)
    heading = title or f"Recall@N (true match within {result.radius:g} m)"
    return plot_recall_curves(curves, path, title=heading, dashed=dashed)
