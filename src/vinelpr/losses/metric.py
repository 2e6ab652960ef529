"""Baseline metric-learning losses on in-batch masks: batch-hard triplet, contrastive and
PointNetVLAD's lazy quadruplet. Distances are Euclidean."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vinelpr.losses.base import LossError, check_masks, pairwise_distances, zero_loss

__all__ = ["BatchHardContrastiveLoss", "BatchHardTripletLoss", "LazyQuadrupletLoss"]


def _reduce(terms: Tensor, average_nonzero: bool) -> Tensor:
    """Mean of the terms, or of the non-zero terms only (pytorch-metric-learning's
    ``AvgNonZeroReducer``, which MinkLoc3D uses); zero when there is nothing to average."""
    if average_nonzero:
        terms = terms[terms > 0]
    return terms.mean() if terms.numel() else terms.sum() * 0.0


def _hardest(distances: Tensor, positives: Tensor, negatives: Tensor) -> tuple[Tensor, ...]:
    """Per anchor: farthest positive, nearest negative, and whether both exist."""
    far_pos = distances.masked_fill(~positives, -torch.inf).max(dim=1).values
    near_neg = distances.masked_fill(~negatives, torch.inf).min(dim=1).values
    valid = positives.any(dim=1) & negatives.any(dim=1)
    return far_pos, near_neg, valid


class BatchHardTripletLoss(nn.Module):
    """Batch-hard triplet loss: per anchor, its farthest positive and nearest negative,
    ``max(d_ap - d_an + margin, 0)``; anchors lacking either are skipped.

    Stats: ``loss``, ``triplets``, ``active_triplets``, ``active_fraction`` (non-zero
    triplets / triplets), ``mean_positive_distance``, ``mean_negative_distance``.
    """

    def __init__(self, margin: float = 0.2, average_nonzero: bool = True) -> None:
        super().__init__()
        if not margin > 0:
            raise LossError(f"triplet margin must be > 0, got {margin}")
        self.margin = float(margin)
        self.average_nonzero = bool(average_nonzero)

    def forward(
        self, embeddings: Tensor, positives_mask: Tensor, negatives_mask: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        positives, negatives = check_masks(embeddings, positives_mask, negatives_mask)
        distances = pairwise_distances(embeddings)
        far_pos, near_neg, valid = _hardest(distances, positives, negatives)
        if not bool(valid.any()):
            return zero_loss(embeddings), _empty_stats()
        terms = torch.relu(far_pos[valid] - near_neg[valid] + self.margin)
        loss = _reduce(terms, self.average_nonzero)
        active = int((terms > 0).sum())
        return loss, {
            "loss": float(loss.detach()),
            "triplets": float(terms.numel()),
            "active_triplets": float(active),
            "active_fraction": active / terms.numel(),
            "mean_positive_distance": float(far_pos[valid].detach().mean()),
            "mean_negative_distance": float(near_neg[valid].detach().mean()),
        }


class BatchHardContrastiveLoss(nn.Module):
    """Contrastive loss on each anchor's hardest pairs: ``max(d_ap - pos_margin, 0)`` for
    its farthest positive plus ``max(neg_margin - d_an, 0)`` for its nearest negative
    (MinkLoc3D's batch-hard contrastive variant); with ``hard_mining=False`` every
    positive and negative pair counts.

    Stats: ``loss``, ``pairs``, ``active_pairs``, ``active_fraction``.
    """

    def __init__(
        self,
        pos_margin: float = 0.0,
        neg_margin: float = 0.5,
        hard_mining: bool = True,
        average_nonzero: bool = True,
    ) -> None:
        super().__init__()
        if pos_margin < 0 or not neg_margin > pos_margin:
            raise LossError(
                f"contrastive margins need 0 <= pos_margin < neg_margin, got "
                f"{pos_margin}, {neg_margin}"
            )
        self.pos_margin = float(pos_margin)
        self.neg_margin = float(neg_margin)
        self.hard_mining = bool(hard_mining)
        self.average_nonzero = bool(average_nonzero)

    def forward(
        self, embeddings: Tensor, positives_mask: Tensor, negatives_mask: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        positives, negatives = check_masks(embeddings, positives_mask, negatives_mask)
        distances = pairwise_distances(embeddings)
        if self.hard_mining:
            far_pos, near_neg, _ = _hardest(distances, positives, negatives)
            pos_d = far_pos[positives.any(dim=1)]
            neg_d = near_neg[negatives.any(dim=1)]
        else:
            pos_d, neg_d = distances[positives], distances[negatives]
        if pos_d.numel() + neg_d.numel() == 0:
            return zero_loss(embeddings), _empty_stats()
        terms = torch.cat(
            [torch.relu(pos_d - self.pos_margin), torch.relu(self.neg_margin - neg_d)]
        )
        loss = _reduce(terms, self.average_nonzero)
        active = int((terms > 0).sum())
        return loss, {
            "loss": float(loss.detach()),
            "pairs": float(terms.numel()),
            "active_pairs": float(active),
            "active_fraction": active / terms.numel(),
        }


class LazyQuadrupletLoss(nn.Module):
    """PointNetVLAD's lazy quadruplet loss on in-batch masks, with squared distances:

    ``max_n [alpha + d2(q, p*) - d2(q, n)]_+ + max_m [beta + d2(q, p*) - d2(n*, m)]_+``

    where p* is the query's closest positive, n ranges over its negatives, n* is its
    nearest negative (the batch stand-in for PointNetVLAD's "other negative") and m over
    the query's negatives that are also negatives of n*. Queries without a positive or a
    negative are skipped; the second term is zero when no such m exists. The loss is
    the mean over queries.

    Stats: ``loss``, ``queries``, ``active_fraction`` (queries with a non-zero loss).
    """

    def __init__(self, alpha: float = 0.5, beta: float = 0.2) -> None:
        super().__init__()
        if not alpha > 0 or not beta > 0:
            raise LossError(f"quadruplet margins must be > 0, got {alpha}, {beta}")
        self.alpha = float(alpha)
        self.beta = float(beta)

    def forward(
        self, embeddings: Tensor, positives_mask: Tensor, negatives_mask: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        positives, negatives = check_masks(embeddings, positives_mask, negatives_mask)
        valid = positives.any(dim=1) & negatives.any(dim=1)
        if not bool(valid.any()):
            return zero_loss(embeddings), _empty_stats()
        squared = pairwise_distances(embeddings) ** 2
        best_pos = squared.masked_fill(~positives, torch.inf).min(dim=1).values
        best_pos = torch.where(valid, best_pos, torch.zeros_like(best_pos))
        first = torch.relu(self.alpha + best_pos.unsqueeze(1) - squared)
        first = first.masked_fill(~negatives, 0.0).max(dim=1).values
        other = squared.masked_fill(~negatives, torch.inf).argmin(dim=1)  # n* per query
        second_ok = negatives & negatives[other]  # m: negative of q and of n*
        second = torch.relu(self.beta + best_pos.unsqueeze(1) - squared[other])
        second = second.masked_fill(~second_ok, 0.0).max(dim=1).values
        per_query = (first + second)[valid]
        loss = per_query.mean()
        active = int((per_query > 0).sum())
        return loss, {
            "loss": float(loss.detach()),
            "queries": float(per_query.numel()),
            "active_fraction": active / per_query.numel(),
        }


def _empty_stats() -> dict[str, float]:
    return {"loss": 0.0, "active_fraction": 0.0}
