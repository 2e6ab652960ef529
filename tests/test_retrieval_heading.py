"""Recall by driving direction, against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.retrieval import evaluate_pairs
from vinelpr.retrieval.heading import recall_by_direction, travel_headings
from vinelpr.retrieval.sets import DescriptorPair, DescriptorSet


def test_travel_headings_follow_time_within_each_run() -> None:
    positions = np.array([[0, 0], [1, 0], [2, 0], [0, 5], [0, 4], [0, 3], [9, 9]], float)
    times = np.array([0, 1, 2, 0, 1, 2, 0])
    runs = np.array(["a", "a", "a", "b", "b", "b", "c"])
    got = travel_headings(positions, times, runs)
    np.testing.assert_allclose(got[:6], [0, 0, 0, -90, -90, -90], atol=1e-9)
    assert np.isnan(got[6])  # a run of one scan has no direction
    # rows out of time order: the direction follows time, not the row order
    reversed_rows = travel_headings(positions[2::-1], times[2::-1], runs[2::-1])
    np.testing.assert_allclose(reversed_rows, [0, 0, 0], atol=1e-9)


def test_recall_by_direction_hand_example() -> None:
    # database: run1 along +x, a scan every 2 m; one-hot descriptors per place
    x = np.arange(0.0, 40.0, 2.0)
    eye = np.eye(len(x), dtype=np.float32)
    database = DescriptorSet.from_arrays(
        eye, np.column_stack([x, np.zeros_like(x)]), timestamps=np.arange(len(x)), runs=["r1"] * 20
    )
    # queries: run2 drives +x over x = 0..6 (each retrieves its own place: correct), run3
    # drives -x over x = 36..30 (two retrieve their place, two a place 20 m away)
    qx = np.array([0.0, 2.0, 4.0, 6.0, 36.0, 34.0, 32.0, 30.0])
    place = np.array([0, 1, 2, 3, 18, 7, 16, 5])  # rows of the descriptor each query copies
    queries = DescriptorSet.from_arrays(
        eye[place], np.column_stack([qx, np.full(8, 0.5)]), timestamps=np.arange(8),
        runs=["r2"] * 4 + ["r3"] * 4,
    )  # fmt: skip
    result = evaluate_pairs([DescriptorPair("p", database, queries)], radius=5.0)
    by_direction = recall_by_direction(result.pairs)
    assert (by_direction.same_queries, by_direction.opposite_queries) == (4, 4)
    assert by_direction.same_recall_at_1 == pytest.approx(100.0)
    assert by_direction.opposite_recall_at_1 == pytest.approx(50.0)
    assert by_direction.unknown == 0
    assert "other way 50.00 (4)" in by_direction.line()
