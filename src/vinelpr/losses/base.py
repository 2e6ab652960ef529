"""What every metric-learning loss shares: mask checks, pairwise distances, statistics.

A loss is called as ``loss(embeddings, positives_mask, negatives_mask)`` and returns
``(loss, stats)``: a scalar tensor with gradient and a dict of plain floats. The masks
are (B, B) booleans over the batch: ``positives_mask[i, j]`` when sample j is a positive
of query i, ``negatives_mask[i, j]`` when it is a negative; pairs that are neither are
ignored, and so is the diagonal (a sample is never its own positive or negative).

Every loss reports ``stats["active_fraction"]``, the fraction of its triplets (or
pairs) that still contribute to the loss; the pair sampler's batch expansion is
driven by it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from vinelpr.errors import VinelprError

__all__ = ["LossError", "check_masks", "pairwise_distances", "zero_loss"]


class LossError(VinelprError):
    """Embeddings and masks do not fit together, or a loss is misconfigured."""


def check_masks(
    embeddings: Tensor, positives_mask: Tensor, negatives_mask: Tensor
) -> tuple[Tensor, Tensor]:
    """Validated boolean (B, B) masks on the embeddings' device, diagonal cleared.

    Raises :class:`LossError` when the embeddings are not (B, D), the masks are not
    (B, B), or a pair is marked both positive and negative.
    """
    if embeddings.dim() != 2:
        raise LossError(f"embeddings must be (B, D), got shape {tuple(embeddings.shape)}")
    size = embeddings.shape[0]
    masks = []
    for name, mask in (("positives_mask", positives_mask), ("negatives_mask", negatives_mask)):
        mask = torch.as_tensor(mask, device=embeddings.device)
        if mask.shape != (size, size):
            raise LossError(f"{name} must be ({size}, {size}), got {tuple(mask.shape)}")
        mask = mask.bool()
        masks.append(mask & ~torch.eye(size, dtype=torch.bool, device=mask.device))
    positives, negatives = masks
    if bool((positives & negatives).any()):
        raise LossError("a pair is marked both positive and negative")
    return positives, negatives


def pairwise_distances(embeddings: Tensor) -> Tensor:
    """(B, B) Euclidean distances; the gradient at zero distance is zero, never NaN."""
    return torch.cdist(embeddings, embeddings)


def zero_loss(embeddings: Tensor) -> Tensor:
    """A zero that is still connected to the graph (for batches without any triplet)."""
    return embeddings.sum() * 0.0
