"""Protocol evaluation, re-ranking inside evaluation, and the written outputs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from synthetic_descriptors import place_descriptors
from vinelpr.datasets import Manifest
from vinelpr.datasets.splits import tempo_vine_test_pairs
from vinelpr.rerank import RerankHead
from vinelpr.retrieval import (
    DescriptorPair,
    DescriptorSet,
    RetrievalError,
    build_index,
    evaluate_pairs,
    evaluate_protocol,
    evaluate_ranking,
    manifest_rows,
    recall_at_n,
    reorder_top_k,
    save_evaluation,
    scan_keys,
)

EASTING, NORTHING = 400_000.0, 5_000_000.0


def make_manifest() -> Manifest:
    """Two campaigns along one 80 m lane: run1 (+ run3 in "05") map it, run2 drives 0.7 m
    beside it and 12 scans 20 m beyond its end (queries without a true match)."""
    parts = []
    layout = {("01", "run1"): 0.0, ("01", "run2"): 0.7, ("05", "run1"): 0.0}
    layout.update({("05", "run2"): 0.7, ("05", "run3"): -0.4})
    for (campaign, run), offset in layout.items():
        x = np.arange(80, dtype=float) + (0.3 if run == "run3" else 0.0)
        if run == "run2":
            x = np.concatenate([x, np.arange(100.0, 112.0)])
        length = len(x)
        parts.append(
            dict(
                campaign=[campaign] * length,
                run=[run] * length,
                timestamp=1_000_000_000 * np.arange(length) + int(campaign) * 10**15,
                path=[f"vmd/vineyard/{run}_{campaign}_v/{i}.csv" for i in range(length)],
                easting=EASTING + x,
                northing=NORTHING + np.full(length, offset),
            )
        )
    columns = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return Manifest(
        dataset="tempo_vine",
        site="vineyard",
        date="",
        stage="",
        sensor="livox",
        zone="32N",
        gps_status=4,
        **columns,
    )


@pytest.fixture(scope="module")
def manifest() -> Manifest:
    return make_manifest()


@pytest.fixture(scope="module")
def descriptors(manifest) -> np.ndarray:
    return place_descriptors(manifest.positions() - [EASTING, NORTHING], dim=32, noise=0.25)


def test_protocol_pairs_match_recall_at_n_on_the_slices(manifest, descriptors):
    pairs = tempo_vine_test_pairs(manifest)
    result = evaluate_protocol(manifest, descriptors, pairs, max_n=10)
    assert [p.name for p in result.pairs] == ["campaign 01", "campaign 05"]
    for pair, evaluated in zip(pairs, result.pairs, strict=True):
        db = manifest.mask(campaign=pair.database.campaign[0], run=["run1", "run3"])
        q = manifest.mask(campaign=pair.queries.campaign[0], run="run2")
        expected = recall_at_n(
            descriptors[db],
            manifest.positions()[db],
            descriptors[q],
            manifest.positions()[q],
            max_n=10,
        )
        got = evaluated.baseline.result
        np.testing.assert_allclose(got.recall, expected.recall)
        assert got.recall_at_1pct == expected.recall_at_1pct
        assert (got.num_queries, got.num_skipped) == (80, 12)
        assert got.num_database == int(db.sum())
    mean = result.mean()
    np.testing.assert_allclose(
        mean.recall, np.mean([p.baseline.result.recall for p in result.pairs], axis=0)
    )
    assert mean.num_queries == 160 and mean.num_skipped == 24 and mean.num_pairs == 2
    assert 0.0 < mean.recall_at_1 < 100.0


def test_descriptors_are_found_by_scan_identity_not_order(manifest, descriptors):
    shuffled = np.random.default_rng(0).permutation(len(manifest))
    subset = manifest.select(shuffled[:50])
    rows = manifest_rows(manifest, subset)
    np.testing.assert_array_equal(rows, shuffled[:50])
    chosen = DescriptorSet.from_manifest(manifest, descriptors, subset)
    np.testing.assert_array_equal(chosen.descriptors, descriptors[shuffled[:50]])
    np.testing.assert_array_equal(chosen.positions, manifest.positions()[shuffled[:50]])
    np.testing.assert_array_equal(chosen.timestamps, manifest.timestamp[shuffled[:50]])
    assert chosen.runs[0] == f"tempo_vine/vineyard/{subset.campaign[0]}/{subset.run[0]}"


def test_misaligned_inputs_are_errors(manifest, descriptors):
    pairs = tempo_vine_test_pairs(manifest)
    with pytest.raises(RetrievalError, match="manifest row i"):
        evaluate_protocol(manifest, descriptors[:-1], pairs)
    other = manifest.replace(path=np.char.add(manifest.path, ".x"))
    with pytest.raises(RetrievalError, match="not in the described manifest"):
        manifest_rows(manifest, other.select([3]))
    doubled = Manifest.concat([manifest, manifest.select([0])])
    with pytest.raises(RetrievalError, match="same"):
        manifest_rows(doubled, manifest.select([1]))
    with pytest.raises(RetrievalError, match="no evaluation pairs"):
        evaluate_pairs([])


class OracleScorer:
    """Scores = minus the GPS distance, read from descriptor columns 0-1 (metres x 1e-3)."""

    def score_candidates(self, queries, candidates):
        offsets = candidates[:, :, :2] - queries[:, None, :2]
        return -1e3 * np.linalg.norm(offsets, axis=2)


class RandomScorer:
    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def score_candidates(self, queries, candidates):
        return self.rng.normal(size=candidates.shape[:2])


def positional_pair(seed: int = 0) -> DescriptorPair:
    """Retrieval dominated by noisy place descriptors; columns 0-1 carry the true position
    scaled down so far that they hardly influence the search."""
    rng = np.random.default_rng(seed)
    db_xy = np.column_stack([np.arange(300.0), np.zeros(300)])
    q_xy = np.column_stack([rng.uniform(-5, 305, 120), rng.uniform(-1, 1, 120)])

    def describe(xy, noise_seed):
        desc = place_descriptors(xy, dim=16, noise=0.3, noise_seed=noise_seed)
        return np.column_stack([1e-3 * xy, desc])

    return DescriptorPair(
        "synthetic",
        DescriptorSet.from_arrays(describe(db_xy, 1), db_xy),
        DescriptorSet.from_arrays(describe(q_xy, 2), q_xy),
    )


def test_oracle_reranker_lifts_recall_at_1_to_recall_at_k():
    pair = positional_pair()
    result = evaluate_pairs([pair], max_n=25, rerank_head=OracleScorer(), rerank_k=10)
    base, rr = result.pairs[0].baseline.result, result.pairs[0].reranked.result
    assert base.recall_at_1 < base.recall[9] < 100.0  # the test is not trivial
    assert rr.recall_at_1 == pytest.approx(base.recall[9])
    np.testing.assert_allclose(rr.recall[9:], base.recall[9:])  # ranks beyond K untouched
    assert result.mean(reranked=True).recall_at_1 == pytest.approx(base.recall[9])
    assert result.mean(reranked=False).recall_at_1 == base.recall_at_1


def test_oracle_scores_as_minus_distance_to_truth_on_a_ranking():
    pair = positional_pair(seed=1)
    db, q = pair.database, pair.queries
    found = build_index(db.descriptors).search(q.descriptors, 25)
    before = evaluate_ranking(found.ids, db.positions, q.positions, max_n=25)
    scores = -np.linalg.norm(db.positions[found.ids] - q.positions[:, None], axis=2)
    ids, order = reorder_top_k(found.ids, scores, 25)
    after = evaluate_ranking(ids, db.positions, q.positions, max_n=25)
    assert after.result.recall_at_1 == pytest.approx(before.result.recall[-1])
    assert before.result.recall_at_1 < before.result.recall[-1]
    np.testing.assert_array_equal(np.sort(ids, axis=1), np.sort(found.ids, axis=1))
    np.testing.assert_array_equal(np.take_along_axis(found.ids, order, axis=1), ids)


@pytest.mark.parametrize("scorer", [RandomScorer(), RerankHead(descriptor_dim=18)])
def test_random_reranker_leaves_recall_at_k_unchanged(scorer):
    pair = positional_pair(seed=2)
    result = evaluate_pairs([pair], max_n=25, rerank_head=scorer, rerank_k=12)
    base, rr = result.pairs[0].baseline, result.pairs[0].reranked
    np.testing.assert_allclose(rr.result.recall[11:], base.result.recall[11:])
    assert rr.result.recall_at_1pct == rr.result.recall[2]  # N(1%) = 3
    np.testing.assert_array_equal(rr.ids[:, 12:], base.ids[:, 12:])
    np.testing.assert_array_equal(np.sort(rr.ids[:, :12], 1), np.sort(base.ids[:, :12], 1))
    scores = result.pairs[0].rerank_scores
    assert scores.shape == (len(pair.queries), 12)
    assert (np.diff(scores, axis=1) <= 0).all()  # shown in the new order


def test_reorder_keeps_ties_and_puts_missing_last():
    ids = np.array([[4, 7, 1, -1, 9]])
    scores = np.array([[0.5, 0.9, 0.5, 2.0]])
    new, order = reorder_top_k(ids, scores, 4)
    assert new.tolist() == [[7, 4, 1, -1, 9]]
    assert order.tolist() == [[1, 0, 2, 3, 4]]


def test_head_trained_on_the_queries_is_refused(manifest, descriptors):
    pairs = tempo_vine_test_pairs(manifest)
    head = RerankHead(descriptor_dim=32)
    head.training_query_keys = scan_keys(manifest.where(run="run1"))
    evaluate_protocol(manifest, descriptors, pairs, rerank_head=head)  # run2 queries: fine
    head.training_query_keys = scan_keys(manifest.where(run="run2", campaign="05"))[:3]
    with pytest.raises(RetrievalError, match="trained on 3 of the 92 queries"):
        evaluate_protocol(manifest, descriptors, pairs, rerank_head=head)


def test_table_json_csv_and_plots(manifest, descriptors, tmp_path):
    pairs = tempo_vine_test_pairs(manifest)
    head = RerankHead(descriptor_dim=32)
    result = evaluate_protocol(manifest, descriptors, pairs, max_n=25, rerank_head=head)
    table = result.table()
    assert "campaign 01" in table and "mean of 2 pairs" in table and "rr R@1" in table
    written = save_evaluation(result, tmp_path)
    summary = json.loads((tmp_path / "evaluation.json").read_text())
    assert summary["format"] == "vinelpr-evaluation" and summary["max_n"] == 25
    first = summary["pairs"][0]
    assert first["baseline"]["num_queries"] == 80 and first["baseline"]["num_skipped"] == 12
    assert len(first["baseline"]["recall"]) == 25
    assert summary["mean"]["reranked"]["num_queries"] == 160
    assert summary["rerank"]["inputs"] == ["q", "d"]
    with open(tmp_path / "per_query.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 92
    base = result.pairs[0].baseline
    for row in rows[:92]:
        q = int(row["query"])
        ids = [int(v) for v in row["ids"].split()]
        assert ids == base.ids[q, :25].tolist()
        correct = [int(v) for v in row["correct"].split()]
        assert row["evaluated"] == str(int(base.evaluated[q]))
        rank = correct.index(1) + 1 if 1 in correct else None
        assert row["first_match_rank"] == ("" if rank is None else str(rank))
        error = np.linalg.norm(
            result.pairs[0].database.positions[ids[0]] - result.pairs[0].queries.positions[q]
        )
        assert float(row["top1_error_m"]) == pytest.approx(error, abs=1e-3)
        assert row["query_label"].endswith(f"/{q}.csv")
    for key in ("recall", "trajectory:campaign 01", "trajectory:campaign 05"):
        assert written[key].stat().st_size > 1000
    assert not list(tmp_path.glob(".*tmp*"))


def test_evaluation_plots_know_sensor_head_and_zone(manifest, descriptors, tmp_path):
    from vinelpr.retrieval.report import manifest_zone
    from vinelpr.viz.recall import evaluation_recall_curves

    pairs = tempo_vine_test_pairs(manifest)
    result = evaluate_protocol(manifest, descriptors, pairs, max_n=25, rerank_head=RerankHead(32))
    curves = evaluation_recall_curves(result, sensor="fused")
    assert [c.thin for c in curves] == [True, True, False, False]
    assert [c.sensor for c in curves] == ["", "", "fused", "fused"]
    assert curves[2].rerank == "none" and curves[3].rerank == "q, d"  # from rerank_info
    assert "mean of 2 pairs, 160 queries" in curves[2].label
    assert manifest_zone(manifest) == "32N"
    written = save_evaluation(result, tmp_path, zone="32N", sensor="fused", subject="model m")
    assert written["recall"].is_file() and written["trajectory:campaign 05"].is_file()
