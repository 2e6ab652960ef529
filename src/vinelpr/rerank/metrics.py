"""Binary classification metrics of the re-ranking head."""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

from vinelpr.retrieval.errors import RetrievalError

__all__ = ["roc_auc"]


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties 1/2."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1) > 0.5
    if s.shape != y.shape:
        raise RetrievalError(f"scores {s.shape} and labels {y.shape} differ in length")
    positives, negatives = int(y.sum()), int((~y).sum())
    if positives == 0 or negatives == 0:
        raise RetrievalError("ROC AUC needs both positive and negative labels")
    ranks = rankdata(s)  # average ranks for ties
    return float((ranks[y].sum() - positives * (positives + 1) / 2) / (positives * negatives))
