"""Pair sampler invariants, batch expansion, masks and rank shares."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.datasets import TrainingPairs
from vinelpr.datasets.neighbours import find_neighbours
from vinelpr.training import PairBatchSampler, PairMasks, SamplerError, rank_share


def _line_pairs(n: int = 60, seed: int = 0, isolated: int = 3) -> TrainingPairs:
    """Scans on a line (two passes, 1 m apart along it), plus a few far-away scans."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([np.arange(n // 2), np.arange(n // 2) + 0.3]) + rng.normal(0, 0.05, n)
    xy = np.column_stack([x, np.zeros(n)])
    xy = np.vstack([xy, np.column_stack([1000.0 + 100 * np.arange(isolated), np.zeros(isolated)])])
    near = find_neighbours(xy, xy, 2.0)
    positives = [rows[rows != i] for i, rows in enumerate(near)]
    non_negatives = find_neighbours(xy, xy, 4.0)
    return TrainingPairs(positives, non_negatives, 2.0, 4.0)


def test_batches_are_pairs_of_positives_without_repeats() -> None:
    pairs = _line_pairs()
    sampler = PairBatchSampler(pairs.positives, batch_size=10, seed=3)
    plan = sampler.plan(epoch=0)
    anchors = []
    seen_fresh: set[int] = set()
    for batch in plan.batches:
        assert len(batch) % 2 == 0 and 4 <= len(batch) <= 10
        assert len(set(batch.tolist())) == len(batch)  # no scan twice in a batch
        for anchor, positive in batch.reshape(-1, 2).tolist():
            assert positive in pairs.positives[anchor].tolist()
            anchors.append(anchor)
            seen_fresh.add(anchor)
            seen_fresh.add(positive)
    assert len(anchors) == len(set(anchors))  # every anchor once per epoch
    with_positive = {i for i, p in enumerate(pairs.positives) if len(p)}
    assert len(with_positive - seen_fresh) == plan.dropped
    assert plan.without_positive == 3  # the isolated scans
    assert all(len(b) == 10 for b in plan.batches[:-1])
    assert plan.num_clouds == sum(len(b) for b in plan.batches)


def test_every_scan_with_a_positive_is_used_each_epoch() -> None:
    pairs = _line_pairs(n=80)
    sampler = PairBatchSampler(pairs.positives, batch_size=8, seed=1)
    for epoch in range(3):
        plan = sampler.plan(epoch)
        used = set(np.concatenate(plan.batches).tolist())
        missing = {i for i, p in enumerate(pairs.positives) if len(p)} - used
        assert len(missing) == plan.dropped <= 3  # at most a too-short last batch


def test_plans_are_deterministic_per_seed_and_epoch() -> None:
    pairs = _line_pairs()
    a = PairBatchSampler(pairs.positives, batch_size=8, seed=5)
    b = PairBatchSampler(pairs.positives, batch_size=8, seed=5)
    first, again = a.plan(2), b.plan(2)
    assert all(np.array_equal(x, y) for x, y in zip(first.batches, again.batches, strict=True))
    other = a.plan(3)
    assert not all(np.array_equal(x, y) for x, y in zip(first.batches, other.batches, strict=False))


def test_max_batches_limits_an_epoch() -> None:
    pairs = _line_pairs()
    plan = PairBatchSampler(pairs.positives, batch_size=8, max_batches=2, seed=0).plan(0)
    assert len(plan.batches) == 2


def test_batch_expansion_rate_threshold_and_limit() -> None:
    pairs = _line_pairs()
    sampler = PairBatchSampler(
        pairs.positives,
        batch_size=10,
        batch_size_limit=20,
        expansion_rate=1.4,
        expansion_threshold=0.7,
    )
    assert not sampler.update(0.7)  # at the threshold: keep
    assert not sampler.update(float("nan"))
    assert sampler.update(0.69) and sampler.batch_size == 14
    assert sampler.update(0.1) and sampler.batch_size == 19
    assert sampler.update(0.1) and sampler.batch_size == 20  # capped at the limit
    assert not sampler.update(0.0) and sampler.batch_size == 20
    assert max(len(b) for b in sampler.plan(0).batches) == 20
    fixed = PairBatchSampler(pairs.positives, batch_size=10)  # limit = batch size: off
    assert not fixed.update(0.0) and fixed.batch_size == 10


def test_sampler_state_round_trip() -> None:
    pairs = _line_pairs()
    sampler = PairBatchSampler(pairs.positives, batch_size=8, batch_size_limit=32, seed=2)
    sampler.update(0.0)
    restored = PairBatchSampler(pairs.positives, batch_size=8, batch_size_limit=32, seed=2)
    restored.load_state_dict(sampler.state_dict())
    assert restored.batch_size == sampler.batch_size == 11
    assert all(
        np.array_equal(x, y)
        for x, y in zip(restored.plan(4).batches, sampler.plan(4).batches, strict=True)
    )
    smaller = PairBatchSampler(pairs.positives[:-1], batch_size=8)
    with pytest.raises(SamplerError, match="scans"):
        smaller.load_state_dict(sampler.state_dict())


def test_sampler_rejects_bad_input() -> None:
    with pytest.raises(SamplerError, match="has a positive"):
        PairBatchSampler([np.array([], int)] * 4, batch_size=4)
    with pytest.raises(SamplerError, match="batch_size"):
        PairBatchSampler([np.array([1]), np.array([0])], batch_size=2)
    with pytest.raises(SamplerError, match="other scans"):
        PairBatchSampler([np.array([0]), np.array([0])], batch_size=4)


def test_masks_follow_the_gps_relations() -> None:
    pairs = _line_pairs()
    masks = PairMasks(pairs)
    batch = np.array([0, 1, 5, 30, 31, 61, 5])  # scan 5 twice, 61 isolated
    positives, negatives = masks(batch)
    for i, a in enumerate(batch.tolist()):
        for j, b in enumerate(batch.tolist()):
            same = a == b
            assert bool(positives[i, j]) == (not same and b in pairs.positives[a].tolist())
            assert bool(negatives[i, j]) == (not same and b not in pairs.non_negatives[a].tolist())
    assert not positives[2, 6] and not negatives[2, 6]  # a repeated scan is ignored


@pytest.mark.parametrize(("size", "world"), [(10, 2), (11, 3), (4, 4), (7, 1)])
def test_rank_shares_partition_the_batch(size: int, world: int) -> None:
    batch = np.arange(size)
    shares = [batch[rank_share(batch, r, world)] for r in range(world)]
    assert np.array_equal(np.concatenate(shares), batch)
    assert max(map(len, shares)) - min(map(len, shares)) <= 1
