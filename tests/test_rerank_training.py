"""Candidate mining and training of the re-ranking head."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from vinelpr.datasets import Manifest
from vinelpr.datasets.splits import tempo_vine_test_pairs, tempo_vine_train
from vinelpr.rerank import (
    RerankTrainConfig,
    mine_candidates,
    roc_auc,
    train_head,
    train_rerank_head,
)
from vinelpr.retrieval import DescriptorSet, RetrievalError, evaluate_protocol, scan_keys
from vinelpr.retrieval.synthetic import place_descriptors

FAST = RerankTrainConfig(epochs=25, batch_size=1024, progress=False)


@pytest.fixture(autouse=True)
def one_thread():
    """Small matrices: one torch thread is fastest and immune to a busy machine."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def lane_set(offsets, noise=0.1, noise_seed=1, length=80, dim=16) -> DescriptorSet:
    """Runs driven along one lane at the given lateral offsets (metres), 1 scan per metre."""
    xy = np.concatenate(
        [
            np.column_stack([np.arange(length) + 0.3 * i, np.full(length, o)])
            for i, o in enumerate(offsets)
        ]
    )
    runs = np.repeat([f"run{i + 1}" for i in range(len(offsets))], length)
    desc = place_descriptors(xy, dim=dim, length_scale=6.0, noise=noise, noise_seed=noise_seed)
    return DescriptorSet.from_arrays(desc, xy, runs=runs)


def reference_pairs(train: DescriptorSet, k: int, near: float, far: float) -> set[tuple]:
    """Dense brute force: top-k of every row among the other runs, labelled by the radii."""
    out = set()
    d2 = ((train.descriptors[:, None].astype(float) - train.descriptors[None]) ** 2).sum(-1)
    for i in range(len(train)):
        others = np.flatnonzero(train.runs != train.runs[i])
        order = others[np.lexsort((others, d2[i, others]))][:k]
        for rank, j in enumerate(order):
            metres = float(np.linalg.norm(train.positions[i] - train.positions[j]))
            if metres <= near or metres > far:
                out.add((i, int(j), rank, float(metres <= near)))
    return out


def test_mining_matches_brute_force_and_never_uses_the_own_run():
    train = lane_set([0.0, 0.6, -0.5], noise=0.3, length=60)
    pairs = mine_candidates(train, k=10)
    got = set(
        zip(
            pairs.query.tolist(),
            pairs.candidate.tolist(),
            pairs.rank.tolist(),
            pairs.label.tolist(),
            strict=True,
        )
    )
    assert got == reference_pairs(train, 10, 5.0, 13.0)
    assert not np.any(train.runs[pairs.query] == train.runs[pairs.candidate])
    metres = np.linalg.norm(train.positions[pairs.query] - train.positions[pairs.candidate], axis=1)
    np.testing.assert_allclose(pairs.metres, metres)
    assert np.all((pairs.label == 1) == (metres <= 5.0))
    assert not np.any((metres > 5.0) & (metres <= 13.0))
    assert len(pairs) + pairs.num_skipped == 3 * 60 * 10
    balance = pairs.class_balance()
    assert balance["positives"] + balance["negatives"] == len(pairs) > 0
    assert balance["positives"] > 0 and balance["negatives"] > 0


def test_mining_radii_and_run_checks():
    train = lane_set([0.0, 0.5], noise=0.3, length=40)
    wide = mine_candidates(train, k=8, positive_radius=2.0, negative_radius=3.0)
    assert got_labels_follow(wide, train, 2.0, 3.0)
    with pytest.raises(RetrievalError, match="at least two runs"):
        mine_candidates(train.select(train.runs == "run1"))
    with pytest.raises(RetrievalError, match="positive_radius"):
        mine_candidates(train, positive_radius=6.0, negative_radius=5.0)


def got_labels_follow(pairs, train, near, far) -> bool:
    metres = np.linalg.norm(train.positions[pairs.query] - train.positions[pairs.candidate], axis=1)
    return bool(
        np.all(np.where(metres <= near, pairs.label == 1, (pairs.label == 0) & (metres > far)))
    )


@pytest.mark.parametrize("inputs", [("q", "d"), ("q", "d", "q-d", "q*d")])
def test_head_learns_a_separable_problem(inputs):
    train = lane_set([0.0, 0.5, -0.5], noise_seed=1)
    held_out = lane_set([0.2, -0.3], noise_seed=2)
    head, report = train_head(mine_candidates(train, k=40), train, inputs=inputs, config=FAST)
    test_pairs = mine_candidates(held_out, k=40)
    with torch.no_grad():
        desc = torch.from_numpy(held_out.descriptors)
        logits = head(desc[test_pairs.query], desc[test_pairs.candidate]).numpy()
    assert roc_auc(logits, test_pairs.label) > 0.95
    assert len(report.losses) == 25 and report.losses[-1] < report.losses[0]
    assert report.class_balance["positives"] > 0 and report.train_auc > 0.95
    assert head.training_info["class_balance"] == report.class_balance


def test_training_is_seeded_and_leaves_the_global_rng_alone():
    train = lane_set([0.0, 0.5], length=40)
    pairs = mine_candidates(train, k=10)
    config = RerankTrainConfig(epochs=2, batch_size=64, seed=7, progress=False)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    first, _ = train_head(pairs, train, config=config)
    assert torch.rand(1) == before
    second, _ = train_head(pairs, train, config=config)
    other, _ = train_head(pairs, train, config=replace(config, seed=8))
    for a, b in zip(first.parameters(), second.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    pairs_of = zip(first.parameters(), other.parameters(), strict=True)
    assert any(not torch.equal(a, c) for a, c in pairs_of)


def test_balanced_loss_weights_positives():
    train = lane_set([0.0, 0.5], length=40)
    pairs = mine_candidates(train, k=10)
    config = RerankTrainConfig(epochs=1, balance=True, progress=False)
    _, report = train_head(pairs, train, config=config)
    assert report.pos_weight == pytest.approx(pairs.negatives / pairs.positives)
    with pytest.raises(RetrievalError, match="both classes"):
        train_head(mine_candidates(train, k=10, negative_radius=1e6), train, config=config)


def lane_manifest() -> Manifest:
    """Campaign "05": run1 and run3 (training / database) and run2 (queries) on one lane."""
    offsets = {"run1": 0.0, "run2": 0.6, "run3": -0.5}
    runs = np.repeat(list(offsets), 70)
    x = np.tile(np.arange(70.0), 3) + np.repeat([0.0, 0.3, 0.6], 70)
    return Manifest(
        dataset="tempo_vine",
        site="vineyard",
        campaign="05",
        date="",
        stage="flowering",
        run=runs,
        sensor="livox",
        timestamp=np.arange(210) * 10**8,
        path=[f"{r}/{i}.csv" for i, r in enumerate(runs)],
        easting=500_000.0 + x,
        northing=4_000_000.0 + np.array([offsets[r] for r in runs]),
        zone="32N",
        gps_status=4,
    )


def test_train_from_manifest_then_evaluate():
    manifest = lane_manifest()
    local = manifest.positions() - manifest.positions().min(axis=0)
    descriptors = place_descriptors(local, dim=16, length_scale=6.0, noise=0.15)
    train = tempo_vine_train(manifest)
    head, report = train_rerank_head(manifest, descriptors, train, k=25, config=FAST)
    assert report.class_balance["queries"] == len(train) == 140
    np.testing.assert_array_equal(head.training_query_keys, np.unique(scan_keys(train)))
    result = evaluate_protocol(
        manifest, descriptors, tempo_vine_test_pairs(manifest), rerank_head=head
    )
    assert result.pairs[0].reranked.result.num_queries == 70
    assert result.rerank_info["inputs"] == ["q", "d"]
    leaking = [type(p)(p.name, p.database, train) for p in tempo_vine_test_pairs(manifest)]
    with pytest.raises(RetrievalError, match="trained on 140"):
        evaluate_protocol(manifest, descriptors, leaking, rerank_head=head)
