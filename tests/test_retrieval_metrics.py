"""Recall@N / Recall@1% against a brute-force reference and hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vinelpr.retrieval import (
    RetrievalError,
    evaluate_ranking,
    one_percent_n,
    recall_at_n,
    required_k,
)


def reference_recall(db_desc, db_xy, q_desc, q_xy, radius=5.0, max_n=25):
    """Pure-Python Recall@1..max_n and Recall@1%: full sort by (squared distance, index)."""
    n_db = len(db_desc)
    n_1pct = max(round(n_db / 100), 1)
    length = max(max_n, n_1pct)
    hits = [0] * length
    evaluated = 0
    for q, qp in zip(q_desc.tolist(), q_xy.tolist(), strict=True):
        true = {j for j in range(n_db) if math.dist(qp, db_xy[j].tolist()) <= radius}
        if not true:
            continue
        evaluated += 1
        d2 = [sum((a - b) ** 2 for a, b in zip(q, row, strict=True)) for row in db_desc.tolist()]
        order = sorted(range(n_db), key=lambda j: (d2[j], j))
        first = next(rank for rank, j in enumerate(order) if j in true)
        for n in range(first, length):
            hits[n] += 1
    curve = [100.0 * h / evaluated if evaluated else math.nan for h in hits]
    return curve[:max_n], curve[n_1pct - 1], evaluated


def test_hand_made_case():
    # 1-D descriptors; database places at x = 0, 10, 20, 30.
    db_desc = np.array([[0.0], [1.0], [2.0], [3.0]])
    db_xy = np.array([[0, 0], [10, 0], [20, 0], [30, 0]], dtype=float)
    q_desc = np.array([[0.1], [0.9], [2.9], [1.6]])
    # q0 at place 0 (rank 1), q1 at place 0 (ranking 1,0,2,3 -> rank 2),
    # q2 has no place within 5 m (skipped), q3 at place 3 (ranking 2,1,3,0 -> rank 3).
    q_xy = np.array([[1, 0], [0, 3], [45, 0], [29, 2]], dtype=float)
    result = recall_at_n(db_desc, db_xy, q_desc, q_xy, radius=5.0, max_n=4)
    assert result.num_queries == 3
    assert result.num_skipped == 1
    assert result.num_database == 4
    np.testing.assert_allclose(result.recall, [100 / 3, 200 / 3, 100.0, 100.0])
    assert result.recall_at_1 == pytest.approx(100 / 3)
    assert result.n_1pct == 1
    assert result.recall_at_1pct == pytest.approx(100 / 3)


def test_radius_is_inclusive():
    db_desc = np.array([[0.0], [5.0]])
    db_xy = np.array([[0.0, 0.0], [100.0, 0.0]])
    q_xy = np.array([[3.0, 4.0]])  # exactly 5 m from place 0
    result = recall_at_n(db_desc, db_xy, np.array([[0.0]]), q_xy, radius=5.0, max_n=2)
    assert result.num_queries == 1
    assert result.recall_at_1 == 100.0


@pytest.mark.parametrize("first_wrong", [True, False])
def test_ties_resolve_to_the_lower_database_index(first_wrong):
    # Two database scans with identical descriptors; only one is near the query.
    db_desc = np.array([[1.0, 1.0], [1.0, 1.0], [5.0, 5.0]])
    near, far = [0.0, 0.0], [500.0, 0.0]
    db_xy = np.array([far, near, [900.0, 0]] if first_wrong else [near, far, [900.0, 0]])
    result = recall_at_n(db_desc, db_xy, np.array([[1.0, 1.0]]), np.array([[1.0, 0.0]]), max_n=3)
    assert result.recall.tolist() == ([0.0, 100.0, 100.0] if first_wrong else [100.0] * 3)


@pytest.mark.parametrize(
    ("size", "expected"), [(1, 1), (49, 1), (50, 1), (51, 1), (150, 2), (250, 2), (251, 3)]
)
def test_one_percent_rounding(size, expected):
    assert one_percent_n(size) == expected == max(round(size / 100), 1)


@pytest.mark.parametrize("size", [49, 50, 150, 250])
@pytest.mark.parametrize("match_rank", [0, 1, 2])
def test_recall_at_1pct_at_rounding_sizes(size, match_rank):
    # Database j has descriptor j + 1 and lies 100 j metres along x; the query (descriptor 0)
    # ranks the database in index order, and only database ``match_rank`` is near it.
    db_desc = np.arange(1, size + 1, dtype=float)[:, None]
    db_xy = np.column_stack([100.0 * np.arange(size), np.zeros(size)])
    q_xy = np.array([[100.0 * match_rank + 1.0, 0.0]])
    result = recall_at_n(db_desc, db_xy, np.zeros((1, 1)), q_xy, max_n=25)
    reference = reference_recall(db_desc, db_xy, np.zeros((1, 1)), q_xy)
    n_1pct = {49: 1, 50: 1, 150: 2, 250: 2}[size]
    assert result.n_1pct == n_1pct
    assert result.recall_at_1pct == (100.0 if match_rank < n_1pct else 0.0)
    assert result.recall_at_1pct == reference[1]
    np.testing.assert_array_equal(result.recall, reference[0])


def test_recall_at_1pct_beyond_max_n():
    # 3000 database scans: N(1%) = 30 > max_n = 25; the match at rank 28 counts for R@1% only.
    size = 3000
    db_desc = np.arange(1, size + 1, dtype=float)[:, None]
    db_xy = np.column_stack([100.0 * np.arange(size), np.zeros(size)])
    result = recall_at_n(db_desc, db_xy, np.zeros((1, 1)), np.array([[2700.0, 0]]), max_n=25)
    assert result.n_1pct == 30
    assert result.recall[-1] == 0.0
    assert result.recall_at_1pct == 100.0


def test_queries_without_matches():
    db_desc = np.eye(3)
    db_xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    q_xy = np.array([[100.0, 0.0], [0.5, 0.0], [-50.0, 0.0]])
    q_desc = np.eye(3)[[1, 0, 2]]  # the one query with a true match looks like it
    result = recall_at_n(db_desc, db_xy, q_desc, q_xy, max_n=3)
    assert (result.num_queries, result.num_skipped) == (1, 2)
    assert result.recall.tolist() == [100.0] * 3

    none = recall_at_n(db_desc, db_xy, q_desc, q_xy + 1000.0, max_n=3)
    assert none.num_queries == 0 and none.num_skipped == 3
    assert np.isnan(none.recall).all() and math.isnan(none.recall_at_1pct)
    assert none.to_dict()["recall_at_1"] is None


def test_empty_database_skips_every_query():
    result = recall_at_n(np.zeros((0, 4)), np.zeros((0, 2)), np.ones((2, 4)), np.zeros((2, 2)))
    assert result.num_queries == 0 and result.num_skipped == 2


def test_database_smaller_than_max_n():
    db_desc = np.array([[0.0], [1.0], [2.0]])
    db_xy = np.array([[50.0, 0.0], [60.0, 0.0], [0.0, 0.0]])
    result = recall_at_n(db_desc, db_xy, np.array([[0.0]]), np.array([[0.0, 0.0]]), max_n=5)
    assert result.recall.tolist() == [0.0, 0.0, 100.0, 100.0, 100.0]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("index", ["exact", "numpy", "torch"])
def test_matches_brute_force_reference_with_many_ties(seed, index):
    rng = np.random.default_rng(seed)
    n_db, n_q = int(rng.integers(40, 260)), 30
    # Small-integer descriptors: many exact distance ties, all exactly representable.
    db_desc = rng.integers(0, 3, size=(n_db, 3)).astype(float)
    q_desc = rng.integers(0, 3, size=(n_q, 3)).astype(float)
    db_xy = rng.uniform(0, 60, size=(n_db, 2))
    q_xy = rng.uniform(-10, 70, size=(n_q, 2))
    result = recall_at_n(db_desc, db_xy, q_desc, q_xy, radius=5.0, max_n=10, index=index)
    curve, at_1pct, evaluated = reference_recall(db_desc, db_xy, q_desc, q_xy, 5.0, 10)
    assert result.num_queries == evaluated
    assert result.num_skipped == n_q - evaluated
    np.testing.assert_allclose(result.recall, curve)
    assert result.recall_at_1pct == pytest.approx(at_1pct)


def test_evaluate_ranking_checks_its_input():
    db_xy = np.zeros((300, 2))
    with pytest.raises(RetrievalError, match="need"):
        evaluate_ranking(np.zeros((1, 2), dtype=np.int64), db_xy, np.zeros((1, 2)), max_n=5)
    with pytest.raises(RetrievalError, match="ids"):
        evaluate_ranking(np.full((1, 5), 300), db_xy, np.zeros((1, 2)), max_n=5)
    with pytest.raises(RetrievalError, match="integer"):
        evaluate_ranking(np.zeros((1, 5)), db_xy, np.zeros((1, 2)), max_n=5)
    assert required_k(300, 5) == 5 and required_k(3000, 25) == 30 and required_k(3, 25) == 3


def test_recall_at_n_rejects_bad_arrays():
    with pytest.raises(RetrievalError, match="positions"):
        recall_at_n(np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(RetrievalError, match="NaN"):
        recall_at_n(np.full((3, 2), np.nan), np.zeros((3, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(RetrievalError, match="-d"):
        recall_at_n(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((1, 3)), np.zeros((1, 2)))
