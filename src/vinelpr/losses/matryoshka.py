"""Matryoshka representation learning: one loss on nested prefixes of the descriptor.

``Matryoshka(base, dims=(64, 128, 192), weights=(1.0, 0.5, 0.25))`` applies ``base`` to
``normalize(e[:, :d])`` for every ``d`` in ``dims`` (each prefix L2-normalised) and
returns ``sum_d weight_d * base_loss_d`` (METHOD.md section 4).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch.nn.functional as F
from torch import Tensor, nn

from vinelpr.losses.base import LossError

__all__ = ["Matryoshka"]


class Matryoshka(nn.Module):
    """Weighted sum of ``base`` over L2-normalised descriptor prefixes.

    Stats: ``loss`` (the weighted sum), ``loss_<d>`` per prefix, and every other
    statistic of the base loss on the longest prefix (its ``active_fraction`` drives
    batch expansion, as the longest prefix is the descriptor used for retrieval);
    per-prefix ``active_fraction_<d>`` and ``recall_at_1_<d>`` when the base reports them.
    """

    def __init__(
        self,
        base: nn.Module,
        dims: Sequence[int] = (64, 128, 192),
        weights: Sequence[float] = (1.0, 0.5, 0.25),
    ) -> None:
        super().__init__()
        dims = [int(d) for d in dims]
        weights = [float(w) for w in weights]
        if not dims:
            raise LossError("Matryoshka needs at least one prefix length")
        if len(dims) != len(weights):
            raise LossError(f"{len(dims)} prefix lengths but {len(weights)} weights")
        if any(d < 1 for d in dims) or sorted(set(dims)) != dims:
            raise LossError(f"prefix lengths must be positive and increasing, got {dims}")
        if any(w < 0 for w in weights):
            raise LossError(f"weights must be >= 0, got {weights}")
        self.base = base
        self.dims = tuple(dims)
        self.weights = tuple(weights)

    def extra_repr(self) -> str:
        return f"dims={self.dims}, weights={self.weights}"

    def forward(
        self, embeddings: Tensor, positives_mask: Tensor, negatives_mask: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        if embeddings.dim() != 2:
            raise LossError(f"embeddings must be (B, D), got shape {tuple(embeddings.shape)}")
        if self.dims[-1] > embeddings.shape[1]:
            raise LossError(
                f"Matryoshka prefix {self.dims[-1]} is longer than the "
                f"{embeddings.shape[1]}-d descriptor"
            )
        total: Tensor | None = None
        stats: dict[str, float] = {}
        last: dict[str, float] = {}
        for dim, weight in zip(self.dims, self.weights, strict=True):
            prefix = F.normalize(embeddings[:, :dim], p=2.0, dim=1)
            loss, last = self.base(prefix, positives_mask, negatives_mask)
            total = weight * loss if total is None else total + weight * loss
            stats[f"loss_{dim}"] = float(last["loss"])
            for key in ("active_fraction", "recall_at_1"):
                if key in last:
                    stats[f"{key}_{dim}"] = float(last[key])
        assert total is not None
        merged = {key: value for key, value in last.items() if key != "loss"}
        merged.update(stats)
        merged["loss"] = float(total.detach())
        return total, merged
