"""Localisation scoring (precision-recall, F1max, success), latency summaries and the
scan stream (pairing, missing partners, gaps, GPS truth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fixture_dataset import make_fixture_dataset
from vinelpr.errors import DatasetError
from vinelpr.localize import (
    StageLatency,
    open_stream,
    precision_recall,
    score_estimates,
    summarize_latency,
)


def test_precision_recall_hand_computed() -> None:
    confidence = np.array([0.6, 0.9, 0.8, 0.3, 0.8])
    correct = np.array([False, True, True, True, False])
    has_match = np.array([False, True, True, True, True])  # 4 ground-truth positives
    curve = precision_recall(confidence, correct, has_match)
    # t=0.9: 1/1 hit; t=0.8: 2 of 3 (the tie counts both); t=0.6: 2 of 4; t=0.3: 3 of 5.
    np.testing.assert_allclose(curve.thresholds, [0.9, 0.8, 0.6, 0.3])
    np.testing.assert_allclose(curve.precision, [1.0, 2 / 3, 0.5, 0.6])
    np.testing.assert_allclose(curve.recall, [0.25, 0.5, 0.5, 0.75])
    np.testing.assert_allclose(curve.f1, [0.4, 4 / 7, 0.5, 2 / 3])
    assert curve.f1_max == pytest.approx(2 / 3)
    assert curve.best_threshold == pytest.approx(0.3)
    assert curve.num_queries == 5 and curve.num_true_matches == 4


def test_precision_recall_without_true_matches_is_nan() -> None:
    curve = precision_recall(np.array([0.5, 0.2]), np.zeros(2, bool), np.zeros(2, bool))
    assert np.isnan(curve.f1_max) and np.isnan(curve.best_threshold)
    np.testing.assert_allclose(curve.precision, [0.0, 0.0])


def test_score_estimates_radius_inclusive_and_true_matches() -> None:
    map_xy = np.array([[0.0, 0.0], [100.0, 0.0]])
    truth = np.array([[3.0, 4.0], [50.0, 0.0], [np.nan, np.nan], [100.0, 5.0]])
    estimate = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [100.0, 0.0]])
    scores = score_estimates(estimate, truth, map_xy, radius=5.0)
    np.testing.assert_allclose(scores.error[[0, 1, 3]], [5.0, 50.0, 5.0])
    np.testing.assert_array_equal(scores.correct, [True, False, False, True])
    np.testing.assert_array_equal(scores.has_true_match, [True, False, False, True])


def test_latency_summary_median_and_p95() -> None:
    latencies = [StageLatency(forward=float(v), search=1.0) for v in range(1, 21)]
    summary = summarize_latency(latencies)
    assert summary["forward"]["median"] == pytest.approx(10.5)
    assert summary["forward"]["p95"] == pytest.approx(np.percentile(np.arange(1, 21), 95))
    assert summary["total"]["median"] == pytest.approx(11.5)
    assert summary["rerank"]["p95"] == 0.0


@pytest.fixture()
def run_dir(tmp_path: Path) -> Path:
    root = make_fixture_dataset(
        tmp_path / "data", runs=("run2",), campaigns={"05": ("2025-06-25", "flowering")}
    )
    return root / "vmd" / "vineyard" / "run2_05_v"


def _stamps(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.csv"), key=lambda p: int(p.stem))


def test_stream_pairs_skips_missing_partners_and_survives_gaps(run_dir: Path) -> None:
    livox = _stamps(run_dir / "pointcloud" / "lidar3d_1")
    velodyne = _stamps(run_dir / "pointcloud" / "lidar3d_0")
    assert len(livox) == len(velodyne) >= 12
    for index in (2, 5):  # missing partners
        velodyne[index].unlink()
    for index in (8, 9, 10):  # a gap in time: both sensors missing
        livox[index].unlink()
        velodyne[index].unlink()
    expected = [int(p.stem) for i, p in enumerate(livox) if i not in (2, 5, 8, 9, 10)]

    with open_stream(run_dir, ("livox", "velodyne"), tolerance_s=0.05) as stream:
        frames = list(stream)
        report = stream.report
    assert [f.timestamp for f in frames] == expected
    assert report.unpaired_livox == 2 and report.unused_velodyne == 0
    assert report.frames == len(expected) and report.without_gps == 0
    for frame in frames:
        offset = int(Path(frame.paths["velodyne"]).stem) - frame.timestamp
        assert 0 <= offset <= 50_000_000
        assert Path(frame.paths["livox"]).stem == str(frame.timestamp)
        assert frame.has_gps
    assert "2 Livox scans without a Velodyne partner" in report.summary()


def test_stream_true_positions_match_the_dataset_loader(run_dir: Path) -> None:
    from vinelpr.datasets import load_dataset

    manifest = load_dataset(run_dir.parents[2], warn=False).where(sensor="livox")
    with open_stream(run_dir, ("livox",), zone="32N", gps_max_gap_s=0.5) as stream:
        frames = list(stream)
    assert [f.timestamp for f in frames] == manifest.timestamp.tolist()
    np.testing.assert_allclose(np.array([f.true_xy for f in frames]), manifest.positions())


def test_stream_without_gps_and_bad_sources(run_dir: Path, tmp_path: Path) -> None:
    (run_dir / "gps.csv").unlink()
    with open_stream(run_dir, ("velodyne",)) as stream:
        assert len(stream) > 0 and stream.report.without_gps == len(stream)
    with pytest.raises(DatasetError, match="not found"):
        open_stream(tmp_path / "missing", ("livox",))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"not a dataset .*, one of its run folders"):
        open_stream(tmp_path / "empty", ("livox",))
    with pytest.raises(DatasetError, match="no run folder matches"):
        open_stream(run_dir.parents[2], ("livox",), runs=["run1"])
