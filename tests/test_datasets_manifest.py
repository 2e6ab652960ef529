"""Manifest: construction, selection, grouping, CSV round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.datasets import COLUMNS, Manifest, ScanRecord
from vinelpr.errors import DatasetError


def _manifest(root: Path | None = None) -> Manifest:
    base = Path("/data") if root is None else root
    return Manifest(
        dataset="tempo_vine",
        site="vineyard",
        campaign=["01", "01", "05", "05", "05"],
        date=["2025-02-15", "2025-02-15", "2025-06-25", "2025-06-25", "2025-06-25"],
        stage=["early_growth", "early_growth", "flowering", "flowering", "flowering"],
        run=["run1", "run2", "run1", "run1", "run3"],
        sensor=["livox", "livox", "velodyne", "livox", "livox"],
        timestamp=[30, 10, 20, 40, 50],
        path=[str(base / f"scan{i}.csv") for i in range(5)],
        easting=[1.0, 2.0, 3.0, 4.0, 5.0],
        northing=[10.0, 20.0, 30.0, 40.0, 50.0],
        zone="32N",
        gps_status=[4, 4, 5, 4, 1],
    )


def test_construction_broadcasts_scalars_and_sets_dtypes() -> None:
    m = _manifest()
    assert len(m) == 5
    assert m.site.tolist() == ["vineyard"] * 5
    assert m.timestamp.dtype == np.int64 and m.gps_status.dtype == np.int64
    assert m.easting.dtype == np.float64
    assert m.zone.dtype.kind == "U"
    assert m["campaign"].tolist() == ["01", "01", "05", "05", "05"]


def test_columns_are_read_only_and_caller_arrays_are_not_frozen() -> None:
    stamps = np.array([1, 2, 3], dtype=np.int64)
    m = _manifest().select([0, 1, 2]).replace(timestamp=stamps)
    assert stamps.flags.writeable
    stamps[0] = 99
    assert m.timestamp.tolist() == [1, 2, 3]
    with pytest.raises(ValueError):
        m.timestamp[0] = 5


def test_construction_errors() -> None:
    columns = {name: _manifest().column(name) for name in COLUMNS}
    del columns["zone"]
    with pytest.raises(DatasetError, match="missing \\['zone'\\]"):
        Manifest(**columns)
    columns["zone"] = "32N"
    columns["easting"] = [1.0, 2.0]
    with pytest.raises(DatasetError, match="different lengths"):
        Manifest(**columns)
    columns["easting"] = ["a"] * 5
    with pytest.raises(DatasetError, match="easting"):
        Manifest(**columns)
    columns["easting"] = np.zeros(5)
    columns["timestamp"] = np.zeros(5)  # floats are not nanosecond timestamps
    with pytest.raises(DatasetError, match="timestamp"):
        Manifest(**columns)
    with pytest.raises(DatasetError, match="unknown"):
        Manifest(**{**{n: _manifest().column(n) for n in COLUMNS}, "bogus": 1})


def test_select_by_mask_indices_and_slice() -> None:
    m = _manifest()
    assert m.select(np.array([True, False, True, False, False])).timestamp.tolist() == [30, 20]
    assert m.select([4, 0, 0]).timestamp.tolist() == [50, 30, 30]
    assert m.select(slice(1, 3)).timestamp.tolist() == [10, 20]
    assert len(m.select([])) == 0
    with pytest.raises(DatasetError, match="mask"):
        m.select(np.array([True, False]))
    with pytest.raises(DatasetError, match="integer"):
        m.select(np.array([0.5]))


def test_where_with_values_and_collections() -> None:
    m = _manifest()
    assert m.where(sensor="livox").timestamp.tolist() == [30, 10, 40, 50]
    assert m.where(run=["run1", "run3"], sensor="livox").timestamp.tolist() == [30, 40, 50]
    assert m.where(run={"run2"}).timestamp.tolist() == [10]
    assert m.where(gps_status=(4, 1)).timestamp.tolist() == [30, 10, 40, 50]
    assert len(m.where(run=[])) == 0
    assert len(m.where(campaign="99")) == 0
    with pytest.raises(DatasetError, match="unknown manifest column"):
        m.where(speed=1)


def test_concat_positions_unique_records() -> None:
    m = _manifest()
    both = Manifest.concat([m.select([0]), m.select([4])])
    assert both.timestamp.tolist() == [30, 50]
    assert np.array_equal(both.positions(), [[1.0, 10.0], [5.0, 50.0]])
    assert len(Manifest.concat([])) == 0
    assert m.unique("sensor").tolist() == ["livox", "velodyne"]
    records = list(m)
    assert len(records) == 5 and isinstance(records[0], ScanRecord)
    assert records[2] == m[2]
    assert records[2].sensor == "velodyne" and records[2].timestamp == 20
    assert records[2].easting == 3.0 and records[2].gps_status == 5
    assert m[-1].timestamp == 50
    with pytest.raises(IndexError):
        m[5]


def test_sort_and_groups() -> None:
    m = _manifest()
    ordered = m.sort(("timestamp",))
    assert ordered.timestamp.tolist() == [10, 20, 30, 40, 50]
    groups = {key: rows.tolist() for key, rows in m.groups(("campaign", "run"))}
    assert groups == {
        ("01", "run1"): [0],
        ("01", "run2"): [1],
        ("05", "run1"): [2, 3],
        ("05", "run3"): [4],
    }
    ids, keys = m.group_ids(("sensor",))
    assert keys == [("livox",), ("velodyne",)]
    assert ids.tolist() == [0, 0, 1, 0, 0]


def test_csv_round_trip_with_relative_paths(tmp_path: Path) -> None:
    m = _manifest(tmp_path / "scans")
    outside = m.replace(path=["/elsewhere/a.csv", *m.path[1:].tolist()])
    csv_path = outside.to_csv(tmp_path / "manifest.csv")
    text = csv_path.read_text()
    assert text.splitlines()[0] == ",".join(COLUMNS)
    assert "scans/scan1.csv" in text and str(tmp_path / "scans") not in text
    assert "/elsewhere/a.csv" in text
    back = Manifest.from_csv(csv_path)
    assert back.equals(outside)
    assert back.easting.dtype == np.float64 and back.timestamp.dtype == np.int64
    # the folder can move: relative paths resolve against the CSV's new place
    moved = tmp_path / "moved"
    moved.mkdir()
    (moved / "manifest.csv").write_text(text)
    assert Manifest.from_csv(moved / "manifest.csv").path[1] == str(moved / "scans" / "scan1.csv")


def test_csv_preserves_exact_values_and_empty(tmp_path: Path) -> None:
    m = _manifest().replace(
        easting=[405174.38706381805, 0.1, 1e-300, -2.5, 3.0],
        timestamp=[1739613600123456789, 1, 2, 3, 4],
        stage="",
    )
    back = Manifest.from_csv(m.to_csv(tmp_path / "m.csv"))
    assert back.easting.tolist() == m.easting.tolist()
    assert back.timestamp[0] == 1739613600123456789
    assert back.stage.tolist() == [""] * 5
    empty = Manifest.from_csv(Manifest.empty().to_csv(tmp_path / "e.csv"))
    assert len(empty) == 0


def test_from_csv_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("dataset,site\nx,y\n")
    with pytest.raises(DatasetError, match="missing columns"):
        Manifest.from_csv(bad)
    with pytest.raises(DatasetError, match="cannot read"):
        Manifest.from_csv(tmp_path / "none.csv")
    good = _manifest().to_csv(tmp_path / "good.csv")
    lines = good.read_text().splitlines()
    lines[1] = lines[1].replace(",30,", ",thirty,")
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match="timestamp"):
        Manifest.from_csv(bad)
