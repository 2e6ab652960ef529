"""Truncated Smooth-AP (METHOD.md section 4; MinkLoc3Dv2's ranking loss).

Similarity is the negative Euclidean distance ``s_qz = -||e_q - e_z||``. For every
query q, its ``k`` most similar positives P_k(q) are taken (fewer when q has fewer).
For each of them, p:

- rank among the positives ``r_P(p) = 1 + sum_{z in P(q), z != p} sigma(s_qz - s_qp)``
  (all positives of q count, not only the k taken);
- rank among all ``r_A(p) = r_P(p) + sum_{n in N(q)} sigma(s_qn - s_qp)``;

with ``sigma(x) = 1 / (1 + exp(-x / tau))``, the argument ``x / tau`` clamped to
[-50, 50]. ``AP_q`` is the mean of ``r_P / r_A`` over the real positives taken;
queries without positives are dropped; ``loss = 1 - mean_q AP_q``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vinelpr.losses.base import LossError, check_masks, pairwise_distances, zero_loss

__all__ = ["TruncatedSmoothAP", "clamped_sigmoid"]

SIGMOID_CLAMP = 50.0


def clamped_sigmoid(x: Tensor, tau: float) -> Tensor:
    """``1 / (1 + exp(-x / tau))`` with ``x / tau`` clamped to +-50."""
    return torch.sigmoid(torch.clamp(x / tau, -SIGMOID_CLAMP, SIGMOID_CLAMP))


class TruncatedSmoothAP(nn.Module):
    """Truncated Smooth-AP over a batch; ``forward(embeddings, positives_mask,
    negatives_mask) -> (loss, stats)``.

    ``active_threshold``: a (query, positive) pair is *active* while its hardest negative
    still scores ``sigma(s_qn - s_qp) >= active_threshold``, i.e. the negative is within
    about ``tau * ln(1 / active_threshold)`` of outranking the positive and still moves
    the loss. ``stats["active_fraction"]`` is the fraction of active pairs among the real
    positives taken (the statistic batch expansion reads).

    Other stats: ``loss``, ``ap``, ``queries`` (with a positive), ``positives_per_query``,
    ``negatives_per_query``, ``best_positive_rank`` (mean number of negatives closer than
    the closest positive), ``recall_at_1`` (fraction of queries whose most similar
    non-ignored sample is a positive) and ``embedding_norm``.
    """

    def __init__(
        self, tau: float = 0.01, positives_per_query: int = 4, active_threshold: float = 0.01
    ) -> None:
        super().__init__()
        if not tau > 0:
            raise LossError(f"tau must be > 0, got {tau}")
        if positives_per_query < 1:
            raise LossError(f"positives_per_query must be >= 1, got {positives_per_query}")
        if not 0 < active_threshold < 1:
            raise LossError(f"active_threshold must be in (0, 1), got {active_threshold}")
        self.tau = float(tau)
        self.positives_per_query = int(positives_per_query)
        self.active_threshold = float(active_threshold)

    def extra_repr(self) -> str:
        return f"tau={self.tau}, positives_per_query={self.positives_per_query}"

    def forward(
        self, embeddings: Tensor, positives_mask: Tensor, negatives_mask: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        positives, negatives = check_masks(embeddings, positives_mask, negatives_mask)
        size = embeddings.shape[0]
        similarity = -pairwise_distances(embeddings)
        k = min(self.positives_per_query, size)

        masked = similarity.detach().masked_fill(~positives, -torch.inf)
        top_index = torch.topk(masked, k, dim=1, largest=True, sorted=True).indices  # (B, k)
        real = torch.gather(positives, 1, top_index)  # (B, k): a real positive, not padding
        s_qp = torch.gather(similarity, 1, top_index)  # (B, k)

        # sigma(s_qz - s_qp) for every query q, chosen positive p and sample z: (B, k, B)
        soft = clamped_sigmoid(similarity.unsqueeze(1) - s_qp.unsqueeze(2), self.tau)
        not_self = torch.ones_like(soft).scatter_(2, top_index.unsqueeze(2), 0.0)
        pos_weight = positives.unsqueeze(1).to(soft.dtype) * not_self
        neg_weight = negatives.unsqueeze(1).to(soft.dtype)
        rank_pos = 1.0 + (soft * pos_weight).sum(dim=2)
        rank_all = rank_pos + (soft * neg_weight).sum(dim=2)
        ratio = rank_pos / rank_all

        n_real = real.sum(dim=1)
        has_positive = n_real > 0
        if bool(has_positive.any()):
            ap_per_query = (ratio * real).sum(dim=1)[has_positive] / n_real[has_positive]
            ap = ap_per_query.mean()
            loss = 1.0 - ap
        else:
            ap = torch.zeros((), device=embeddings.device)
            loss = zero_loss(embeddings)

        stats = self._stats(similarity.detach(), positives, negatives, s_qp.detach(), real)
        stats.update(
            loss=float(loss.detach()),
            ap=float(ap.detach()) if bool(has_positive.any()) else float("nan"),
            embedding_norm=float(embeddings.detach().norm(dim=1).mean()),
        )
        return loss, stats

    def _stats(
        self,
        similarity: Tensor,
        positives: Tensor,
        negatives: Tensor,
        s_qp: Tensor,
        real: Tensor,
    ) -> dict[str, float]:
        has_positive = real.any(dim=1)
        queries = int(has_positive.sum())
        hardest_negative = similarity.masked_fill(~negatives, -torch.inf).max(dim=1).values
        hard_soft = clamped_sigmoid(hardest_negative.unsqueeze(1) - s_qp, self.tau)
        active = (hard_soft >= self.active_threshold) & real
        n_pairs = int(real.sum())
        best = s_qp[:, 0]
        closer = (negatives & (similarity > best.unsqueeze(1))).sum(dim=1).float()
        considered = positives | negatives
        nearest = similarity.masked_fill(~considered, -torch.inf).argmax(dim=1)
        top1_positive = positives.gather(1, nearest.unsqueeze(1)).squeeze(1)
        nan = float("nan")
        return {
            "queries": float(queries),
            "positives_per_query": float(positives.sum(dim=1).float().mean()),
            "negatives_per_query": float(negatives.sum(dim=1).float().mean()),
            "active_fraction": float(active.sum()) / n_pairs if n_pairs else 0.0,
            "best_positive_rank": float(closer[has_positive].mean()) if queries else nan,
            "recall_at_1": float(top1_positive[has_positive].float().mean()) if queries else nan,
        }
