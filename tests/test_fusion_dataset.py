"""`vinelpr fuse`: a fused pseudo-sensor written into (or beside) a dataset."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fixture_dataset import make_fixture_dataset
from vinelpr.cli import main
from vinelpr.config import FusionConfig
from vinelpr.datasets import load_dataset, read_calibration_yaml
from vinelpr.errors import CalibrationError, DatasetError
from vinelpr.fusion import fuse_livox_velodyne
from vinelpr.fusion.dataset import fuse_dataset, relative_extrinsic
from vinelpr.io import read_cloud


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fixture") / "data"
    make_fixture_dataset(root, runs=("run1", "run2"), campaigns={"05": ("2025-06-25", "flowering")})
    return root


def test_fused_sensor_written_beside_and_loadable(fixture_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "data"
    shutil.copytree(fixture_root, root)
    report = fuse_dataset(root, progress=False)
    manifest = load_dataset(root, warn=False)
    livox = manifest.where(sensor="livox")
    fused = manifest.where(sensor="fused")
    assert report.pairs == len(livox) == len(fused) and report.written == report.pairs
    np.testing.assert_array_equal(np.sort(fused.timestamp), np.sort(livox.timestamp))
    np.testing.assert_allclose(fused.positions(), livox.positions())

    # The file equals the in-memory fusion of the same pair.
    velodyne = manifest.where(sensor="velodyne")
    index = int(np.argsort(livox.timestamp)[3])
    stamp = livox.timestamp[index]
    partner = int(np.argmin(np.abs(velodyne.timestamp - stamp)))
    expected = fuse_livox_velodyne(
        read_cloud(livox.path[index]),
        read_cloud(velodyne.path[partner]),
        relative_extrinsic(read_calibration_yaml(root)),
    )
    path = fused.path[int(np.flatnonzero(fused.timestamp == stamp)[0])]
    with np.load(path, allow_pickle=False) as data:
        np.testing.assert_array_equal(data["points"], expected.points)
        np.testing.assert_array_equal(data["source"], expected.source)
    np.testing.assert_array_equal(read_cloud(path)[:, :3], expected.points)

    stats = json.loads((root / "fusion_stats.json").read_text())
    stage = stats["per_stage"]["flowering"]
    assert stage["scans"] == report.pairs
    assert stats["total_livox"] + stats["total_velodyne"] == stats["total_points"]
    bands = stage["points_per_band"]
    assert bands["[0, 5)"]["velodyne"] == 0 and bands[">= 40"]["livox"] == 0

    again = fuse_dataset(root, progress=False)
    assert again.written == 0 and again.reused == report.pairs
    assert again.stats["total_points"] == stats["total_points"]


def test_fused_mirror_is_a_dataset_of_its_own(fixture_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "fused"
    report = fuse_dataset(fixture_root, out, FusionConfig(split_range=6.0), progress=False)
    manifest = load_dataset(out, warn=False)
    assert set(manifest.unique("sensor")) == {"fused"} and len(manifest) == report.pairs
    assert set(manifest.unique("stage")) == {"flowering"}
    assert json.loads((out / "fusion_stats.json").read_text())["config"]["split_range"] == 6.0


def test_unpaired_scans_are_counted_not_paired_far_away(fixture_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "data"
    shutil.copytree(fixture_root, root)
    velodyne_files = sorted(root.glob("vmd/*/*/pointcloud/lidar3d_0/*.csv"))
    removed = velodyne_files[::3]
    for file in removed:
        file.unlink()
    report = fuse_dataset(root, progress=False)
    # Scans are 1 s apart: a Livox scan whose partner is gone has none within 50 ms.
    assert report.unpaired_livox == len(removed)
    assert report.pairs == len(velodyne_files) - len(removed)
    assert report.unused_velodyne == 0
    assert "unpaired Livox scans" in str(report)


def test_missing_calibration_and_sensor_are_clear_errors(
    fixture_root: Path, tmp_path: Path
) -> None:
    root = tmp_path / "data"
    shutil.copytree(fixture_root, root)
    (root / "calibration.yaml").unlink()
    with pytest.raises((CalibrationError, DatasetError)):
        fuse_dataset(root, progress=False)
    with pytest.raises(CalibrationError, match="velodyne"):
        relative_extrinsic({"livox": np.eye(4)})


def test_fuse_command(fixture_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "fused"
    result = CliRunner().invoke(
        main, ["fuse", str(fixture_root), "--out", str(out), "--set", "fusion.voxel_size=0.2"]
    )
    assert result.exit_code == 0, result.output
    assert "scan pairs" in result.output
    bad = CliRunner().invoke(main, ["fuse", str(fixture_root), "--set", "fusion.split=3"])
    assert bad.exit_code == 1 and "fusion.split: unknown key" in bad.output


def test_fusion_on_simulated_scan_pairs(tiny_sim_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "fused"
    report = fuse_dataset(tiny_sim_root, out, progress=False)
    source = load_dataset(tiny_sim_root, warn=False)
    assert report.pairs == len(source.where(sensor="livox")) and report.unpaired_livox == 0
    fused = load_dataset(out, warn=False)
    for path in fused.path[:5]:
        with np.load(path, allow_pickle=False) as data:
            points, labels = data["points"], data["source"]
        ranges = np.hypot(points[:, 0], points[:, 1])
        assert np.all(ranges[labels == 0] < 10.0 + 0.2)
        assert np.all(ranges[labels == 1] >= 10.0 - 0.2)
        # Both sensors contribute in a vineyard row: Livox near, Velodyne far.
        assert (labels == 0).sum() > 100 and (labels == 1).sum() > 100
        voxels = np.floor(points.astype(np.float64) / 0.1).astype(np.int64)
        assert np.unique(voxels, axis=0).shape[0] == len(points)


def test_relative_dataset_paths_work(
    fixture_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copytree(fixture_root, tmp_path / "data")
    monkeypatch.chdir(tmp_path)
    report = fuse_dataset(Path("data"), Path("fused"), progress=False)
    assert report.pairs > 0
    assert len(load_dataset(tmp_path / "fused", warn=False)) == report.pairs
