"""Candidate mining and training of the re-ranking head."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from campaign_manifests import campaign_manifest
from synthetic_descriptors import place_descriptors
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

FAST = RerankTrainConfig(steps=400, batch_size=256, eval_every=50, progress=False)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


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


def reference_pairs(
    train: DescriptorSet, k: int, near: float, far: float | None, same_campaign: bool = True
) -> set[tuple]:
    """Dense brute force: top-k of every row among the other runs (of its campaign),
    labelled 1 within ``near``, 0 beyond (``far``: skip the band between)."""
    out = set()
    far = near if far is None else far
    d2 = ((train.descriptors[:, None].astype(float) - train.descriptors[None]) ** 2).sum(-1)
    campaign = np.array([r.rpartition("/")[0] for r in train.runs])
    for i in range(len(train)):
        allowed = train.runs != train.runs[i]
        if same_campaign:
            allowed &= campaign == campaign[i]
        others = np.flatnonzero(allowed)
        order = others[np.lexsort((others, d2[i, others]))][:k]
        for rank, j in enumerate(order):
            metres = float(np.linalg.norm(train.positions[i] - train.positions[j]))
            if metres <= near or metres > far:
                out.add((i, int(j), rank, float(metres <= near)))
    return out


def _tuples(pairs) -> set[tuple]:
    return set(
        zip(
            pairs.query.tolist(),
            pairs.candidate.tolist(),
            pairs.rank.tolist(),
            pairs.label.tolist(),
            strict=True,
        )
    )


def test_mining_matches_brute_force_and_labels_every_far_candidate_negative():
    train = lane_set([0.0, 0.6, -0.5], noise=0.3, length=60)
    pairs = mine_candidates(train, k=10)
    assert _tuples(pairs) == reference_pairs(train, 10, 5.0, None)
    assert not np.any(train.runs[pairs.query] == train.runs[pairs.candidate])
    metres = np.linalg.norm(train.positions[pairs.query] - train.positions[pairs.candidate], axis=1)
    np.testing.assert_allclose(pairs.metres, metres)
    assert np.all((pairs.label == 1) == (metres <= 5.0))
    # the 5-13 m band is labelled (negative), not skipped: it is a third of a test top-K
    assert np.any((metres > 5.0) & (metres <= 13.0))
    assert len(pairs) == 3 * 60 * 10 and pairs.num_skipped == 0
    expected = np.linalg.norm(
        train.descriptors[pairs.query].astype(float) - train.descriptors[pairs.candidate], axis=1
    )
    np.testing.assert_allclose(pairs.distance, expected, rtol=1e-6)
    balance = pairs.class_balance()
    assert balance["positives"] + balance["negatives"] == len(pairs) > 0
    assert balance["positives"] > 0 and balance["negatives"] > 0


def test_mining_skip_band_is_an_option():
    train = lane_set([0.0, 0.6, -0.5], noise=0.3, length=60)
    pairs = mine_candidates(train, k=10, negative_radius=13.0)
    assert _tuples(pairs) == reference_pairs(train, 10, 5.0, 13.0)
    metres = pairs.metres
    assert not np.any((metres > 5.0) & (metres <= 13.0))
    assert len(pairs) + pairs.num_skipped == 3 * 60 * 10 and pairs.num_skipped > 0


def campaign_set() -> DescriptorSet:
    """Two campaigns (two runs each) on the same lane: an ideal cross-campaign confuser."""
    base = lane_set([0.0, 0.6, -0.5, 0.3], noise=0.3, length=30)
    runs = np.array(
        ["tv/site/02/run1"] * 30
        + ["tv/site/02/run3"] * 30
        + ["tv/site/05/run1"] * 30
        + ["tv/site/05/run3"] * 30
    )
    return DescriptorSet.from_arrays(base.descriptors, base.positions, runs=runs)


def test_mining_stays_within_the_campaign_unless_asked():
    train = campaign_set()
    campaign = np.array([r.rpartition("/")[0] for r in train.runs])
    pairs = mine_candidates(train, k=6)
    assert _tuples(pairs) == reference_pairs(train, 6, 5.0, None)
    assert np.all(campaign[pairs.query] == campaign[pairs.candidate])
    wide = mine_candidates(train, k=6, across_campaigns=True)
    assert _tuples(wide) == reference_pairs(train, 6, 5.0, None, same_campaign=False)
    assert np.any(campaign[wide.query] != campaign[wide.candidate])


def test_mining_against_a_separate_database():
    train = campaign_set()
    queries = train.select(np.arange(0, 120, 2))
    pairs = mine_candidates(queries, train, k=5)
    assert pairs.query.max() < len(queries) and pairs.candidate.max() < len(train)
    assert np.all(queries.runs[pairs.query] != train.runs[pairs.candidate])
    assert pairs.query_descriptors is queries.descriptors
    assert pairs.database_descriptors is train.descriptors


def test_mining_radii_and_run_checks():
    train = lane_set([0.0, 0.5], noise=0.3, length=40)
    wide = mine_candidates(train, k=8, positive_radius=2.0, negative_radius=3.0)
    assert got_labels_follow(wide, train, 2.0, 3.0)
    with pytest.raises(RetrievalError, match="own run"):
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
    head, report = train_head(mine_candidates(train, k=40), inputs=inputs, config=FAST)
    test_pairs = mine_candidates(held_out, k=40)
    with torch.no_grad():
        desc = torch.from_numpy(held_out.descriptors)
        logits = head(desc[test_pairs.query], desc[test_pairs.candidate]).numpy()
    assert roc_auc(logits, test_pairs.label) > 0.95
    assert report.steps == list(range(50, 401, 50)) and report.steps_run == 400
    assert len(report.losses) == 8 and report.losses[-1] < report.losses[0]
    assert report.class_balance["positives"] > 0 and report.train_auc > 0.95
    assert head.training_info["class_balance"] == report.class_balance


def test_training_is_seeded_and_leaves_the_global_rng_alone():
    train = lane_set([0.0, 0.5], length=40)
    pairs = mine_candidates(train, k=10)
    config = RerankTrainConfig(steps=20, batch_size=64, seed=7, progress=False)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    first, _ = train_head(pairs, config=config)
    assert torch.rand(1) == before
    second, _ = train_head(pairs, config=config)
    other, _ = train_head(pairs, config=replace(config, seed=8))
    for a, b in zip(first.parameters(), second.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    pairs_of = zip(first.parameters(), other.parameters(), strict=True)
    assert any(not torch.equal(a, c) for a, c in pairs_of)


def test_balanced_loss_weights_positives():
    train = lane_set([0.0, 0.5], length=40)
    pairs = mine_candidates(train, k=10)
    config = RerankTrainConfig(steps=1, balance=True, progress=False)
    _, report = train_head(pairs, config=config)
    assert report.pos_weight == pytest.approx(pairs.negatives / pairs.positives)
    with pytest.raises(RetrievalError, match="both classes"):
        train_head(mine_candidates(train, k=10, negative_radius=1e6), config=config)


def lane_manifest() -> Manifest:
    """Campaign "05": run1 and run3 (training / database) and run2 (queries) on one lane."""
    offsets = {"run1": 0.0, "run2": 0.6, "run3": -0.5}
    runs = np.repeat(list(offsets), 70)
    x = np.tile(np.arange(70.0), 3) + np.repeat([0.0, 0.3, 0.6], 70)
    return campaign_manifest(runs, x, np.array([offsets[r] for r in runs]))


def test_train_from_manifest_then_evaluate():
    manifest = lane_manifest()
    local = manifest.positions() - manifest.positions().min(axis=0)
    descriptors = place_descriptors(local, dim=16, length_scale=6.0, noise=0.15)
    train = tempo_vine_train(manifest)
    head, report = train_rerank_head(manifest, descriptors, train, train, k=25, config=FAST)
    # without validation queries, blocks of the training queries validate: 140 = 100 + 40
    assert report.class_balance["queries"] + report.validation_balance["queries"] == 140
    assert report.validation_balance["queries"] == 40
    np.testing.assert_array_equal(head.training_query_keys, np.unique(scan_keys(train)))
    result = evaluate_protocol(
        manifest, descriptors, tempo_vine_test_pairs(manifest), rerank_head=head
    )
    assert result.pairs[0].reranked.result.num_queries == 70
    assert result.rerank_info["inputs"] == ["q", "d"]
    leaking = [type(p)(p.name, p.database, train) for p in tempo_vine_test_pairs(manifest)]
    with pytest.raises(RetrievalError, match="trained on 140"):
        evaluate_protocol(manifest, descriptors, leaking, rerank_head=head)
