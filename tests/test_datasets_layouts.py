"""The layout registry: one protocol, each layout writes what it reads, and fusion,
localisation streams and summaries work on every layout that has the sensors."""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from fixture_dataset import as_generic_sequences, fixture_extrinsics, make_fixture_dataset
from vinelpr.datasets import format_summary, load_dataset, summarize
from vinelpr.datasets.calibration import write_calibration_yaml
from vinelpr.datasets.layouts import (
    LAYOUT_NAMES,
    LAYOUTS,
    GpsFixes,
    GpsLayout,
    RunFolder,
    RunId,
    detect,
    get_layout,
)
from vinelpr.datasets.layouts.base import subfolders
from vinelpr.datasets.layouts.tempo_vine import write_gps_csv
from vinelpr.datasets.report import LoadReport
from vinelpr.errors import DatasetError
from vinelpr.fusion.dataset import fuse_dataset
from vinelpr.io import latlon_to_utm, read_cloud, utm_to_latlon, write_cloud
from vinelpr.localize.stream import open_stream
from vinelpr.training.config import TrainingRunConfig

S = 1_000_000_000


def test_registry_is_the_one_spelling() -> None:
    assert LAYOUT_NAMES == ("tempo_vine", "blt", "generic")
    assert get_layout("tempo-vine") is LAYOUTS["tempo_vine"]  # older saved configs
    with pytest.raises(DatasetError, match=r"unknown layout 'kitti'.*tempo_vine"):
        get_layout("kitti")
    old = TrainingRunConfig.model_validate({"data": {"layout": "tempo-vine"}})
    assert old.data.layout == "tempo_vine"
    with pytest.raises(ValueError, match="unknown layout 'kitti'"):
        TrainingRunConfig.model_validate({"data": {"layout": "kitti"}})


def _fixes(n: int, t0: int) -> GpsFixes:
    east = 500_000.0 + np.arange(n, dtype=float)
    lat, lon = utm_to_latlon(east, np.full(n, 4_500_000.0), "33N")
    return GpsFixes(
        timestamps=t0 + np.arange(n, dtype=np.int64) * S // 10,
        latitude=np.asarray(lat),
        longitude=np.asarray(lon),
        altitude=np.zeros(n),
        status=np.full(n, 4, dtype=np.int64),
    )


@pytest.mark.parametrize(
    ("name", "run", "sensor"),
    [
        ("tempo_vine", RunId("vineyard", "05", "run2"), "livox"),
        ("blt", RunId("farm", "2022-03-23-08-15-00", "2022-03-23-08-15-00"), "ouster"),
    ],
)
def test_gps_layouts_read_what_they_write(
    tmp_path: Path, name: str, run: RunId, sensor: str
) -> None:
    layout = get_layout(name)
    t0 = 1_650_000_000 * S
    fixes = _fixes(20, t0)
    layout.write_gps(tmp_path, run, fixes)
    written = [
        layout.write_scan(tmp_path, run, sensor, t0 + k * S // 2, np.ones((3, 4), np.float32))
        for k in range(4)
    ]
    assert all(path.parent == layout.scan_folder(tmp_path, run, sensor) for path in written)
    assert detect(tmp_path) is layout
    manifest = load_dataset(tmp_path, warn=False)
    assert RunId.of((manifest.site[0], manifest.campaign[0], manifest.run[0])) == run
    assert manifest.sensor.tolist() == [sensor] * 4
    assert sorted(manifest.path.tolist()) == sorted(str(p) for p in written)
    # positions: the fixes at 0, 0.5, 1.0, 1.5 s lie 0, 5, 10, 15 m east of the first
    east, _, _ = latlon_to_utm(fixes.latitude[:1], fixes.longitude[:1], "33N")
    np.testing.assert_allclose(manifest.easting - float(east[0]), [0, 5, 10, 15], atol=1e-3)
    (found,) = layout.runs(tmp_path)
    assert found.id == run and found.gps == layout.gps_file(tmp_path, run)


def test_fast_lio_keyframe_folder_reads_as_generic(tmp_path: Path) -> None:
    # what FAST-LIO / LIO-SAM leave: Scans/<index>.pcd, optimized_poses.txt (KITTI rows)
    # and times.txt, next to a global map in PCD/ that must not be taken for a sensor
    for k in range(3):
        write_cloud(tmp_path / "Scans" / f"{k}.pcd", np.ones((4, 4), np.float32))
    write_cloud(tmp_path / "PCD" / "scans.pcd", np.ones((50, 4), np.float32))
    rows = [f"1 0 0 {2.0 * k} 0 1 0 {-1.0 * k} 0 0 1 0" for k in range(3)]
    (tmp_path / "optimized_poses.txt").write_text("\n".join(rows) + "\n")
    (tmp_path / "times.txt").write_text("100.0\n100.5\n101.0\n")
    assert detect(tmp_path).name == "generic"
    manifest, report = load_dataset(tmp_path, return_report=True, warn=False)
    assert manifest.sensor.tolist() == ["lidar"] * 3  # named after the data, not "Scans"
    assert manifest.positions().tolist() == [[0, 0], [2, -1], [4, -2]]
    assert manifest.timestamp.tolist() == [100 * S, 100 * S + S // 2, 101 * S]
    text = format_summary(summarize(manifest, report))
    assert "1970" not in text and "100.0 s .. 101.0 s" in text and "local metres" in text
    with pytest.raises(DatasetError, match="3 poses for 1 scans"):  # --scans chooses
        load_dataset(tmp_path, scans="PCD", poses="optimized_poses.txt", warn=False)


def test_fuse_and_stream_work_on_generic_sequences(tmp_path: Path) -> None:
    tempo = tmp_path / "tempo"
    make_fixture_dataset(
        tempo, runs=("run1", "run2"), campaigns={"05": ("2025-06-25", "flowering")}
    )
    generic = as_generic_sequences(tempo, tmp_path / "generic")
    assert detect(generic).name == "generic"
    before = load_dataset(generic, warn=False)
    assert sorted(set(before.run)) == ["run1_05", "run2_05"]
    assert sorted(set(before.sensor)) == ["livox", "velodyne"]

    tempo_report = fuse_dataset(tempo, progress=False)
    generic_report = fuse_dataset(generic, progress=False)
    assert generic_report.pairs == tempo_report.pairs > 0
    fused = load_dataset(generic, warn=False).where(sensor="fused")
    assert len(fused) == generic_report.pairs
    assert all(Path(p).parent.name == "fused" for p in fused.path)
    # the same pair fused in either layout gives the same file
    tempo_fused = load_dataset(tempo, warn=False).where(sensor="fused")
    by_stamp = {int(t): p for t, p in zip(tempo_fused.timestamp, tempo_fused.path, strict=True)}
    for stamp, path in zip(fused.timestamp[:3], fused.path[:3], strict=True):
        with np.load(path) as ours, np.load(by_stamp[int(stamp)]) as theirs:
            np.testing.assert_array_equal(ours["points"], theirs["points"])

    # a fused copy in another folder loads on its own (poses copied beside)
    elsewhere = fuse_dataset(generic / "run2_05", tmp_path / "copy" / "run2_05", progress=False)
    copied = load_dataset(tmp_path / "copy" / "run2_05", warn=False)
    assert set(copied.sensor) == {"fused"} and len(copied) == elsewhere.pairs

    with open_stream(generic, ("livox", "velodyne")) as stream:
        assert stream.report.runs == ["run1_05", "run2_05"]
        assert len(stream) == tempo_report.pairs
        assert all(frame.has_gps for frame in stream)  # positions in local metres
    with open_stream(generic / "run1_05", ("fused",)) as stream:
        assert len(stream) == len(fused.where(run="run1_05"))


def test_blt_has_one_sensor_to_fuse(tmp_path: Path) -> None:
    layout = get_layout("blt")
    run = RunId("farm", "2022-03-23-08-15-00", "2022-03-23-08-15-00")
    layout.write_gps(tmp_path, run, _fixes(5, 0))
    layout.write_scan(tmp_path, run, "ouster", 0, np.ones((2, 4), np.float32))
    with pytest.raises(DatasetError, match="one sensor per run"):
        fuse_dataset(tmp_path, progress=False)
    with pytest.raises(DatasetError, match="ouster scans only"):
        layout.scan_folder(tmp_path, run, "livox")


class FlatLayout(GpsLayout):
    """A new layout in one class: ``<root>/flat/<run>/<sensor>/<ns>.npz`` + ``gps.csv``."""

    name = "flat"
    title = "flat export"
    signature = "flat/ folder"
    gps_name = "gps.csv"

    def find(self, root: Path) -> Path | None:
        return root / "flat" if (root / "flat").is_dir() else None

    def base(self, root: str | os.PathLike[str]) -> Path:
        return Path(root) / "flat"

    def parse_run(self, site: str, folder_name: str) -> RunId | None:
        return RunId("", "", folder_name)

    def run_folder(self, root: str | os.PathLike[str], run: RunId) -> Path:
        return self.base(root) / run.run

    def scan_folder(self, root: str | os.PathLike[str], run: RunId, sensor: str) -> Path:
        return self.run_folder(root, run) / sensor

    def gps_file(self, root: str | os.PathLike[str], run: RunId) -> Path:
        return self.run_folder(root, run) / "gps.csv"

    def runs(
        self, root: str | os.PathLike[str], report: LoadReport | None = None
    ) -> list[RunFolder]:
        return [
            RunFolder(
                RunId("", "", d.name), d, d.name, {s.name: s for s in subfolders(d)}, d / "gps.csv"
            )
            for d in subfolders(self.base(root))
        ]

    def campaign_info(self, base: Path, runs: Sequence[RunFolder], report: LoadReport) -> dict:
        return {}

    def write_gps(self, root: str | os.PathLike[str], run: RunId, fixes: GpsFixes) -> Path:
        path = self.gps_file(root, run)
        return write_gps_csv(
            path, fixes.timestamps, fixes.latitude, fixes.longitude, fixes.altitude, fixes.status
        )


def test_a_new_layout_is_one_class_and_one_registry_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(LAYOUTS, "flat", FlatLayout())  # the registry line
    tempo = tmp_path / "tempo"
    make_fixture_dataset(tempo, runs=("run1",), campaigns={"05": ("2025-06-25", "flowering")})
    source = load_dataset(tempo, warn=False)
    flat = tmp_path / "flat_data"
    layout = get_layout("flat")
    for (_, _, run_name), rows in source.groups(("site", "campaign", "run")):
        run = RunId("", "", run_name)
        scans = source.select(rows)
        for stamp, path, sensor in zip(scans.timestamp, scans.path, scans.sensor, strict=True):
            layout.write_scan(flat, run, sensor, int(stamp), read_cloud(path), "npz")
        gps = next(r.gps for r in get_layout("tempo_vine").runs(tempo) if r.id.run == run_name)
        shutil.copy2(gps, layout.gps_file(flat, run))
    write_calibration_yaml(flat, fixture_extrinsics(), common_frame="livox")
    manifest = load_dataset(flat, warn=False)
    assert manifest.dataset.tolist() == ["flat"] * len(source)
    np.testing.assert_allclose(np.sort(manifest.easting), np.sort(source.easting))
    assert fuse_dataset(flat, progress=False).pairs == fuse_dataset(tempo, progress=False).pairs
    with open_stream(flat, ("livox", "velodyne")) as stream:
        assert len(stream) > 0 and stream.report.runs == ["run1"]
