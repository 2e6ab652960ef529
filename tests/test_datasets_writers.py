"""TEMPO-VINE writers, campaign/calibration YAML and the fixture dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fixture_dataset import ORIGIN_LATLON, fixture_extrinsics, make_fixture_dataset
from vinelpr.datasets import (
    load_dataset,
    read_calibration_yaml,
    read_campaigns_yaml,
    read_gps_csv,
    write_calibration_yaml,
    write_campaigns_yaml,
)
from vinelpr.datasets.layouts import get_layout
from vinelpr.datasets.layouts.tempo_vine import write_gps_csv
from vinelpr.errors import CalibrationError, DatasetError, GpsError
from vinelpr.io import latlon_to_utm, read_cloud

S = 1_000_000_000
TEMPO_VINE = get_layout("tempo_vine")


def scan_path(root: Path, site: str, run: str, sensor: str) -> Path:
    return TEMPO_VINE.scan_folder(root, TEMPO_VINE.checked_run(site, run), sensor)


def write_scan(
    root: Path, site: str, run: str, sensor: str, stamp: int, points: np.ndarray
) -> Path:
    return TEMPO_VINE.write_scan(root, TEMPO_VINE.checked_run(site, run), sensor, stamp, points)


def test_scan_path_and_write_scan(tmp_path: Path) -> None:
    folder = scan_path(tmp_path, "vineyard", "run1_05_v", "livox")
    assert folder == tmp_path / "vmd" / "vineyard" / "run1_05_v" / "pointcloud" / "lidar3d_1"
    assert scan_path(tmp_path, "pergola", "run2_05_p", "velodyne").name == "lidar3d_0"
    assert scan_path(tmp_path, "pergola", "run2_05_p", "fused").name == "fused"
    points = np.array([[1.5, -2.25, 0.125, 7.0], [0.0, 1.0, 2.0, 3.0]], dtype=np.float32)
    path = write_scan(tmp_path, "vineyard", "run1_05_v", "livox", 1_750_000_000 * S, points)
    assert path == folder / "1750000000000000000.csv"
    assert path.read_text().splitlines()[0].replace(" ", "").lower() == "x,y,z,intensity"
    np.testing.assert_array_equal(read_cloud(path), points)
    assert [p.name for p in folder.iterdir()] == [path.name]  # no temporary left behind


@pytest.mark.parametrize(
    ("site", "run", "sensor", "message"),
    [
        ("orchard", "run1_05_v", "livox", "site"),
        ("vineyard", "run4_05_v", "livox", "does not match"),
        ("vineyard", "run1_05_p", "livox", "expects _v"),
        ("vineyard", "run1_05_v", "../x", "sensor"),
    ],
)
def test_writer_rejects_bad_names(
    tmp_path: Path, site: str, run: str, sensor: str, message: str
) -> None:
    with pytest.raises(DatasetError, match=message):
        scan_path(tmp_path, site, run, sensor)


def test_write_scan_rejects_bad_timestamp(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="timestamp"):
        write_scan(tmp_path, "vineyard", "run1_05_v", "livox", -1, np.zeros((1, 4)))


def test_gps_csv_round_trip(tmp_path: Path) -> None:
    stamps = np.array([3 * S, S, 2 * S], dtype=np.int64) + 1_750_000_000 * S
    lat = np.array([45.3720012345, 45.372, 45.3720006])
    lon = np.array([7.789, 7.7890001, 7.7890002])
    path = write_gps_csv(
        tmp_path / "gps.csv",
        stamps,
        lat,
        lon,
        [250.0, 251.5, 252.25],
        status=[4, 0, 5],
        segment=[0, 0, 1],
    )
    assert (
        path.read_text().splitlines()[0] == "timestamp,latitude,longitude,altitude,status,segment"
    )
    track = read_gps_csv(path)
    # sorted by time, the status-0 fix dropped
    assert track.timestamps.tolist() == [stamps[2], stamps[0]]
    np.testing.assert_allclose(track.latitude, [lat[2], lat[0]], rtol=0, atol=1e-10)
    np.testing.assert_allclose(track.longitude, [lon[2], lon[0]], rtol=0, atol=1e-10)
    assert track.altitude.tolist() == [252.25, 250.0]
    assert track.status.tolist() == [5, 4] and track.num_invalid == 1
    no_status = write_gps_csv(tmp_path / "g2.csv", stamps, lat, lon, np.zeros(3))
    assert no_status.read_text().splitlines()[0] == "timestamp,latitude,longitude,altitude"
    assert read_gps_csv(no_status).status.tolist() == [1, 1, 1]
    with pytest.raises(DatasetError, match="integer nanoseconds"):
        write_gps_csv(tmp_path / "g3.csv", stamps / 1e9, lat, lon, np.zeros(3))
    with pytest.raises(DatasetError, match="latitude"):
        write_gps_csv(tmp_path / "g3.csv", stamps, lat[:2], lon, np.zeros(3))


def test_gps_header_normalisation_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "gps.csv"
    path.write_text(" #Time [s] ,Lat , LON,Fix Quality\n1.5, 45.00001, 7.1, 4\n1.25,45.0,7.1,2\n")
    track = read_gps_csv(path)
    assert track.timestamps.tolist() == [1_250_000_000, 1_500_000_000]
    assert track.latitude.tolist() == [45.0, 45.00001] and track.status.tolist() == [2, 4]
    path.write_text("timestamp,latitude\n1,45\n")
    with pytest.raises(GpsError, match="longitude"):
        read_gps_csv(path)
    path.write_text("timestamp,latitude,longitude\n1,95,7\n")
    with pytest.raises(GpsError, match="out of range"):
        read_gps_csv(path)
    path.write_text("timestamp,latitude,longitude\n1,45,7,3\n")
    with pytest.raises(GpsError, match="line 2: 4 fields"):
        read_gps_csv(path)
    with pytest.raises(GpsError, match="cannot read"):
        read_gps_csv(tmp_path / "missing.csv")


def test_campaigns_yaml_round_trip_and_validation(tmp_path: Path) -> None:
    path = write_campaigns_yaml(
        tmp_path, {"01": ("2025-02-15", "early_growth"), "05": ("2025-06-25", "flowering")}
    )
    table = read_campaigns_yaml(path)
    assert {k: (c.date, c.stage) for k, c in table.items()} == {
        "01": ("2025-02-15", "early_growth"),
        "05": ("2025-06-25", "flowering"),
    }
    with pytest.raises(DatasetError, match="stage 'summer'"):
        write_campaigns_yaml(tmp_path, {"01": ("2025-02-15", "summer")})
    with pytest.raises(DatasetError, match="YYYY-MM-DD"):
        write_campaigns_yaml(tmp_path, {"01": ("15/02/2025", "flowering")})
    path.write_text("campaigns:\n  '01': {date: 2025-02-15, colour: red}\n")
    with pytest.raises(DatasetError, match="unknown keys"):
        read_campaigns_yaml(path)
    path.write_text("campaigns: [1, 2]\n")
    with pytest.raises(DatasetError, match="mapping"):
        read_campaigns_yaml(path)


def _transform(angle: float, translation: tuple[float, float, float]) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    matrix = np.eye(4)
    matrix[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    matrix[:3, 3] = translation
    return matrix


def test_calibration_round_trip(tmp_path: Path) -> None:
    velodyne = _transform(0.3, (0.1, -0.2, 0.25))
    write_calibration_yaml(tmp_path, {"velodyne": velodyne})
    extrinsics = read_calibration_yaml(tmp_path)
    assert sorted(extrinsics) == ["livox", "velodyne"]
    np.testing.assert_array_equal(extrinsics["velodyne"], velodyne)
    np.testing.assert_array_equal(extrinsics["livox"], np.eye(4))
    # nearest wins: a site-level file overrides the root's
    site = tmp_path / "vmd" / "pergola"
    site.mkdir(parents=True)
    write_calibration_yaml(site, {"velodyne": np.eye(4)})
    np.testing.assert_array_equal(
        read_calibration_yaml(tmp_path, site="pergola")["velodyne"], np.eye(4)
    )
    np.testing.assert_array_equal(read_calibration_yaml(tmp_path)["velodyne"], velodyne)


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        (np.diag([1.1, 1.0, 1.0, 1.0]), "orthonormal"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), "determinant"),
        (np.eye(3), "4x4"),
        (np.vstack((np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0])), "last row"),
        (np.full((4, 4), np.nan), "non-finite"),
    ],
)
def test_calibration_rejects_non_rigid(tmp_path: Path, matrix: np.ndarray, message: str) -> None:
    (tmp_path / "calibration.yaml").write_text(
        f"common_frame: livox\nT_common_velodyne: {matrix.tolist()}\n".replace("nan", ".nan")
    )
    with pytest.raises(CalibrationError, match=message):
        read_calibration_yaml(tmp_path / "calibration.yaml")
    with pytest.raises(CalibrationError, match=message):
        write_calibration_yaml(tmp_path / "out", {"velodyne": matrix})


def test_calibration_other_errors(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match=r"no calibration\.yaml"):
        read_calibration_yaml(tmp_path)
    (tmp_path / "calibration.yaml").write_text(
        "common_frame: livox\nT_common_livox: " + str(_transform(0.1, (0, 0, 0)).tolist())
    )
    with pytest.raises(CalibrationError, match="identity"):
        read_calibration_yaml(tmp_path)
    (tmp_path / "calibration.yaml").write_text("extrinsic_velodyne: [1]\n")
    with pytest.raises(CalibrationError, match="unknown key"):
        read_calibration_yaml(tmp_path)


def test_fixture_dataset(tmp_path: Path) -> None:
    campaigns = {"02": ("2025-03-15", "early_growth"), "06": ("2025-07-05", "flowering")}
    root = make_fixture_dataset(
        tmp_path / "a", seed=1, campaigns=campaigns, lanes=2, row_length=6.0
    )
    manifest, rep = load_dataset(root, return_report=True)
    assert rep.total_skipped == 0 and rep.notes == []
    assert manifest.unique("sensor").tolist() == ["livox", "velodyne"]
    assert manifest.where(campaign="02").unique("run").tolist() == [
        "run1",
        "run2",
    ]  # run3 from 05 on
    assert manifest.where(campaign="06").unique("run").tolist() == ["run1", "run2", "run3"]
    assert set(zip(manifest.campaign.tolist(), manifest.stage.tolist(), strict=True)) == {
        ("02", "early_growth"),
        ("06", "flowering"),
    }
    # positions lie within the small field next to the origin
    east, north, zone = latlon_to_utm(np.array([ORIGIN_LATLON[0]]), np.array([ORIGIN_LATLON[1]]))
    assert manifest.zone.tolist() == [zone] * len(manifest)
    offsets = manifest.positions() - [east[0], north[0]]
    assert np.all(np.abs(offsets) < 15.0)
    scan = read_cloud(manifest.path[0])
    assert scan.shape[1] == 4 and 50 <= len(scan) <= 400
    calibration = read_calibration_yaml(root)
    np.testing.assert_allclose(
        calibration["velodyne"], fixture_extrinsics()["velodyne"], atol=1e-12
    )
    # deterministic: the same arguments write the same bytes
    again = make_fixture_dataset(
        tmp_path / "b", seed=1, campaigns=campaigns, lanes=2, row_length=6.0
    )
    files_a = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    assert files_a == files_b
    assert all((root / f).read_bytes() == (again / f).read_bytes() for f in files_a)
    other = make_fixture_dataset(
        tmp_path / "c", seed=2, campaigns=campaigns, lanes=2, row_length=6.0
    )
    assert (other / files_a[-1]).read_bytes() != (root / files_a[-1]).read_bytes()
