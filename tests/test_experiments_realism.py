"""Realism figures: point statistics recomputed from the files, the aliasing share
against a hand-computed case, Scan Context recall against a brute-force search."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vinelpr.datasets import load_dataset
from vinelpr.datasets.splits import tempo_vine_test_pairs
from vinelpr.experiments.realism import (
    _negatives_closer,
    aliasing_figures,
    point_figures,
    revisit_repeatability,
    write_realism,
)
from vinelpr.io import read_cloud
from vinelpr.models import ScanContext


class _FixedDistances:
    """Stands in for Scan Context: distances from a table, one row per query."""

    def __init__(self, table: np.ndarray) -> None:
        self.table = table

    def pair_distances(self, query: np.ndarray, database: np.ndarray) -> np.ndarray:
        return self.table[int(query[0, 0])][None]


def test_negatives_closer_share_by_hand() -> None:
    # Query 0: positives at 1 m and 4 m (distances 0.2, 0.6 -> median 0.4); negatives
    # at 20, 30, 40 m with distances 0.1, 0.5, 0.3 -> 2 of 3 closer. A candidate at
    # 8 m (neither) is ignored whatever its distance.
    # Query 1: one positive (0.5), negatives 0.9 and 0.1 -> 1 of 2 closer.
    metres = np.array([[1.0, 4.0, 8.0, 20.0, 30.0, 40.0], [2.0, 50.0, 60.0, 8.0, 9.0, 10.0]])
    table = np.array([[0.2, 0.6, 0.0, 0.1, 0.5, 0.3], [0.5, 0.9, 0.1, 0.0, 0.0, 0.0]])
    queries = np.array([[0.0], [1.0]])
    share = _negatives_closer(_FixedDistances(table), queries, np.zeros((6, 1)), metres)
    assert share == pytest.approx(100.0 * (2 / 3 + 1 / 2) / 2)


def test_negatives_closer_without_positives_is_nan() -> None:
    metres = np.array([[20.0, 30.0]])
    share = _negatives_closer(_FixedDistances(np.zeros((1, 2))), np.zeros((1, 1)), None, metres)
    assert np.isnan(share)


def test_point_figures_equal_a_direct_count(tiny_sim_root: Path) -> None:
    manifest = load_dataset(tiny_sim_root, warn=False)
    figures = point_figures(manifest, sample_every=1)
    assert {(f.sensor, f.stage) for f in figures} == {
        (s, t)
        for s in manifest.unique("sensor").tolist()
        for t in manifest.where(sensor=s).unique("stage").tolist()
    }
    for f in figures:
        paths = manifest.where(sensor=f.sensor, stage=f.stage).column("path").tolist()
        clouds = [read_cloud(str(p)) for p in paths]
        horizontal = [np.hypot(c[:, 0], c[:, 1]) for c in clouds]
        assert f.frames == len(clouds)
        assert f.returns == pytest.approx(np.mean([len(c) for c in clouds]))
        assert f.within_10m == pytest.approx(np.mean([(h < 10.0).sum() for h in horizontal]))
        assert f.within_10m + f.beyond_10m == pytest.approx(f.returns)
        assert f.mean_range_m == pytest.approx(
            np.mean([np.linalg.norm(c[:, :3], axis=1).mean() for c in clouds])
        )


def test_aliasing_recall_equals_a_brute_force_scan_context(tiny_sim_root: Path) -> None:
    from vinelpr.models import ScanContext

    manifest = load_dataset(tiny_sim_root, warn=False).where(sensor="velodyne")
    figures = aliasing_figures(manifest)
    pairs = tempo_vine_test_pairs(manifest)
    assert len(figures) == len(pairs) > 0
    sc = ScanContext()
    for pair, fig in zip(pairs, figures, strict=True):
        db = sc.describe_clouds(read_cloud(str(p)) for p in pair.database.column("path"))
        q = sc.describe_clouds(read_cloud(str(p)) for p in pair.queries.column("path"))
        metres = np.linalg.norm(
            pair.queries.positions()[:, None] - pair.database.positions()[None], axis=-1
        )
        hits, counted = 0, 0
        for i in range(len(q)):
            if not (metres[i] <= 5.0).any():
                continue
            counted += 1
            best = int(np.argmin(sc.pair_distances(q[i][None], db)[0]))
            hits += int(metres[i, best] <= 5.0)
        assert fig.queries == counted
        # The ring-key shortlist may miss the exhaustive best; allow one query.
        assert abs(fig.recall_at_1 - 100.0 * hits / counted) <= 100.0 / counted + 1e-9
        assert 0.0 <= fig.negatives_closer_share <= 100.0 or np.isnan(fig.negatives_closer_share)


def test_revisit_repeatability_by_hand() -> None:
    """Query 0 revisits database scan 1 (1 m away) rotated by 5 sectors with one changed
    near bin and one far bin emptied; query 1 has no scan within 1.5 m."""
    rng = np.random.default_rng(0)
    database = rng.uniform(1.0, 3.0, (2, 20, 60)).astype(np.float32)
    query = np.roll(database[1], -5, axis=1)[None].copy()
    query[0, 1, 7] += 0.6  # ring 1 (4-8 m): near
    query[0, 10, 20] = 0.0  # ring 10: far, now empty
    query = np.concatenate([query, database[:1]])
    query_xy = np.array([[1.0, 0.0], [50.0, 0.0]])
    database_xy = np.array([[-20.0, 0.0], [0.0, 0.0]])
    pairs, near, far, mismatch = revisit_repeatability(
        ScanContext(), query, database, query_xy, database_xy
    )
    assert pairs == 1
    assert near == pytest.approx(0.6 / (3 * 60), abs=1e-6)  # one of 180 near bins differs
    assert far == pytest.approx(0.0, abs=1e-6)  # the 17 x 60 - 1 bins occupied in both agree
    assert mismatch == pytest.approx(100.0 / (17 * 60))
    none = revisit_repeatability(ScanContext(), query, database, query_xy + 100, database_xy)
    assert none[0] == 0 and np.isnan(none[1])


def test_write_realism_writes_json_and_tables(tiny_sim_root: Path, tmp_path: Path) -> None:
    import shutil

    root = tmp_path / "data"
    shutil.copytree(tiny_sim_root, root)
    text = write_realism(root)
    data = json.loads((root / "realism.json").read_text())
    assert {p["sensor"] for p in data["points"]} == {"livox", "velodyne"}
    assert data["aliasing"] and all("negatives_closer_share" in a for a in data["aliasing"])
    assert "points per frame" in text and "place aliasing" in text
    assert "revisit repeatability" in text
    assert all(a["revisits"] > 0 and a["revisit_height_far_m"] >= 0 for a in data["aliasing"])
