"""Distance resampling, GPS association and neighbour search vs hand and brute-force results."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.datasets import (
    Manifest,
    associate,
    find_neighbours,
    resample_by_distance,
    training_pairs,
)
from vinelpr.datasets.sampling import distance_keep_mask
from vinelpr.errors import DatasetError


def _manifest(x: list[float], y: list[float] | None = None, **columns: object) -> Manifest:
    n = len(x)
    base: dict[str, object] = dict(
        dataset="tempo_vine",
        site="vineyard",
        campaign="01",
        date="",
        stage="",
        run="run1",
        sensor="livox",
        timestamp=np.arange(n),
        path=[f"{i}.csv" for i in range(n)],
        easting=x,
        northing=[0.0] * n if y is None else y,
        zone="32N",
        gps_status=4,
    )
    base.update(columns)
    return Manifest(**base)


def test_keep_mask_hand_example() -> None:
    x = [0.0, 0.4, 0.9, 1.0, 1.6, 2.05, 2.1, 3.5]
    keep = distance_keep_mask(np.column_stack((x, np.zeros(8))), 1.0)
    # 0 kept; 1.0 is the first >= 1 m from 0; 2.05 >= 1 m from 1.0; 3.5 >= 1 m from 2.05
    assert np.flatnonzero(keep).tolist() == [0, 3, 5, 7]
    # distance is Euclidean from the last kept scan, not path length: a zig-zag
    zigzag = np.array([[0, 0], [0.6, 0.6], [0.0, 0.9], [0.8, 0.7]])
    assert np.flatnonzero(distance_keep_mask(zigzag, 1.0)).tolist() == [0, 3]
    assert distance_keep_mask(zigzag, 0.0).all()


def test_resample_per_sequence_in_time_order() -> None:
    x = [0.0, 0.4, 0.9, 1.0, 1.6, 2.05, 2.1, 3.5]
    order = np.array([5, 2, 7, 0, 3, 6, 1, 4])  # rows stored out of time order
    livox = _manifest([x[i] for i in order], timestamp=order * 10)
    velodyne = _manifest([0.0, 0.5, 0.99, 2.0], sensor="velodyne", timestamp=[0, 10, 20, 30])
    run2 = _manifest([0.0, 0.5, 1.0], run="run2")
    manifest = Manifest.concat([livox, velodyne, run2])
    out = resample_by_distance(manifest, distance=1.0)
    # livox keeps times 0, 30, 50, 70 in the stored order; velodyne 0 and 2.0; run2 0 and 1.0
    assert out.where(sensor="livox", run="run1").timestamp.tolist() == [50, 70, 0, 30]
    assert out.where(sensor="velodyne").easting.tolist() == [0.0, 2.0]
    assert out.where(run="run2").easting.tolist() == [0.0, 1.0]
    assert len(resample_by_distance(manifest, distance=0.0)) == len(manifest)
    with pytest.raises(DatasetError):
        resample_by_distance(manifest, distance=-1.0)


def test_associate_interpolates_and_respects_gap() -> None:
    s = 1_000_000_000
    fixes = np.array([0, s, 3 * s])
    xy = np.array([[0.0, 0.0], [10.0, 20.0], [30.0, 20.0]])
    status = np.array([4, 5, 4])
    scans = np.array([-s // 10, s // 4, s, 2 * s, 5 * s])
    out = associate(scans, fixes, xy, status, max_gap=1.0)
    assert out.valid.tolist() == [True, True, True, True, False]
    np.testing.assert_allclose(out.xy[:4], [[0, 0], [2.5, 5], [10, 20], [20, 20]])
    assert out.status.tolist() == [4, 4, 5, 4, 0]  # nearest fix; ties -> the later fix
    # with a 0.6 s gap, the scan at 2 s is 1 s from both fixes: no position
    assert (
        associate(scans, fixes, xy, status, max_gap=0.6).valid.tolist() == [True] * 3 + [False] * 2
    )


def test_find_neighbours_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    db = rng.uniform(0, 40, (400, 2))
    queries = rng.uniform(-5, 45, (60, 2))
    for radius in (0.0, 2.0, 5.0, 13.0):
        found = find_neighbours(queries, db, radius)
        distance = np.linalg.norm(queries[:, None, :] - db[None, :, :], axis=2)
        for i, rows in enumerate(found):
            assert rows.dtype == np.int64
            assert rows.tolist() == np.flatnonzero(distance[i] <= radius).tolist()
    assert find_neighbours(queries, np.zeros((0, 2)), 5.0)[0].size == 0
    with pytest.raises(DatasetError, match=r"\(N, 2\)"):
        find_neighbours(np.zeros((3, 3)), db, 1.0)


def test_training_pairs_match_brute_force() -> None:
    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 60, (300, 2))
    manifest = _manifest(xy[:, 0].tolist(), xy[:, 1].tolist())
    pairs = training_pairs(manifest)
    distance = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    assert len(pairs) == 300
    for i in range(300):
        expected_pos = np.flatnonzero((distance[i] <= 5.0) & (np.arange(300) != i))
        assert pairs.positives[i].tolist() == expected_pos.tolist()
        assert pairs.non_negatives[i].tolist() == np.flatnonzero(distance[i] <= 13.0).tolist()
        assert i in pairs.non_negatives[i] and i not in pairs.positives[i]


def test_training_pairs_reject_mixed_frames() -> None:
    a = _manifest([0.0, 1.0], zone="32N")
    b = _manifest([0.0, 1.0], zone="33N")
    with pytest.raises(DatasetError, match="several UTM zones"):
        training_pairs(Manifest.concat([a, b]))
    local = Manifest.concat(
        [_manifest([0.0], zone="", run="00"), _manifest([0.0], zone="", run="01")]
    )
    with pytest.raises(DatasetError, match="local"):
        training_pairs(local)
    with pytest.raises(DatasetError, match="negative radius"):
        training_pairs(a, positive_radius=5.0, negative_radius=3.0)
