"""Scoring localisations against GPS: success, precision-recall over the confidence, F1max.

As in LiDAR loop-closure evaluations: a query is a *positive prediction* at threshold
``t`` when its confidence is ``>= t``; it is *correct* when its estimate lies within
``radius`` metres of the true position; it is a *ground-truth positive* when the map
holds any scan within ``radius`` metres. Precision = correct positives / positives,
recall = correct positives / ground-truth positives, F1max = the best F1 over ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.utils import atomic_path

__all__ = [
    "SUCCESS_RADIUS",
    "EstimateScores",
    "PrecisionRecall",
    "plot_precision_recall",
    "precision_recall",
    "score_estimates",
]

SUCCESS_RADIUS = 5.0


@dataclass(frozen=True)
class EstimateScores:
    """Per query: position error (m), ``correct`` (error <= radius) and
    ``has_true_match`` (a map scan lies within radius of the truth)."""

    error: np.ndarray
    correct: np.ndarray
    has_true_match: np.ndarray


def score_estimates(
    estimates: np.ndarray,
    truth: np.ndarray,
    map_xy: np.ndarray,
    radius: float = SUCCESS_RADIUS,
) -> EstimateScores:
    """Errors and true-match flags of (N, 2) estimates against (N, 2) true positions."""
    est = np.asarray(estimates, dtype=np.float64).reshape(-1, 2)
    true = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    error = np.linalg.norm(est - true, axis=1)
    correct = np.isfinite(error) & (error <= radius)
    has_match = np.zeros(len(true), dtype=bool)
    finite = np.all(np.isfinite(true), axis=1)
    if len(map_xy) and finite.any():
        nearest, _ = cKDTree(np.asarray(map_xy, dtype=np.float64)).query(true[finite], k=1)
        has_match[finite] = nearest <= radius
    return EstimateScores(error=error, correct=correct, has_true_match=has_match)


@dataclass(frozen=True)
class PrecisionRecall:
    """Precision and recall at every distinct confidence threshold (descending)."""

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    f1: np.ndarray
    num_queries: int
    num_true_matches: int

    @property
    def f1_max(self) -> float:
        """Best F1 over the thresholds (NaN without ground-truth positives)."""
        return float(np.max(self.f1)) if len(self.f1) and self.num_true_matches else float("nan")

    @property
    def best_threshold(self) -> float:
        """Threshold of :attr:`f1_max` (the highest one on ties)."""
        if not len(self.f1) or not self.num_true_matches:
            return float("nan")
        return float(self.thresholds[int(np.argmax(self.f1))])

    def rows(self) -> list[dict[str, float]]:
        """One dict per threshold (for a CSV)."""
        return [
            {"threshold": float(t), "precision": float(p), "recall": float(r), "f1": float(f)}
            for t, p, r, f in zip(
                self.thresholds, self.precision, self.recall, self.f1, strict=True
            )
        ]


def precision_recall(
    confidence: np.ndarray, correct: np.ndarray, has_true_match: np.ndarray
) -> PrecisionRecall:
    """Precision-recall of thresholding ``confidence`` (see the module docstring)."""
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    good = np.asarray(correct, dtype=bool).reshape(-1)
    positives = int(np.asarray(has_true_match, dtype=bool).sum())
    order = np.argsort(-conf, kind="stable")
    conf, good = conf[order], good[order]
    predicted = np.arange(1, len(conf) + 1)
    hits = np.cumsum(good)
    # The last query of each run of equal confidence: all of them pass threshold conf.
    last = np.flatnonzero(np.append(conf[1:] != conf[:-1], True)) if len(conf) else np.zeros(0, int)
    precision = hits[last] / predicted[last]
    recall = hits[last] / positives if positives else np.full(len(last), np.nan)
    denom = precision + recall
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(denom > 0, 2 * precision * recall / np.where(denom > 0, denom, 1), 0.0)
    return PrecisionRecall(
        thresholds=conf[last],
        precision=precision.astype(np.float64),
        recall=np.asarray(recall, dtype=np.float64),
        f1=np.asarray(f1, dtype=np.float64),
        num_queries=len(conf),
        num_true_matches=positives,
    )


def plot_precision_recall(curve: PrecisionRecall, path: str | Path, title: str = "") -> Path:
    """Save the precision-recall curve with its F1max point."""
    import matplotlib  # deferred: matplotlib, only for the plots

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(5, 4.5), constrained_layout=True)
    if len(curve.thresholds):
        axes.plot(curve.recall, curve.precision, "-o", markersize=2, linewidth=1.2)
        if np.isfinite(curve.f1_max):
            best = int(np.argmax(curve.f1))
            axes.plot(
                curve.recall[best],
                curve.precision[best],
                "r*",
                markersize=10,
                label=f"F1max {curve.f1_max:.3f} at {curve.best_threshold:.3f}",
            )
            axes.legend(loc="lower left", fontsize=8)
    axes.set(xlabel="recall", ylabel="precision", xlim=(0, 1.02), ylim=(0, 1.02))
    axes.set_title(title or f"precision-recall over the confidence ({curve.num_queries} scans)")
    axes.grid(alpha=0.3)
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=120, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target
