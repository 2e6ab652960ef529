"""Split selectors on hand-built manifests."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.datasets import Manifest, splits
from vinelpr.errors import DatasetError
from vinelpr.io import latlon_to_utm

# (campaign, stage, run) of each row of the protocol manifest
ROWS = [
    ("01", "early_growth", "run1"),
    ("01", "early_growth", "run2"),
    ("01", "early_growth", "run2"),
    ("05", "flowering", "run1"),
    ("05", "flowering", "run3"),
    ("05", "flowering", "run2"),
    ("08", "pre_harvest", "run1"),  # no run2: no test pair
    ("10", "post_harvest", "run2"),
]


def _protocol_manifest() -> Manifest:
    n = len(ROWS)
    return Manifest(
        dataset="tempo_vine",
        site="vineyard",
        campaign=[r[0] for r in ROWS],
        date="",
        stage=[r[1] for r in ROWS],
        run=[r[2] for r in ROWS],
        sensor=["livox", "velodyne"] * (n // 2),
        timestamp=np.arange(n),
        path=[f"{i}.csv" for i in range(n)],
        easting=np.arange(n, dtype=float),
        northing=0.0,
        zone="32N",
        gps_status=4,
    )


def test_tempo_vine_protocol() -> None:
    m = _protocol_manifest()
    assert splits.tempo_vine_train(m).timestamp.tolist() == [0, 3, 4, 6]
    pairs = splits.tempo_vine_test_pairs(m)
    assert [p.name for p in pairs] == ["campaign 01", "campaign 05"]
    assert pairs[0].database.timestamp.tolist() == [0]
    assert pairs[0].queries.timestamp.tolist() == [1, 2]
    assert pairs[1].database.timestamp.tolist() == [3, 4]
    assert pairs[1].queries.timestamp.tolist() == [5]


def test_stage_groups_and_selection() -> None:
    m = _protocol_manifest()
    groups = splits.stage_groups(m)
    assert list(groups) == ["early_growth", "flowering", "pre_harvest", "post_harvest"]
    assert groups["flowering"].timestamp.tolist() == [3, 4, 5]
    assert splits.stage_campaigns(m) == {
        "early_growth": ["01"],
        "flowering": ["05"],
        "pre_harvest": ["08"],
        "post_harvest": ["10"],
    }
    chosen = splits.select(m, stage=["early_growth", "flowering"], sensor="livox")
    assert chosen.timestamp.tolist() == [0, 2, 4]
    assert splits.select(m, run="run3", campaign="05").timestamp.tolist() == [4]
    assert len(splits.select(m)) == len(m)
    old_map = splits.cross_stage_pair(m, "early_growth", "flowering")
    assert old_map.database.timestamp.tolist() == [0]
    assert old_map.queries.timestamp.tolist() == [5]
    with pytest.raises(DatasetError, match="0 query"):
        splits.cross_stage_pair(m, "early_growth", "pre_harvest")


def _points(xy: list[tuple[float, float]], zone: str = "32N") -> Manifest:
    n = len(xy)
    return Manifest(
        dataset="blt",
        site="s",
        campaign="c",
        date="",
        stage="",
        run="c",
        sensor="ouster",
        timestamp=np.arange(n),
        path=[f"{i}.csv" for i in range(n)],
        easting=[p[0] for p in xy],
        northing=[p[1] for p in xy],
        zone=zone,
        gps_status=1,
    )


def test_zone_split_disc_hand_example() -> None:
    # centre (100, 200), radius 15: (110, 210) and (90, 190) are 14.14 m away, (115, 200)
    # exactly 15 m (inside: the disc is closed), (115.01, 200) just outside
    m = _points([(100, 200), (110, 210), (115, 200), (115.01, 200), (100, 300), (90, 190)])
    split = splits.zone_split(m, centres=np.array([[100.0, 200.0]]))
    assert split.test.timestamp.tolist() == [0, 1, 2, 5]
    assert split.train.timestamp.tolist() == [3, 4]
    two = splits.zone_split(m, centres=[[100.0, 200.0], [100.0, 290.0]], radius=10.0)
    assert two.test.timestamp.tolist() == [0, 4]


def test_zone_split_from_latlon() -> None:
    lat, lon = np.array([45.372, 45.3721]), np.array([7.789, 7.7891])
    e, n, _ = latlon_to_utm(lat, lon, zone="32N")
    m = _points([(e[0], n[0]), (e[0] + 20.0, n[0]), (e[1], n[1])])
    split = splits.zone_split(m, centres_latlon=np.array([[45.372, 7.789]]))
    assert split.test.timestamp.tolist() == [0, 2]  # the second fix is ~14 m from the first
    np.testing.assert_allclose(split.centres, [[e[0], n[0]]])
    with pytest.raises(DatasetError, match="one UTM zone"):
        splits.zone_split(_points([(0, 0)], zone=""), centres_latlon=[[45.0, 7.0]])


def test_default_zone_centres_are_deterministic_and_separated() -> None:
    rng = np.random.default_rng(0)
    dense = rng.normal(0, 2, (10, 2))  # the densest cluster
    medium = rng.normal(0, 2, (5, 2)) + np.array([200.0, 0.0])
    close = rng.normal(0, 1, (8, 2)) + np.array([30.0, 0.0])  # within 4 * 15 m of the dense one
    xy = np.concatenate((dense, medium, close))
    centres = splits.default_zone_centres(xy, num_zones=2, radius=15.0)
    counts = [(np.linalg.norm(dense - p, axis=1) <= 15).sum() for p in dense]
    # the first centre is the dense-cluster scan with most neighbours (earliest on ties)
    first = dense[int(np.argmax(counts))]
    assert np.array_equal(centres[0], first)
    assert np.linalg.norm(centres[1] - [200.0, 0.0]) < 10.0  # the close cluster was suppressed
    again = splits.default_zone_centres(_points([tuple(p) for p in xy]), num_zones=2)
    assert np.array_equal(again, centres)
    assert len(splits.default_zone_centres(xy, num_zones=5)) == 2  # only two separated areas
    default = splits.zone_split(_points([tuple(p) for p in xy]), num_zones=1)
    assert sorted(default.test.timestamp.tolist()) == list(range(10))  # the dense cluster


def test_share_limited_radius_by_hand():
    from vinelpr.datasets.splits import share_limited_radius

    # ten scans 0..9 m east of a zone centre at the origin
    positions = np.column_stack([np.arange(10.0), np.zeros(10)])
    centres = np.zeros((1, 2))
    # 30 % of 10 scans = 3: keep x = 0, 1, 2; halfway to the fourth scan
    assert share_limited_radius(positions, centres, 8.0, 0.3) == 2.5
    # the zone already holds few enough: the radius stays
    assert share_limited_radius(positions, centres, 1.5, 0.3) == 1.5
    assert share_limited_radius(positions, centres, 20.0, 1.0) == 20.0
    # ties at the limit shrink below the tied distance (two scans at 1 m, limit 2)
    tied = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [5.0, 0.0], [6.0, 0.0]])
    assert share_limited_radius(tied, centres, 10.0, 0.4) == 0.5
    assert share_limited_radius(tied, centres, 10.0, 0.1) == 0.0
    with pytest.raises(DatasetError):
        share_limited_radius(positions, centres, 8.0, 0.0)
