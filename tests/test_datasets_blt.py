"""BLT export reader on a layout built by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.datasets import load_dataset, report
from vinelpr.datasets.layouts import LAYOUTS
from vinelpr.errors import DatasetError
from vinelpr.io import latlon_to_utm, write_cloud

read_blt = LAYOUTS["blt"].read

S = 1_000_000_000
T0 = 1_646_128_800 * S  # 2022-03-01 10:00:00 UTC
HEADER = (
    "#timestamp [ns], latitude, longitude, altitude, covariance_d1, covariance_d2, "
    "covariance_d3, status"
)


def _session(site_dir: Path, name: str, scans: list[int], fixes: list[tuple] | None) -> Path:
    session = site_dir / name
    data = session / "robot0" / "lidar_3d" / "data"
    data.mkdir(parents=True)
    for stamp in scans:
        write_cloud(data / f"{stamp}.csv", np.ones((2, 4), dtype=np.float32))
    if fixes is not None:
        gps = session / "robot0" / "gps0" / "data.csv"
        gps.parent.mkdir(parents=True)
        rows = [
            f"{T0 + round(t * S)}, {lat}, {lon}, 60.0, 0.01, 0.01, 0.04, {st}"
            for t, lat, lon, st in fixes
        ]
        gps.write_text("\n".join([HEADER, *rows]) + "\n")
    return session


def _utm(lat: float, lon: float) -> np.ndarray:
    e, n, _ = latlon_to_utm(np.array([lat]), np.array([lon]), zone="34N")
    return np.array([float(e[0]), float(n[0])])


@pytest.fixture
def layout(tmp_path: Path) -> Path:
    site = tmp_path / "blt" / "ktima"
    _session(
        site,
        "2022-03-01-10-00-00",
        [T0 + S, T0 + 2 * S],
        # NavSatStatus: 2 GBAS, -1 no fix (ignored), 0 fix
        [
            (0.8, 40.5600, 22.9800, 2),
            (1.0, 41.0, 23.0, -1),
            (1.2, 40.56002, 22.98002, 0),
            (2.0, 40.56010, 22.98010, 0),
        ],
    )
    _session(site, "2022-05-10-09-30-00", [T0 + S], [(1.0, 40.5620, 22.9820, 1)])
    _session(site, "2022-06-01-08-00-00", [T0 + S], None)  # no GPS
    _session(site, "session-a", [T0 + S], [(1.0, 40.56, 22.98, 0)])  # bad name
    (site / "campaigns.yaml").write_text(
        "campaigns:\n  2022-03-01: {stage: early_growth}\n"
        '  "2022-05-10-09-30-00": {date: "2022-05-10", stage: flowering}\n'
    )
    return tmp_path


def test_blt_rows(layout: Path) -> None:
    manifest, rep = read_blt(layout)
    assert len(manifest) == 3
    assert manifest.dataset.tolist() == ["blt"] * 3
    assert manifest.site.tolist() == ["ktima"] * 3
    assert manifest.sensor.tolist() == ["ouster"] * 3
    assert manifest.campaign.tolist() == ["2022-03-01-10-00-00"] * 2 + ["2022-05-10-09-30-00"]
    assert manifest.run.tolist() == manifest.campaign.tolist()
    assert manifest.date.tolist() == ["2022-03-01", "2022-03-01", "2022-05-10"]
    assert manifest.stage.tolist() == ["early_growth", "early_growth", "flowering"]
    assert manifest.timestamp.tolist() == [T0 + S, T0 + 2 * S, T0 + S]
    assert manifest.zone.tolist() == ["34N"] * 3
    expected = [
        (_utm(40.5600, 22.9800) + _utm(40.56002, 22.98002)) / 2,  # midway between 0.8 s and 1.2 s
        _utm(40.56010, 22.98010),
        _utm(40.5620, 22.9820),
    ]
    np.testing.assert_allclose(manifest.positions(), expected, rtol=0, atol=1e-6)
    # NavSatStatus mapped to NMEA codes: 0 fix -> 1, 1 SBAS -> 2; ties go to the later fix
    assert manifest.gps_status.tolist() == [1, 1, 2]
    assert rep.count(report.RUN_WITHOUT_GPS) == 1
    assert rep.count(report.UNPARSABLE_FOLDER) == 1
    assert rep.count(report.INVALID_GPS_FIX) == 1


def test_blt_nmea_status_convention(layout: Path) -> None:
    manifest, rep = read_blt(layout, status_convention="nmea", max_gap=0.1)
    # NMEA: -1 and 0 are invalid, so only the 0.8 s fix (status 2) of session one remains,
    # too far from both of its scans; session two keeps its fix (status 1).
    assert manifest.campaign.tolist() == ["2022-05-10-09-30-00"]
    assert manifest.gps_status.tolist() == [1]
    assert rep.count(report.INVALID_GPS_FIX) == 3
    assert rep.count(report.SCAN_WITHOUT_GPS) == 2


def test_blt_auto_detect_and_no_stage_table(layout: Path) -> None:
    (layout / "blt" / "ktima" / "campaigns.yaml").unlink()
    manifest, rep = load_dataset(layout, return_report=True, warn=False)
    assert rep.layout == "blt"
    assert manifest.stage.tolist() == [""] * 3
    assert any("stages are empty" in note for note in rep.notes)


def test_blt_without_any_gps_raises(tmp_path: Path) -> None:
    _session(tmp_path / "blt" / "site", "2022-06-01-08-00-00", [T0 + S], None)
    with pytest.raises(DatasetError, match="no usable scans in BLT export"):
        read_blt(tmp_path)
