"""The blend of head logits with retrieval distance, early stopping and the head's query
sources, against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from campaign_manifests import campaign_manifest
from synthetic_descriptors import place_descriptors
from vinelpr.datasets import Manifest
from vinelpr.rerank import (
    CandidatePairs,
    RerankHead,
    RerankTrainConfig,
    blend_recall_at_1,
    blended_scores,
    choose_blend,
    mine_candidates,
    train_head,
)
from vinelpr.rerank.queries import head_queries
from vinelpr.retrieval import DescriptorSet, RetrievalError, rerank_search
from vinelpr.retrieval.index import SearchResult


def hand_pairs() -> CandidatePairs:
    """Two queries, three candidates each (retrieval order = rank order).

    query 0: distances 1.0, 1.5, 3.0; the true match is rank 1
    query 1: distances 0.5, 2.5, 2.6; the true match is rank 0
    """
    return CandidatePairs(
        query=np.array([0, 0, 0, 1, 1, 1]),
        candidate=np.array([0, 1, 2, 3, 4, 5]),
        rank=np.array([0, 1, 2, 0, 1, 2]),
        metres=np.array([20.0, 1.0, 30.0, 2.0, 40.0, 50.0]),
        distance=np.array([1.0, 1.5, 3.0, 0.5, 2.5, 2.6]),
        label=np.array([0, 1, 0, 1, 0, 0], np.float32),
        query_descriptors=np.zeros((2, 4), np.float32),
        database_descriptors=np.zeros((6, 4), np.float32),
        num_queries=2,
        num_skipped=0,
        k=3,
        positive_radius=5.0,
        negative_radius=None,
        queries_with_positive=2,
    )


def test_blended_scores_by_hand():
    logits = np.array([[2.0, 3.0, 0.0]])
    distances = np.array([[1.0, 1.5, 3.0]])
    np.testing.assert_allclose(blended_scores(logits, distances, 0.0), logits)
    # beta 4: 2 - 0, 3 - 4 * 0.5, 0 - 4 * 2
    np.testing.assert_allclose(blended_scores(logits, distances, 4.0), [[2.0, 1.0, -8.0]])


def test_blend_recall_by_hand():
    pairs = hand_pairs()
    # the head prefers rank 1 for query 0 (right) and rank 1 for query 1 (wrong)
    logits = np.array([0.0, 1.0, -1.0, 0.0, 0.4, -1.0])
    assert blend_recall_at_1(pairs, logits, 0.0) == 50.0
    # beta 1: query 0 -> [0, 1 - 0.5, -1 - 2] keeps rank 1 (right);
    #         query 1 -> [0, 0.4 - 2, ...] goes back to rank 0 (right)
    assert blend_recall_at_1(pairs, logits, 1.0) == 100.0
    # beta 10: retrieval's order, rank 0 for both: query 0 wrong, query 1 right
    assert blend_recall_at_1(pairs, logits, 10.0) == 50.0
    assert blend_recall_at_1(pairs, -pairs.distance, 0.0) == 50.0


def test_choose_blend_takes_the_best_and_the_larger_weight_on_ties():
    pairs = hand_pairs()
    logits = np.array([0.0, 1.0, -1.0, 0.0, 0.4, -1.0])
    beta, table = choose_blend(pairs, logits, grid=[0.0, 0.5, 1.0, 10.0], min_evidence=0.0)
    # 0.5: query 0 -> [0, 0.75, ...] right; query 1 -> [0, 0.4 - 1.0] right: ties with 1.0
    # 0.0 fixes query 0 but breaks query 1: no gain over the reference (10.0)
    assert [recall for _, recall in table] == [50.0, 100.0, 100.0, 50.0]
    assert beta == 1.0
    # one fixed query, none broken: 1 - 0 is not more than 1 * sqrt(1), keep retrieval
    assert choose_blend(pairs, logits, grid=[0.0, 0.5, 1.0, 10.0])[0] == 10.0


def _two_candidate_pairs(kinds: str) -> tuple[CandidatePairs, np.ndarray]:
    """One query per letter, two candidates each (distances 1.0, 2.0). ``f``: rank 1 is
    the match and the head prefers it (the head fixes it); ``b``: rank 0 is the match
    but the head prefers rank 1 (breaks it); ``r``: rank 0 is the match and the head
    agrees; ``n``: neither candidate matches."""
    label = {"f": (0, 1), "b": (1, 0), "r": (1, 0), "n": (0, 0)}
    logit = {"f": (0.0, 5.0), "b": (0.0, 5.0), "r": (5.0, 0.0), "n": (0.0, 0.0)}
    n = len(kinds)
    pairs = CandidatePairs(
        query=np.repeat(np.arange(n), 2),
        candidate=np.arange(2 * n),
        rank=np.tile([0, 1], n),
        metres=np.array([m for c in kinds for m in (2.0 if label[c][0] else 30.0, 2.0)]),
        distance=np.tile([1.0, 2.0], n),
        label=np.array([v for c in kinds for v in label[c]], np.float32),
        query_descriptors=np.zeros((n, 4), np.float32),
        database_descriptors=np.zeros((2 * n, 4), np.float32),
        num_queries=n,
        num_skipped=0,
        k=2,
        positive_radius=5.0,
        negative_radius=None,
        queries_with_positive=sum(c != "n" for c in kinds),
    )
    return pairs, np.array([v for c in kinds for v in logit[c]])


def test_choose_blend_needs_paired_evidence_beyond_noise():
    # head alone (weight 0): fixes 3, breaks 1 -> 3 - 1 = 2, sqrt(3 + 1) = 2
    pairs, logits = _two_candidate_pairs("fffbrrrrrnn")
    beta, table = choose_blend(pairs, logits, grid=[0.0, 1e9])
    assert [w for w, _ in table] == [0.0, 1e9]
    assert [r for _, r in table] == pytest.approx([100.0 * 8 / 11, 100.0 * 6 / 11])
    assert beta == 1e9  # 2 is not more than 1 standard deviation (2): retrieval kept
    assert choose_blend(pairs, logits, grid=[0.0, 1e9], min_evidence=0.9)[0] == 0.0
    # fixes 5, breaks 1: 4 > sqrt(6) = 2.45
    pairs, logits = _two_candidate_pairs("fffffbrrrrrnn")
    assert choose_blend(pairs, logits, grid=[0.0, 1e9])[0] == 0.0
    with pytest.raises(RetrievalError):
        choose_blend(pairs, logits, grid=[0.0, 1e9], min_evidence=-1.0)


def test_head_scores_follow_the_blend_and_keep_retrieval_order_when_heavy():
    torch.manual_seed(0)
    head = RerankHead(descriptor_dim=4, hidden=(8,))
    rng = np.random.default_rng(0)
    queries = rng.normal(size=(3, 4)).astype(np.float32)
    candidates = rng.normal(size=(3, 5, 4)).astype(np.float32)
    logits = head.candidate_logits(queries, candidates)
    distances = np.linalg.norm(candidates.astype(float) - queries[:, None].astype(float), axis=-1)
    np.testing.assert_allclose(
        head.score_candidates(queries, candidates), 1 / (1 + np.exp(-logits))
    )
    head.blend_weight = 2.0
    expected = 1 / (1 + np.exp(-(logits - 2.0 * (distances - distances.min(1, keepdims=True)))))
    np.testing.assert_allclose(head.score_candidates(queries, candidates), expected, rtol=1e-9)
    # a very heavy blend re-orders the top-K back into retrieval order
    head.blend_weight = 1e6
    db = candidates.reshape(15, 4)
    ids = np.stack(
        [np.arange(5 * i, 5 * i + 5)[np.argsort(distances[i])] for i in range(3)]
    ).astype(np.int64)
    found = SearchResult(ids, np.sort(distances, axis=1).astype(np.float32))
    new, _ = rerank_search(found, queries, db, head, k=5)
    np.testing.assert_array_equal(new.ids, ids)
    with pytest.raises(RetrievalError, match="blend_weight"):
        RerankHead(descriptor_dim=4, blend_weight=-1.0)
    assert RerankHead.from_config({**head.config_dict()}).blend_weight == 1e6


def lane(offsets, seed, length=60, dim=16) -> DescriptorSet:
    xy = np.concatenate(
        [
            np.column_stack([np.arange(length) + 0.3 * i, np.full(length, o)])
            for i, o in enumerate(offsets)
        ]
    )
    runs = np.repeat([f"tv/site/05/run{i + 1}" for i in range(len(offsets))], length)
    desc = place_descriptors(xy, dim=dim, length_scale=6.0, noise=0.35, noise_seed=seed)
    return DescriptorSet.from_arrays(desc, xy, runs=runs)


def test_early_stopping_keeps_the_best_validation_step_and_chooses_the_blend():
    torch.set_num_threads(1)
    train = lane([0.0, 0.5, -0.5], seed=1)
    val = lane([0.2, -0.3], seed=2)
    config = RerankTrainConfig(
        steps=2000, batch_size=128, lr=3e-3, eval_every=20, patience=3, progress=False
    )
    head, report = train_head(
        mine_candidates(train, k=10), config=config, validation=mine_candidates(val, k=10)
    )
    assert len(report.validation_losses) == len(report.steps)
    assert report.best_step == report.steps[int(np.argmin(report.validation_losses))]
    assert report.steps_run < 2000  # stopped early
    assert report.steps_run == report.steps[-1]
    assert report.steps.index(report.best_step) == len(report.steps) - 1 - config.patience
    best = max(recall for _, recall in report.blend_table)
    assert report.validation_recall_blend == best
    assert report.validation_recall_blend >= report.validation_recall_retrieval
    assert head.blend_weight == report.blend_weight
    assert head.training_info["best_step"] == report.best_step


def zone_manifest() -> Manifest:
    """Training runs run1 and run3 of campaign 05 along y = 0, x = 0..59."""
    runs = np.repeat(["run1", "run3"], 60)
    x = np.tile(np.arange(60.0), 2)
    return campaign_manifest(runs, x, np.zeros(len(runs)))


def test_head_queries_from_held_out_zones_and_from_training_scans():
    scans = zone_manifest()
    origin = scans.positions()[0]
    zones = {"centres": [[origin[0] + 10, origin[1]], [origin[0] + 40, origin[1]]], "radius": 3.0}
    split = head_queries(scans, zones, "held_out")
    x = split.train.positions()[:, 0] - origin[0]
    assert sorted(set(x.tolist())) == [7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0]
    x = split.validation.positions()[:, 0] - origin[0]
    assert sorted(set(x.tolist())) == [37.0, 38.0, 39.0, 40.0, 41.0, 42.0, 43.0]
    assert len(split.train) == len(split.validation) == 14
    one = head_queries(scans, {"centres": zones["centres"][:1], "radius": 3.0}, "held_out")
    assert sorted(set((one.train.positions()[:, 0] - origin[0]).tolist())) == [7.0, 8.0, 9.0]
    assert sorted(set((one.validation.positions()[:, 0] - origin[0]).tolist())) == [
        10.0,
        11.0,
        12.0,
        13.0,
    ]
    memorised = head_queries(scans, zones, "train")
    assert len(memorised.train) == 120 - 28 and len(memorised.validation) == 28
    with pytest.raises(RetrievalError, match="validation zones"):
        head_queries(scans, None, "held_out")
    assert len(head_queries(scans, None, "train").validation) == 0


def test_validation_blocks_hold_out_every_fifth_block_of_each_run():
    from vinelpr.rerank.train import split_validation_blocks

    n_a, n_b = 100, 30
    runs = np.array(["s/c/run1"] * n_a + ["s/c/run3"] * n_b)
    stamps = np.concatenate([np.arange(n_a)[::-1], np.arange(n_b)])  # run1 stored backwards
    queries = DescriptorSet.from_arrays(
        np.eye(n_a + n_b, 8, dtype=np.float32),
        np.zeros((n_a + n_b, 2)),
        timestamps=stamps,
        runs=runs,
        keys=np.arange(1, n_a + n_b + 1),
    )
    train, held = split_validation_blocks(queries)
    # run1 in time order: block 2 = timestamps 40..59; run3 (30 scans) has blocks 0-1 only
    assert sorted(held.timestamps.tolist()) == list(range(40, 60))
    assert set(held.runs.tolist()) == {"s/c/run1"}
    assert len(train) == n_a + n_b - 20
    assert not set(train.keys.tolist()) & set(held.keys.tolist())


def test_a_head_without_validation_keeps_retrieval_order():
    pairs, _ = _two_candidate_pairs("fffffbrrrrrnn")
    rng = np.random.default_rng(0)
    pairs = CandidatePairs(
        **{
            **pairs.__dict__,
            "query_descriptors": rng.normal(size=(13, 4)).astype(np.float32),
            "database_descriptors": rng.normal(size=(26, 4)).astype(np.float32),
        }
    )
    config = RerankTrainConfig(steps=20, batch_size=8, eval_every=10, progress=False)
    head, report = train_head(pairs, ("q", "d"), config)
    assert report.validation_balance is None and report.blend_weight > 0
    logits = head.candidate_logits(
        pairs.query_descriptors[pairs.query], pairs.database_descriptors[pairs.candidate][:, None]
    )[:, 0]
    assert blend_recall_at_1(pairs, logits, report.blend_weight) == blend_recall_at_1(
        pairs, -pairs.distance, 0.0
    )
