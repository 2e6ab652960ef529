"""Dataset summary numbers and the printed table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fixture_dataset import make_fixture_dataset
from vinelpr.datasets import LoadReport, Manifest, describe_dataset, format_summary, summarize

S = 1_000_000_000


def _run(
    sensor: str, xy: list[tuple[float, float]], times: list[int], **columns: object
) -> Manifest:
    base: dict[str, object] = dict(
        dataset="tempo_vine",
        site="vineyard",
        campaign="05",
        date="2025-06-25",
        stage="flowering",
        run="run1",
        sensor=sensor,
        timestamp=times,
        path=[f"{sensor}{t}.csv" for t in times],
        easting=[p[0] for p in xy],
        northing=[p[1] for p in xy],
        zone="32N",
        gps_status=4,
    )
    base.update(columns)
    return Manifest(**base)


def _manifest() -> Manifest:
    t0 = 1_750_845_600 * S  # 2025-06-25 10:00:00 UTC
    # run1: livox (3 scans, stored out of time order) measures the track: 5 m + 6 m = 11 m
    livox = _run("livox", [(3, 10), (0, 0), (3, 4)], [t0 + 20 * S, t0, t0 + 10 * S])
    velodyne = _run("velodyne", [(0, 0), (100, 100)], [t0 + S, t0 + 21 * S])  # fewer scans: ignored
    # run2 of campaign 01, only velodyne: 1 m
    other = _run(
        "velodyne",
        [(0, 0), (1, 0)],
        [t0 + 100 * S, t0 + 130 * S],
        campaign="01",
        date="2025-02-15",
        stage="early_growth",
        run="run2",
    )
    return Manifest.concat([livox, velodyne, other])


def test_summary_numbers() -> None:
    summary = summarize(_manifest())
    assert summary.num_scans == 7
    assert summary.sensors == ("livox", "velodyne")
    assert summary.scans_per_sensor == {"livox": 3, "velodyne": 4}
    assert summary.campaigns == (
        ("01", "2025-02-15", "early_growth"),
        ("05", "2025-06-25", "flowering"),
    )
    assert summary.stages == ("early_growth", "flowering")
    assert summary.zones == ("32N",)
    runs = {run.label: run for run in summary.runs}
    assert list(runs) == ["vineyard/01/run2", "vineyard/05/run1"]
    assert summary.scans_per_run == {"vineyard/01/run2": 2, "vineyard/05/run1": 5}
    assert runs["vineyard/05/run1"].scans_per_sensor == {"livox": 3, "velodyne": 2}
    assert np.isclose(runs["vineyard/05/run1"].track_length_m, 11.0)
    assert np.isclose(runs["vineyard/01/run2"].track_length_m, 1.0)
    assert np.isclose(summary.track_length_m, 12.0)
    assert runs["vineyard/05/run1"].duration_s == 21.0
    assert summary.duration_s == 130.0


def test_format_summary_table() -> None:
    rep = LoadReport()
    rep.skip("scan file name is not an integer timestamp", "a.csv", 2)
    rep.note("no campaigns.yaml found")
    text = format_summary(summarize(_manifest(), rep))
    lines = text.splitlines()
    assert "scans:        7" in lines
    assert "sensors:      livox (3), velodyne (4)" in lines
    assert "track length: 12.0 m" in lines
    assert "time span:    2025-06-25 10:00:00 UTC .. 2025-06-25 10:02:10 UTC (2.2 min)" in lines
    header = next(line for line in lines if line.startswith("run "))
    row = next(line for line in lines if line.startswith("vineyard/05/run1"))
    assert header.split() == [
        "run",
        "date",
        "stage",
        "livox",
        "velodyne",
        "scans",
        "length_m",
        "duration_s",
    ]
    assert row.split() == [
        "vineyard/05/run1",
        "2025-06-25",
        "flowering",
        "3",
        "2",
        "5",
        "11.0",
        "21.0",
    ]
    # fixed width: numbers are right-aligned under their headers
    assert row.index("11.0") + len("11.0") == header.index("length_m") + len("length_m")
    assert "  skipped 2: scan file name is not an integer timestamp (e.g. a.csv, ...)" in lines
    assert "  no campaigns.yaml found" in lines


def test_empty_manifest_summary() -> None:
    summary = summarize(Manifest.empty())
    assert summary.num_scans == 0 and summary.track_length_m == 0.0 and summary.runs == ()
    assert "scans:        0" in format_summary(summary)


def test_describe_dataset_reports_missing_campaign_table(tmp_path: Path) -> None:
    root = make_fixture_dataset(
        tmp_path, campaigns={"05": ("2025-06-25", "flowering")}, lanes=1, row_length=4.0
    )
    (root / "campaigns.yaml").unlink()
    text = describe_dataset(root)
    assert "datasets:     tempo_vine" in text
    assert "vineyard/05/run3" in text
    assert "no campaigns.yaml found for site 'vineyard'" in text
