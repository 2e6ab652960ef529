"""Losses by name, so configurations can name them."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from torch import nn

from vinelpr.losses.base import LossError
from vinelpr.losses.matryoshka import Matryoshka
from vinelpr.losses.metric import BatchHardContrastiveLoss, BatchHardTripletLoss, LazyQuadrupletLoss
from vinelpr.losses.smooth_ap import TruncatedSmoothAP

__all__ = ["LOSSES", "build_loss"]

#: Loss classes by configuration name.
LOSSES: dict[str, type[nn.Module]] = {
    "truncated_smooth_ap": TruncatedSmoothAP,
    "triplet": BatchHardTripletLoss,
    "contrastive": BatchHardContrastiveLoss,
    "lazy_quadruplet": LazyQuadrupletLoss,
}


def build_loss(
    name: str,
    options: dict[str, Any] | None = None,
    matryoshka: tuple[Sequence[int], Sequence[float]] | None = None,
) -> nn.Module:
    """The loss ``name`` built with ``options``, wrapped in :class:`Matryoshka` when
    ``matryoshka = (dims, weights)`` is given."""
    try:
        cls = LOSSES[name]
    except KeyError:
        raise LossError(f"unknown loss {name!r}; known losses: {', '.join(LOSSES)}") from None
    try:
        loss = cls(**(options or {}))
    except TypeError as exc:
        raise LossError(f"loss {name}: {exc}") from None
    if matryoshka is not None:
        dims, weights = matryoshka
        loss = Matryoshka(loss, dims, weights)
    return loss
