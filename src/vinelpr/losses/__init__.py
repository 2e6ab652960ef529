"""vinelpr.losses: metric-learning losses on in-batch positive / negative masks.

Every loss is called as ``loss(embeddings, positives_mask, negatives_mask)`` and returns
``(loss, stats)`` (see :mod:`vinelpr.losses.base`)::

    from vinelpr.losses import Matryoshka, TruncatedSmoothAP

    criterion = Matryoshka(TruncatedSmoothAP(tau=0.01, positives_per_query=4))
    loss, stats = criterion(embeddings, positives_mask, negatives_mask)
"""

from __future__ import annotations

from vinelpr.losses.base import LossError, check_masks, pairwise_distances
from vinelpr.losses.matryoshka import Matryoshka
from vinelpr.losses.metric import BatchHardContrastiveLoss, BatchHardTripletLoss, LazyQuadrupletLoss
from vinelpr.losses.registry import LOSSES, build_loss
from vinelpr.losses.smooth_ap import TruncatedSmoothAP, clamped_sigmoid

__all__ = [
    "LOSSES",
    "BatchHardContrastiveLoss",
    "BatchHardTripletLoss",
    "LazyQuadrupletLoss",
    "LossError",
    "Matryoshka",
    "TruncatedSmoothAP",
    "build_loss",
    "check_masks",
    "clamped_sigmoid",
    "pairwise_distances",
]
