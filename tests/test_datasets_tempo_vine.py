"""TEMPO-VINE export reader on a layout built by hand."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from vinelpr.datasets import DatasetWarning, LoadReport, load_dataset, report
from vinelpr.datasets.layouts import LAYOUTS
from vinelpr.datasets.layouts.tempo_vine import parse_run_name
from vinelpr.errors import DatasetError, GpsError
from vinelpr.io import latlon_to_utm, write_cloud

read_tempo_vine = LAYOUTS["tempo_vine"].read

S = 1_000_000_000  # one second in ns
T0 = 1_739_613_600 * S  # 2025-02-15 10:00:00 UTC

# GPS fixes of run1_01_v: (time offset s, lat, lon, status); about 7 m/s
FIXES = [
    (0.9, 45.372000, 7.789000, 4),
    (1.0, 45.400000, 7.800000, 0),  # invalid: must be ignored
    (1.1, 45.372010, 7.789010, 4),
    (1.4, 45.372025, 7.789025, 5),
    (1.6, 45.372035, 7.789035, 4),
]


def _gps(
    path: Path, fixes: list[tuple[float, float, float, int]], header: str | None = None
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [header or "timestamp,latitude,longitude,altitude,status"]
    lines += [f"{T0 + round(t * S)},{lat:.10f},{lon:.10f},250.0,{st}" for t, lat, lon, st in fixes]
    path.write_text("\n".join(lines) + "\n")


def _scan(folder: Path, name: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    write_cloud(folder / name, np.zeros((3, 4), dtype=np.float32))


def _utm(lat: float, lon: float) -> np.ndarray:
    e, n, zone = latlon_to_utm(np.array([lat]), np.array([lon]), zone="32N")
    assert zone == "32N"
    return np.array([float(e[0]), float(n[0])])


@pytest.fixture
def layout(tmp_path: Path) -> Path:
    root = tmp_path / "tv"
    vmd = root / "vmd"
    run1 = vmd / "vineyard" / "run1_01_v"
    _scan(run1 / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")  # livox at 1.0 s
    _scan(run1 / "pointcloud" / "lidar3d_1", f"{T0 + 145 * S // 100}.csv")  # livox at 1.45 s
    _scan(run1 / "pointcloud" / "lidar3d_0", f"{T0 + 102 * S // 100}.csv")  # velodyne at 1.02 s
    _scan(run1 / "pointcloud" / "lidar3d_0", "scan_a.csv")  # non-integer name
    _scan(run1 / "pointcloud" / "lidar3d_0", "12.5.csv")  # non-integer name
    _scan(run1 / "pointcloud" / "fused", f"{T0 + 16 * S // 10}.csv")  # a sensor named "fused"
    (run1 / "pointcloud" / "lidar3d_1" / ".partial.csv.tmp").write_text("")  # hidden: ignored
    (run1 / "pointcloud" / "lidar3d_1" / "notes.txt").write_text("x")
    _gps(run1 / "gps.csv", FIXES)

    run2 = vmd / "vineyard" / "run2_02_v"  # campaign 02 is missing from campaigns.yaml
    _scan(run2 / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    _scan(run2 / "pointcloud" / "lidar3d_1", f"{T0 + 5 * S}.csv")  # 4 s from the only fix
    _gps(run2 / "gps.csv", [(1.0, 45.3725, 7.7895, 4)])

    no_gps = vmd / "pergola" / "run1_01_p"
    _scan(no_gps / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    empty_gps = vmd / "pergola" / "run3_01_p"
    _scan(empty_gps / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    (empty_gps / "gps.csv").write_text("")

    for bad in ("vineyard/run4_01_v", "vineyard/run1_1_v", "vineyard/notes", "orchard/run1_01_v"):
        _scan(vmd / bad / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    (root / "campaigns.yaml").write_text(
        'campaigns:\n  "01": {date: "2025-02-15", stage: early_growth}\n'
        '  "05": {date: "2025-06-25", stage: flowering}\n'
    )
    return root


def test_parse_run_name_is_strict() -> None:
    assert parse_run_name("run2_05_v") == ("run2", "05", "v")
    assert parse_run_name("run3_10_p") == ("run3", "10", "p")
    for bad in ("run4_05_v", "run1_5_v", "run1_05_x", "run1_05_v_old", "Run1_05_v", "run1_005_v"):
        assert parse_run_name(bad) is None


def test_reader_builds_exact_rows(layout: Path) -> None:
    manifest, rep = read_tempo_vine(layout)
    rows = manifest.sort(("run", "sensor", "timestamp"))
    assert rows.sensor.tolist() == ["fused", "livox", "livox", "velodyne", "livox"]
    assert rows.run.tolist() == ["run1", "run1", "run1", "run1", "run2"]
    assert rows.campaign.tolist() == ["01", "01", "01", "01", "02"]
    assert rows.date.tolist() == ["2025-02-15"] * 4 + [""]
    assert rows.stage.tolist() == ["early_growth"] * 4 + [""]
    assert rows.site.tolist() == ["vineyard"] * 5
    assert rows.dataset.tolist() == ["tempo_vine"] * 5
    assert rows.zone.tolist() == ["32N"] * 5
    assert rows.timestamp.tolist() == [
        T0 + 16 * S // 10,
        T0 + S,
        T0 + 145 * S // 100,
        T0 + 102 * S // 100,
        T0 + S,
    ]
    assert rows.path[1] == str(
        layout / "vmd/vineyard/run1_01_v/pointcloud/lidar3d_1" / f"{T0 + S}.csv"
    )

    f0, f1, f2, f3 = (_utm(lat, lon) for _, lat, lon, st in FIXES if st != 0)
    expected = np.array(
        [
            f3,  # fused at 1.6 s: exactly on the last fix
            (f0 + f1)
            / 2,  # livox at 1.0 s: midway between 0.9 and 1.1 (the invalid fix at 1.0 is ignored)
            0.75 * f2 + 0.25 * f3,  # livox at 1.45 s: 0.05 s after f2, 0.15 s before f3
            0.4 * f0 + 0.6 * f1,  # velodyne at 1.02 s: 0.12 s after f0, 0.08 s before f1
            _utm(45.3725, 7.7895),  # run2 at 1.0 s: its only fix
        ]
    )
    np.testing.assert_allclose(rows.positions(), expected, rtol=0, atol=1e-6)
    # status: the nearest fix's (at 1.0 s, equidistant from 0.9 and 1.1, the later one)
    assert rows.gps_status.tolist() == [4, 4, 5, 4, 4]

    assert rep.count(report.UNPARSABLE_FOLDER) == 4
    assert rep.count(report.NON_INTEGER_SCAN) == 2
    assert rep.count(report.UNSUPPORTED_FILE) == 1
    assert rep.count(report.SCAN_WITHOUT_GPS) == 1
    assert rep.count(report.RUN_WITHOUT_GPS) == 2
    assert rep.count(report.INVALID_GPS_FIX) == 1
    assert any("'02'" in note and "campaigns.yaml" in note for note in rep.notes)
    assert "orchard" in str(rep) and "run4_01_v" in str(rep)


def test_max_gap_controls_association(layout: Path) -> None:
    manifest, rep = read_tempo_vine(layout, max_gap=5.0)
    assert len(manifest) == 6 and rep.count(report.SCAN_WITHOUT_GPS) == 0
    manifest, rep = read_tempo_vine(layout, max_gap=0.04)
    # only the fused scan (on a fix) and run2's scan at 1.0 s (on its fix) remain
    assert sorted(manifest.sensor.tolist()) == ["fused", "livox"]
    assert rep.count(report.SCAN_WITHOUT_GPS) == 4


def test_nearest_fix_when_only_one_side_is_within_gap(tmp_path: Path) -> None:
    run = tmp_path / "vmd" / "vineyard" / "run1_03_v"
    _scan(run / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    _gps(run / "gps.csv", [(0.8, 45.372, 7.789, 4), (2.0, 45.3721, 7.7891, 4)])
    manifest, _ = read_tempo_vine(tmp_path, max_gap=0.5)
    np.testing.assert_allclose(manifest.positions()[0], _utm(45.372, 7.789), atol=1e-6)


def test_load_dataset_auto_detects_and_warns(layout: Path) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        manifest, rep = load_dataset(layout, return_report=True)
    messages = [str(w.message) for w in caught if issubclass(w.category, DatasetWarning)]
    assert len(messages) == len(rep.lines()) == 7
    assert any("folder name not recognised" in m for m in messages)
    assert isinstance(rep, LoadReport) and rep.layout == "tempo_vine" and len(manifest) == 5
    via_vmd = load_dataset(layout / "vmd", warn=False)  # the vmd folder itself is accepted
    assert via_vmd.equals(manifest)
    assert load_dataset(layout, layout="tempo-vine", warn=False).equals(manifest)


def test_missing_campaigns_yaml_is_loadable_with_a_note(layout: Path) -> None:
    (layout / "campaigns.yaml").unlink()
    manifest, rep = read_tempo_vine(layout)
    assert manifest.stage.tolist() == [""] * len(manifest)
    assert any("no campaigns.yaml" in note for note in rep.notes)


def test_campaigns_yaml_nearest_wins(layout: Path) -> None:
    (layout / "vmd" / "vineyard" / "campaigns.yaml").write_text(
        "campaigns:\n  1: {date: 2025-03-01, stage: flowering}\n"
    )
    manifest, _ = read_tempo_vine(layout)
    assert set(manifest.where(campaign="01").stage.tolist()) == {"flowering"}
    assert set(manifest.where(campaign="01").date.tolist()) == {"2025-03-01"}


def test_nothing_usable_raises(tmp_path: Path) -> None:
    run = tmp_path / "vmd" / "vineyard" / "run1_01_v"
    _scan(run / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    with pytest.raises(DatasetError, match=r"no usable scans(.|\n)*run without usable GPS"):
        read_tempo_vine(tmp_path)
    _gps(run / "gps.csv", [(100.0, 45.372, 7.789, 4)])
    with pytest.raises(DatasetError, match=r"within 0\.5 s(.|\n)*outside the GPS times"):
        read_tempo_vine(tmp_path)


def test_malformed_gps_raises_naming_the_file(tmp_path: Path) -> None:
    run = tmp_path / "vmd" / "vineyard" / "run1_01_v"
    _scan(run / "pointcloud" / "lidar3d_1", f"{T0 + S}.csv")
    _gps(run / "gps.csv", [(1.0, 45.372, 7.789, 4)])
    text = (run / "gps.csv").read_text().replace("45.3720000000", "north")
    (run / "gps.csv").write_text(text)
    with pytest.raises(GpsError, match=r"gps.csv, line 2: latitude 'north'"):
        read_tempo_vine(tmp_path)
