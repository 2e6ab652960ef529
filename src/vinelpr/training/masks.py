"""Positive / negative masks of a batch from the GPS neighbours of the training scans."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy import sparse

from vinelpr.datasets import TrainingPairs

__all__ = ["PairMasks"]


def _relation(rows: Sequence[np.ndarray], n: int) -> sparse.csr_matrix:
    lengths = np.array([len(r) for r in rows], dtype=np.int64)
    indptr = np.concatenate(([0], np.cumsum(lengths)))
    indices = np.concatenate(rows).astype(np.int64) if n and lengths.sum() else np.zeros(0, int)
    data = np.ones(len(indices), dtype=bool)
    return sparse.csr_matrix((data, indices, indptr), shape=(n, n))


class PairMasks:
    """(B, B) masks for any batch of scan indices.

    ``positives[i, j]``: scan j lies within the positive radius of scan i (never i
    itself); ``negatives[i, j]``: scan j lies beyond the negative radius; pairs in
    between, and a scan repeated in the batch, are neither.
    """

    def __init__(self, pairs: TrainingPairs) -> None:
        n = len(pairs)
        self.num_scans = n
        self._positives = _relation(pairs.positives, n)
        self._non_negatives = _relation(pairs.non_negatives, n)

    def __call__(self, indices: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Boolean tensors ``(positives_mask, negatives_mask)`` for the batch ``indices``."""
        index = np.asarray(indices, dtype=np.int64)
        positives = self._positives[index][:, index].toarray()
        near = self._non_negatives[index][:, index].toarray()
        same = index[:, None] == index[None, :]
        positives &= ~same
        negatives = ~(near | same)
        return torch.from_numpy(positives), torch.from_numpy(negatives)
