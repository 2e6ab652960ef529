"""Generic sequences (scan folder + KITTI or CSV poses) and load_dataset's failure modes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.datasets import detect_layout, load_dataset, report
from vinelpr.datasets.layouts import LAYOUTS
from vinelpr.errors import DatasetError
from vinelpr.io import write_cloud

read_generic = LAYOUTS["generic"].read

S = 1_000_000_000


def _clouds(folder: Path, names: list[str]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        write_cloud(folder / name, np.ones((2, 4), dtype=np.float32))


def _kitti_row(tx: float, ty: float, tz: float) -> str:
    return f"1 0 0 {tx} 0 1 0 {ty} 0 0 1 {tz}"


def test_kitti_poses_match_by_sorted_index(tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    _clouds(seq / "velodyne", ["000002.bin", "000000.bin", "000010.bin"])  # numeric order 0, 2, 10
    (seq / "poses.txt").write_text(
        "\n".join(_kitti_row(i, 10 + i, 100 + i) for i in range(3)) + "\n"
    )
    manifest, rep = read_generic(seq)
    assert [Path(p).name for p in manifest.path] == ["000000.bin", "000002.bin", "000010.bin"]
    assert manifest.positions().tolist() == [[0, 10], [1, 11], [2, 12]]
    assert manifest.timestamp.tolist() == [0, S // 10, 2 * S // 10]  # no times.txt: 10 Hz
    assert manifest.sensor.tolist() == ["velodyne"] * 3
    assert manifest.run.tolist() == ["seq"] * 3
    assert manifest.zone.tolist() == [""] * 3 and manifest.gps_status.tolist() == [-1] * 3
    assert manifest.dataset.tolist() == ["generic"] * 3 and rep.total_skipped == 0

    xz, _ = read_generic(seq, plane="xz", sensor="hdl64")
    assert xz.positions().tolist() == [[0, 100], [1, 101], [2, 102]]
    assert xz.sensor.tolist() == ["hdl64"] * 3

    (seq / "times.txt").write_text("0.0\n0.1037\n0.2\n")
    timed, _ = read_generic(seq)
    assert timed.timestamp.tolist() == [0, 103_700_000, 200_000_000]


def test_kitti_odometry_layout_is_detected(tmp_path: Path) -> None:
    seq = tmp_path / "dataset" / "sequences" / "07"
    _clouds(seq / "velodyne", ["000000.bin", "000001.bin"])
    (tmp_path / "dataset" / "poses").mkdir(parents=True)
    (tmp_path / "dataset" / "poses" / "07.txt").write_text(
        _kitti_row(1, 2, 3) + "\n" + _kitti_row(4, 5, 6)
    )
    assert detect_layout(seq) == "generic"
    manifest = load_dataset(seq, plane="xz", warn=False)
    assert manifest.positions().tolist() == [[1, 3], [4, 6]]
    assert manifest.run.tolist() == ["07", "07"]


def test_kitti_pose_count_must_match(tmp_path: Path) -> None:
    _clouds(tmp_path / "scans", ["0.bin", "1.bin"])
    (tmp_path / "poses.txt").write_text(_kitti_row(0, 0, 0) + "\n")
    with pytest.raises(DatasetError, match="1 poses for 2 scans"):
        read_generic(tmp_path)


def test_csv_poses_interpolate_by_timestamp(tmp_path: Path) -> None:
    _clouds(tmp_path / "clouds", [f"{t}.pcd" for t in (1 * S, 15 * S // 10, 9 * S)])
    (tmp_path / "poses.csv").write_text("timestamp,x,y,z\n1.0,0,0,0\n2.0,10,20,1\n3.0,10,30,2\n")
    manifest, rep = read_generic(tmp_path)
    # 1.0 s: on the first pose; 1.5 s: midway (both poses 0.5 s away); 9 s: no pose within 0.5 s
    assert manifest.timestamp.tolist() == [S, 15 * S // 10]
    assert manifest.positions().tolist() == [[0, 0], [5, 10]]
    assert rep.count(report.SCAN_WITHOUT_POSE) == 1
    xz, _ = read_generic(tmp_path, plane="xz", max_gap=6.0)
    assert xz.positions().tolist() == [[0, 0], [5, 0.5], [10, 2]]


def test_csv_poses_time_units(tmp_path: Path) -> None:
    _clouds(tmp_path / "scans", ["a.npy", "b.npy"])
    (tmp_path / "times.txt").write_text("100.0 100.2\n")
    (tmp_path / "poses.csv").write_text(f"timestamp_ns,x,y\n{100 * S},1,1\n{1002 * S // 10},3,5\n")
    manifest, _ = read_generic(tmp_path)
    assert manifest.timestamp.tolist() == [100 * S, 1002 * S // 10]
    assert manifest.positions().tolist() == [[1, 1], [3, 5]]
    # headerless timestamp,x,y in seconds
    (tmp_path / "poses.csv").write_text("100.0,1,1\n100.2,3,5\n")
    assert read_generic(tmp_path)[0].positions().tolist() == [[1, 1], [3, 5]]


def test_csv_poses_need_scan_times(tmp_path: Path) -> None:
    _clouds(tmp_path / "scans", ["a.bin"])
    (tmp_path / "poses.csv").write_text("t,x,y\n1,0,0\n")
    with pytest.raises(DatasetError, match="need times"):
        read_generic(tmp_path)


def test_generic_errors(tmp_path: Path) -> None:
    _clouds(tmp_path / "a", ["0.bin"])
    _clouds(tmp_path / "b", ["0.bin"])
    (tmp_path / "poses.txt").write_text(_kitti_row(0, 0, 0) + "\n")
    with pytest.raises(DatasetError, match="several scan folders"):
        read_generic(tmp_path)
    assert len(read_generic(tmp_path, scans="b")[0]) == 1
    with pytest.raises(DatasetError, match="plane"):
        read_generic(tmp_path, scans="a", plane="yz")
    (tmp_path / "poses.txt").write_text("1 2 3 4 5\n")
    with pytest.raises(DatasetError, match="expected 12 values"):
        read_generic(tmp_path, scans="a")


# -- load_dataset failure modes ----------------------------------------------------------


def test_missing_root(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope", layout="blt")


def test_empty_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="is empty"):
        load_dataset(tmp_path)


def test_unknown_layout_and_options(tmp_path: Path) -> None:
    (tmp_path / "readme.md").write_text("hello")
    with pytest.raises(DatasetError, match="unknown dataset layout"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="unknown layout 'kitti'"):
        load_dataset(tmp_path, layout="kitti")
    (tmp_path / "vmd").mkdir()
    with pytest.raises(DatasetError, match="do not apply to layout 'tempo_vine'"):
        load_dataset(tmp_path, plane="xz")


def test_manifest_csv_loads(tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    _clouds(seq / "velodyne", ["0.bin"])
    (seq / "poses.txt").write_text(_kitti_row(3, 4, 5) + "\n")
    manifest = load_dataset(seq, warn=False)
    path = manifest.to_csv(tmp_path / "manifest.csv")
    assert load_dataset(path).equals(manifest)
