"""Losses against independent brute-force implementations written from their formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vinelpr.losses import (
    BatchHardContrastiveLoss,
    BatchHardTripletLoss,
    LazyQuadrupletLoss,
    LossError,
    Matryoshka,
    TruncatedSmoothAP,
    build_loss,
)


def _sigma(x: float, tau: float) -> float:
    t = min(max(x / tau, -50.0), 50.0)
    return 1.0 / (1.0 + math.exp(-t))


def _random_masks(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric masks from random 1-D "positions": positive if |dx| <= 1, negative if > 2.

    Gaps in between make ignored pairs; a far-away sample has no positive at all.
    """
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0, 8, n))
    x[-1] = 30.0  # isolated: no positive
    d = np.abs(x[:, None] - x[None, :])
    pos = (d <= 1.0) & ~np.eye(n, dtype=bool)
    neg = d > 2.0
    return pos, neg


def brute_force_tsap(e: torch.Tensor, pos: np.ndarray, neg: np.ndarray, tau: float, k: int):
    """METHOD.md section 4, one query and one positive at a time (float64 scalars)."""
    n = e.shape[0]
    s = [[-torch.sqrt(((e[i] - e[j]) ** 2).sum() + 0.0) for j in range(n)] for i in range(n)]
    sig = lambda x: torch.sigmoid(torch.clamp(x / tau, -50, 50))  # noqa: E731
    aps = []
    for q in range(n):
        positives = [j for j in range(n) if pos[q, j] and j != q]
        negatives = [j for j in range(n) if neg[q, j] and j != q]
        if not positives:
            continue
        chosen = sorted(positives, key=lambda j: -s[q][j].item())[:k]
        ratios = []
        for p in chosen:
            r_p = 1.0 + sum(sig(s[q][z] - s[q][p]) for z in positives if z != p)
            r_a = r_p + sum(sig(s[q][m] - s[q][p]) for m in negatives)
            ratios.append(r_p / r_a)
        aps.append(sum(ratios) / len(ratios))
    if not aps:
        return None
    return 1.0 - sum(aps) / len(aps)


@pytest.mark.parametrize("tau", [0.01, 0.3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tsap_matches_brute_force_value_and_gradient(tau: float, seed: int) -> None:
    n, k = 11, 4
    pos, neg = _random_masks(n, seed)
    counts = pos.sum(axis=1)
    assert (counts == 0).any() and ((counts > 0) & (counts < k)).any()  # the cases we need
    rng = np.random.default_rng(100 + seed)
    base = torch.tensor(rng.normal(size=(n, 6)) * 0.1, dtype=torch.float64)

    e1 = base.clone().requires_grad_(True)
    loss, stats = TruncatedSmoothAP(tau=tau, positives_per_query=k)(
        e1, torch.from_numpy(pos), torch.from_numpy(neg)
    )
    loss.backward()

    e2 = base.clone().requires_grad_(True)
    expected = brute_force_tsap(e2, pos, neg, tau, k)
    expected.backward()

    assert loss.item() == pytest.approx(expected.item(), abs=1e-12)
    assert torch.allclose(e1.grad, e2.grad, atol=1e-10)
    assert stats["queries"] == float((counts > 0).sum())
    assert stats["loss"] == pytest.approx(expected.item())


def test_tsap_hand_computed_example() -> None:
    # 1-D embeddings q=0, p=1, n=2; only query 0 has a positive (sample 1), sample 2 is
    # its negative. With tau=1: AP_0 = 1 / (1 + sigma(-2 - (-1))) = 1 / (1 + 1/(1+e)).
    e = torch.tensor([[0.0], [1.0], [2.0]], dtype=torch.float64)
    pos = torch.tensor([[0, 1, 0], [0, 0, 0], [0, 0, 0]], dtype=torch.bool)
    neg = torch.tensor([[0, 0, 1], [0, 0, 0], [0, 0, 0]], dtype=torch.bool)
    loss, stats = TruncatedSmoothAP(tau=1.0)(e, pos, neg)
    ap = 1.0 / (1.0 + 1.0 / (1.0 + math.e))
    assert loss.item() == pytest.approx(1.0 - ap, abs=1e-12)
    assert stats["queries"] == 1.0
    assert stats["recall_at_1"] == 1.0
    assert stats["best_positive_rank"] == 0.0


def test_tsap_only_k_closest_positives_are_averaged() -> None:
    # Query 0 with positives at distances 1, 2, 3 and a negative at 2.5. k = 2 averages
    # the ratios of the positives at 1 and 2 only; the positive at 3 still counts in r_P.
    e = torch.tensor([[0.0], [1.0], [2.0], [3.0], [2.5]], dtype=torch.float64)
    pos = torch.zeros(5, 5, dtype=torch.bool)
    neg = torch.zeros(5, 5, dtype=torch.bool)
    pos[0, 1:4] = True
    neg[0, 4] = True
    tau = 0.5
    loss, _ = TruncatedSmoothAP(tau=tau, positives_per_query=2)(e, pos, neg)
    s = {j: -abs(float(e[j, 0])) for j in range(5)}
    ratios = []
    for p in (1, 2):
        r_p = 1 + sum(_sigma(s[z] - s[p], tau) for z in (1, 2, 3) if z != p)
        ratios.append(r_p / (r_p + _sigma(s[4] - s[p], tau)))
    assert loss.item() == pytest.approx(1 - sum(ratios) / 2, abs=1e-12)


def test_tsap_without_any_positive_is_zero_and_differentiable() -> None:
    e = torch.randn(4, 3, requires_grad=True)
    neg = ~torch.eye(4, dtype=torch.bool)
    loss, stats = TruncatedSmoothAP()(e, torch.zeros(4, 4, dtype=torch.bool), neg)
    loss.backward()
    assert loss.item() == 0.0 and stats["queries"] == 0.0
    assert torch.equal(e.grad, torch.zeros_like(e))


def test_tsap_batch_smaller_than_k_and_diagonal_is_ignored() -> None:
    e = torch.randn(3, 4, dtype=torch.float64)
    pos = torch.tensor([[0, 1, 0], [1, 0, 0], [0, 0, 0]], dtype=torch.bool)
    neg = torch.tensor([[0, 0, 1], [0, 0, 1], [1, 1, 0]], dtype=torch.bool)
    loss, _ = TruncatedSmoothAP(tau=0.1, positives_per_query=8)(e, pos, neg)
    with_diagonal, _ = TruncatedSmoothAP(tau=0.1, positives_per_query=8)(
        e, pos | torch.eye(3, dtype=torch.bool), neg
    )
    expected = brute_force_tsap(e, pos.numpy(), neg.numpy(), 0.1, 8)
    assert loss.item() == pytest.approx(expected.item(), abs=1e-12)
    assert float(with_diagonal) == pytest.approx(loss.item(), abs=1e-12)


def test_tsap_active_fraction_follows_the_hardest_negative() -> None:
    # Two places 10 apart, two samples each (0.001 apart): every pair is easy.
    e = torch.tensor([[0.0], [0.001], [10.0], [10.001]])
    same = torch.tensor([0, 0, 1, 1])
    pos = (same[:, None] == same[None, :]) & ~torch.eye(4, dtype=torch.bool)
    neg = same[:, None] != same[None, :]
    _, easy = TruncatedSmoothAP()(e, pos, neg)
    _, hard = TruncatedSmoothAP()(e, neg, pos)
    assert easy["active_fraction"] == 0.0
    assert easy["recall_at_1"] == 1.0
    assert hard["active_fraction"] == 1.0  # "positives" 10 away, "negatives" 0.001 away
    assert hard["recall_at_1"] == 0.0


def test_masks_are_validated() -> None:
    e = torch.randn(3, 2)
    eye = torch.eye(3, dtype=torch.bool)
    both = torch.tensor([[0, 1, 0], [1, 0, 0], [0, 0, 0]], dtype=torch.bool)
    with pytest.raises(LossError, match="both positive and negative"):
        TruncatedSmoothAP()(e, both, both)
    with pytest.raises(LossError, match=r"positives_mask must be \(3, 3\)"):
        TruncatedSmoothAP()(e, torch.zeros(2, 2, dtype=torch.bool), eye)
    with pytest.raises(LossError, match="tau"):
        TruncatedSmoothAP(tau=0.0)


def test_matryoshka_weights_normalised_prefixes() -> None:
    rng = np.random.default_rng(3)
    pos, neg = _random_masks(10, 3)
    raw = rng.normal(size=(10, 12))
    e = torch.tensor(raw, requires_grad=True)
    base = TruncatedSmoothAP(tau=0.1)
    loss, stats = Matryoshka(base, dims=(4, 8, 12), weights=(1.0, 0.5, 0.25))(
        e, torch.from_numpy(pos), torch.from_numpy(neg)
    )
    expected = 0.0
    for dim, weight in ((4, 1.0), (8, 0.5), (12, 0.25)):
        prefix = raw[:, :dim] / np.linalg.norm(raw[:, :dim], axis=1, keepdims=True)
        value = brute_force_tsap(torch.tensor(prefix), pos, neg, 0.1, 4)
        assert stats[f"loss_{dim}"] == pytest.approx(float(value), abs=1e-10)
        expected += weight * float(value)
    assert loss.item() == pytest.approx(expected, abs=1e-10)
    assert stats["loss"] == pytest.approx(expected, abs=1e-10)
    assert stats["active_fraction"] == stats["active_fraction_12"]
    # normalisation: scaling a descriptor does not change the loss
    scaled, _ = Matryoshka(base, (4, 8, 12), (1.0, 0.5, 0.25))(
        e.detach() * torch.linspace(0.5, 3.0, 10, dtype=torch.float64)[:, None],
        torch.from_numpy(pos),
        torch.from_numpy(neg),
    )
    assert float(scaled) == pytest.approx(loss.item(), abs=1e-10)


def test_matryoshka_rejects_bad_prefixes() -> None:
    e = torch.randn(4, 8)
    masks = torch.zeros(4, 4, dtype=torch.bool), ~torch.eye(4, dtype=torch.bool)
    with pytest.raises(LossError, match="longer than the 8-d"):
        Matryoshka(TruncatedSmoothAP(), (4, 16), (1.0, 1.0))(e, *masks)
    with pytest.raises(LossError, match="increasing"):
        Matryoshka(TruncatedSmoothAP(), (8, 4), (1.0, 1.0))
    with pytest.raises(LossError, match="weights"):
        Matryoshka(TruncatedSmoothAP(), (4, 8), (1.0,))


def _distances(e: np.ndarray) -> np.ndarray:
    return np.sqrt(((e[:, None, :] - e[None, :, :]) ** 2).sum(axis=2))


def test_batch_hard_triplet_matches_brute_force() -> None:
    pos, neg = _random_masks(12, 5)
    e = np.random.default_rng(5).normal(size=(12, 3)) * 0.3
    d = _distances(e)
    terms = []
    for a in range(12):
        p = [j for j in range(12) if pos[a, j]]
        n = [j for j in range(12) if neg[a, j]]
        if p and n:
            terms.append(max(max(d[a, p]) - min(d[a, n]) + 0.2, 0.0))
    nonzero = [t for t in terms if t > 0]
    loss, stats = BatchHardTripletLoss(margin=0.2)(
        torch.tensor(e), torch.from_numpy(pos), torch.from_numpy(neg)
    )
    assert loss.item() == pytest.approx(np.mean(nonzero), abs=1e-12)
    assert stats["active_fraction"] == pytest.approx(len(nonzero) / len(terms))
    plain, _ = BatchHardTripletLoss(margin=0.2, average_nonzero=False)(
        torch.tensor(e), torch.from_numpy(pos), torch.from_numpy(neg)
    )
    assert float(plain) == pytest.approx(np.mean(terms), abs=1e-12)


def test_contrastive_matches_brute_force() -> None:
    pos, neg = _random_masks(10, 6)
    e = np.random.default_rng(6).normal(size=(10, 3)) * 0.3
    d = _distances(e)
    terms = [max(d[i, j] - 0.1, 0) for i in range(10) for j in range(10) if pos[i, j]]
    terms += [max(0.5 - d[i, j], 0) for i in range(10) for j in range(10) if neg[i, j]]
    loss, stats = BatchHardContrastiveLoss(
        pos_margin=0.1, neg_margin=0.5, hard_mining=False, average_nonzero=False
    )(torch.tensor(e), torch.from_numpy(pos), torch.from_numpy(neg))
    assert loss.item() == pytest.approx(np.mean(terms), abs=1e-12)
    assert stats["pairs"] == len(terms)
    hard_terms = []
    for i in range(10):
        if pos[i].any():
            hard_terms.append(max(d[i, pos[i]].max() - 0.1, 0))
    for i in range(10):
        if neg[i].any():
            hard_terms.append(max(0.5 - d[i, neg[i]].min(), 0))
    hard, _ = BatchHardContrastiveLoss(pos_margin=0.1, neg_margin=0.5, average_nonzero=False)(
        torch.tensor(e), torch.from_numpy(pos), torch.from_numpy(neg)
    )
    assert float(hard) == pytest.approx(np.mean(hard_terms), abs=1e-12)


def test_lazy_quadruplet_matches_brute_force() -> None:
    pos, neg = _random_masks(12, 7)
    e = np.random.default_rng(7).normal(size=(12, 3)) * 0.3
    d2 = _distances(e) ** 2
    per_query = []
    for q in range(12):
        p = [j for j in range(12) if pos[q, j]]
        n = [j for j in range(12) if neg[q, j]]
        if not p or not n:
            continue
        best = min(d2[q, p])
        first = max(max(0.5 + best - d2[q, m], 0) for m in n)
        other = min(n, key=lambda m: d2[q, m])
        ms = [m for m in n if neg[other, m]]
        second = max((max(0.2 + best - d2[other, m], 0) for m in ms), default=0.0)
        per_query.append(first + second)
    loss, stats = LazyQuadrupletLoss(alpha=0.5, beta=0.2)(
        torch.tensor(e), torch.from_numpy(pos), torch.from_numpy(neg)
    )
    assert loss.item() == pytest.approx(np.mean(per_query), abs=1e-12)
    assert stats["queries"] == len(per_query)


def test_build_loss_by_name() -> None:
    loss = build_loss("truncated_smooth_ap", {"tau": 0.05}, matryoshka=((2, 4), (1.0, 0.5)))
    assert isinstance(loss, Matryoshka) and loss.base.tau == 0.05
    assert isinstance(build_loss("triplet", {"margin": 0.3}), BatchHardTripletLoss)
    with pytest.raises(LossError, match="unknown loss"):
        build_loss("nope")
    with pytest.raises(LossError, match="triplet"):
        build_loss("triplet", {"bogus": 1})
