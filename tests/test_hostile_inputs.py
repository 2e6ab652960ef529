"""Hostile and careless inputs that need no trained model: configuration files and
overrides, text encodings, array files, GPS tracks, dataset folders and ROS bags.

Every case builds the bad input, runs the command (or the library call behind it) and
checks the message, the exit status and that nothing was lost or overwritten. The
cases that need a trained run are in ``test_hostile_runs.py``.
"""

from __future__ import annotations

import io
import json
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fixture_dataset import make_fixture_dataset
from hostile_files import Member, bomb_member, npy_header, zip_bytes
from vinelpr.cli import main
from vinelpr.config import load_config
from vinelpr.datasets import load_dataset
from vinelpr.datasets.layouts.tempo_vine import write_gps_csv
from vinelpr.datasets.report import SCAN_IS_FOLDER
from vinelpr.errors import CloudFormatError, ConfigError, GpsError, VinelprError
from vinelpr.io import read_cloud, utm_to_latlon
from vinelpr.io.arrays import MAX_ARRAY_BYTES, load_npz
from vinelpr.preprocess.voxel import group_by_voxel, voxel_downsample
from vinelpr.training import TrainingRunConfig

CAMPAIGN = {"05": ("2025-06-25", "flowering")}


def _cli(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output


def _error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, output
    assert "Traceback" not in output, output
    return lines[0]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small Livox + Velodyne dataset (copy it before changing it)."""
    return make_fixture_dataset(tmp_path_factory.mktemp("hostile") / "data", campaigns=CAMPAIGN)


def _copy(tree: Path, target: Path) -> Path:
    import shutil

    shutil.copytree(tree, target)
    return target


# -- configuration files and overrides ---------------------------------------------------


def test_duplicate_yaml_key_is_an_error(tmp_path: Path) -> None:
    config = tmp_path / "train.yaml"
    config.write_text(f"run:\n  runs_dir: {tmp_path / 'runs'}\ntrain:\n  lr: 0.001\n  lr: 0.01\n")
    code, output = _cli("train", "--config", config)
    assert code == 1
    assert "duplicate key 'lr' (line 5, column 3)" in _error_line(output)
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("train.epochs=true", "train.epochs: Value error, expected a number, got the boolean true"),
        ("train.milestones=[true]", "train.milestones: Value error, expected a number"),
        ("train.lr=.inf", "train.lr: Input should be a finite number"),
        ("train.lr=.nan", "train.lr: Input should be a finite number"),
        ("train.lr=5", "train.lr: Input should be less than or equal to 1"),
        ("fusion.voxel_size=1e-300", "fusion.voxel_size: Input should be greater than or equal"),
        ("fusion.voxel_size=.inf", "fusion.voxel_size: Input should be a finite number"),
        ("preprocess.quantization=1e-300", "preprocess.quantization: Input should be greater"),
        ("data.positive_radius=.inf", "data.positive_radius: Input should be a finite number"),
        ("fusion.split_range=100", "need min_range < split_range <= max_range"),
        ("validation.radius=-1", "validation.radius: Input should be greater than 0"),
    ],
)
def test_config_numbers_are_strict_finite_and_in_range(
    tmp_path: Path, override: str, message: str
) -> None:
    code, output = _cli("train", "--set", f"run.runs_dir={tmp_path / 'runs'}", "--set", override)
    assert code == 1
    assert message in _error_line(output)
    assert not (tmp_path / "runs").exists()


def test_fuse_refuses_overflowing_voxel_sizes(dataset: Path, tmp_path: Path) -> None:
    for value in ("1e-300", ".inf"):
        code, output = _cli(
            "fuse", dataset, "--out", tmp_path / "fused", "--set", f"fusion.voxel_size={value}"
        )
        assert code == 1 and "fusion.voxel_size" in _error_line(output)
    assert not (tmp_path / "fused").exists()


@pytest.mark.parametrize("voxel", [1e-300, 1e-12, float("inf"), float("nan"), 0.0])
def test_voxel_grid_refuses_overflow_instead_of_merging_points(voxel: float) -> None:
    points = np.random.default_rng(0).uniform(-30, 30, (500, 3)).astype(np.float32)
    with pytest.raises(VinelprError, match="voxel"):
        voxel_downsample(points, voxel)
    with pytest.raises(VinelprError, match="voxel"):
        group_by_voxel(points, voxel)
    assert len(voxel_downsample(points, 0.1)) == 500  # a sane size keeps every point


def test_billion_laughs_yaml_fails_fast(tmp_path: Path) -> None:
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    config = tmp_path / "laughs.yaml"
    config.write_text("\n".join(lines) + "\n")
    assert config.stat().st_size < 1000
    start = time.perf_counter()
    code, output = _cli("train", "--config", config, "--set", f"run.runs_dir={tmp_path / 'r'}")
    assert time.perf_counter() - start < 5.0
    assert code == 1
    assert "YAML aliases (*a0) are not allowed" in _error_line(output)


def test_recursive_yaml_alias_is_an_error(tmp_path: Path) -> None:
    config = tmp_path / "loop.yaml"
    config.write_text("train: &loop\n  milestones: *loop\n")
    code, output = _cli("train", "--config", config)
    assert code == 1 and "aliases (*loop) are not allowed" in _error_line(output)
    with pytest.raises(ConfigError, match="aliases"):
        load_config(None, ["train.milestones=&x [*x]"], schema=TrainingRunConfig)


def test_non_utf8_config_campaigns_and_gps(dataset: Path, tmp_path: Path) -> None:
    config = tmp_path / "latin1.yaml"
    config.write_bytes("run:\n  name: vigne_\xe9t\xe9\n".encode("latin-1"))
    code, output = _cli("train", "--config", config)
    line = _error_line(output)
    assert code == 1 and f"{config} is not UTF-8 text (byte 0xe9 on line 2)" in line

    data = _copy(dataset, tmp_path / "data")
    campaigns = data / "campaigns.yaml"
    campaigns.write_bytes(campaigns.read_bytes() + "# r\xe9colte\n".encode("latin-1"))
    code, output = _cli("dataset", "summary", data)
    assert code == 1 and "campaign table" in _error_line(output) and "not UTF-8" in output
    campaigns.write_text(campaigns.read_text(encoding="latin-1").replace("\xe9", "e"))

    gps = data / "vmd" / "vineyard" / "run1_05_v" / "gps.csv"
    before = gps.read_bytes()
    gps.write_bytes(before.replace(b"timestamp", b"timestamp\xff", 1))
    code, output = _cli("dataset", "summary", data)
    assert code == 1 and f"GPS file {gps} is not UTF-8 text" in _error_line(output)


# -- array files ---------------------------------------------------------------------------


def test_npy_header_with_a_huge_shape(tmp_path: Path) -> None:
    buffer = io.BytesIO()
    np.save(buffer, np.zeros((2, 4), np.float32))
    huge = buffer.getvalue().replace(b"(2, 4)", b"(2000000000000, 4)")
    path = tmp_path / "huge.npy"
    path.write_bytes(huge)
    start = time.perf_counter()
    with pytest.raises(CloudFormatError, match=r"header promises shape \(2000000000000, 4\)"):
        read_cloud(path)
    assert time.perf_counter() - start < 1.0


def test_truncated_npz_scan(tmp_path: Path) -> None:
    good = tmp_path / "good.npz"
    np.savez(good, points=np.ones((100, 4), np.float32))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:-200])
    with pytest.raises(CloudFormatError, match=r"truncated\.npz: not a loadable \.npz archive"):
        read_cloud(truncated)


def test_deflate_bomb_npz_is_refused_before_inflating(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.npz"
    bomb.write_bytes(zip_bytes([bomb_member("points.npy", 2 * MAX_ARRAY_BYTES)]))
    assert bomb.stat().st_size < 5_000_000
    start = time.perf_counter()
    with pytest.raises(CloudFormatError, match=r"would need 2048\.0 MiB, over the 1024 MiB"):
        read_cloud(bomb)
    assert time.perf_counter() - start < 1.0


def test_npz_member_that_lies_about_its_size(tmp_path: Path) -> None:
    """The zip directory says 1 MiB, the member's own header promises more: refused."""
    liar = tmp_path / "liar.npz"
    liar.write_bytes(zip_bytes([bomb_member("points.npy", 64 << 20, declared=1 << 20)]))
    with pytest.raises(CloudFormatError, match="declares 1048576 bytes but its header promises"):
        load_npz(liar)
    # a stream that inflates beyond its declared size is cut there, and its CRC refused
    stream = zlib.compress(npy_header((4, 4)) + bytes(64), 9)[2:-4]
    honest = Member("points.npy", stream, 128 + 64, zlib.crc32(npy_header((4, 4)) + bytes(64)), 8)
    (tmp_path / "ok.npz").write_bytes(zip_bytes([honest]))
    assert load_npz(tmp_path / "ok.npz")["points"].shape == (4, 4)
    bad_crc = Member(honest.name, honest.data, honest.size, honest.crc ^ 1, 8)
    (tmp_path / "crc.npz").write_bytes(zip_bytes([bad_crc]))
    with pytest.raises(CloudFormatError, match="CRC"):
        load_npz(tmp_path / "crc.npz")


# -- GPS ---------------------------------------------------------------------------------


def _gps_rows(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_swapped_latlon_in_one_run_is_refused_naming_the_run(dataset: Path, tmp_path: Path) -> None:
    data = _copy(dataset, tmp_path / "data")
    gps = data / "vmd" / "vineyard" / "run2_05_v" / "gps.csv"
    rows = _gps_rows(gps)
    swapped = [rows[0]] + [
        ",".join([t, lon, lat, *rest]) for t, lat, lon, *rest in (r.split(",") for r in rows[1:])
    ]
    gps.write_text("\n".join(swapped) + "\n")
    code, output = _cli("dataset", "summary", data)
    line = _error_line(output)
    assert code == 1
    assert "UTM zones differ within site 'vineyard': run vineyard/run2_05_v (38N)" in line
    assert "against 32N" in line
    # every other run keeps its own zone and positions; allowing mixed zones shows them apart
    manifest = load_dataset(data, warn=False, allow_mixed_zones=True)
    zones = dict(zip(manifest.run.tolist(), manifest.zone.tolist(), strict=True))
    assert zones == {"run1": "32N", "run2": "38N", "run3": "32N"}
    good = load_dataset(dataset, warn=False)
    for run in ("run1", "run3"):
        np.testing.assert_array_equal(
            manifest.where(run=run).positions(), good.where(run=run).positions()
        )
    # forcing one zone puts the swapped run off the UTM grid: refused, naming it
    with pytest.raises(GpsError, match=r"run vineyard/run2_05_v .*outside the UTM range"):
        load_dataset(data, warn=False, zone="32N")


def test_duplicate_timestamp_far_apart_and_fast_jumps(dataset: Path, tmp_path: Path) -> None:
    data = _copy(dataset, tmp_path / "data")
    gps = data / "vmd" / "vineyard" / "run1_05_v" / "gps.csv"
    rows = _gps_rows(gps)
    stamp, lat, lon, *rest = rows[5].split(",")
    far = ",".join([stamp, f"{float(lat) + 0.001:.10f}", lon, *rest])  # 111 m north, same time
    gps.write_text("\n".join([*rows[:6], far, *rows[6:]]) + "\n")
    code, output = _cli("dataset", "summary", data)
    line = _error_line(output)
    assert code == 1
    assert (
        f"GPS file {gps}, lines 6 and 7: the position jumps 111.2 m at the same timestamp" in line
    )
    assert "data.gps_max_speed" in line

    # a genuine duplicate (same position) is kept once; a 10 m jump in 0.1 s needs a setting
    gps.write_text("\n".join([*rows[:6], rows[5], *rows[6:]]) + "\n")
    assert len(load_dataset(data, warn=False)) == len(load_dataset(dataset, warn=False))
    stamp, lat, lon, *rest = rows[8].split(",")
    jump = ",".join([stamp, f"{float(lat) + 0.0001:.10f}", lon, *rest])
    gps.write_text("\n".join([*rows[:8], jump, *rows[9:]]) + "\n")
    with pytest.raises(GpsError, match=r"lines 8 and 9: the position jumps 11\.\d m in 0\.100 s"):
        load_dataset(data, warn=False)
    assert len(load_dataset(data, warn=False, max_speed=200.0)) > 0


def test_scan_path_that_is_a_folder_is_counted(dataset: Path, tmp_path: Path) -> None:
    data = _copy(dataset, tmp_path / "data")
    folder = data / "vmd" / "vineyard" / "run1_05_v" / "pointcloud" / "lidar3d_1"
    stamp = int(sorted(folder.glob("*.csv"))[0].stem) + 1
    (folder / f"{stamp}.csv").mkdir()
    manifest, report = load_dataset(data, return_report=True, warn=False)
    assert report.count(SCAN_IS_FOLDER) == 1
    assert f"{stamp}.csv" in str(report)
    assert len(manifest) == len(load_dataset(dataset, warn=False))
    code, output = _cli("dataset", "summary", data)
    assert code == 0 and "scan path is a folder" in output


# -- ROS bag import ------------------------------------------------------------------------


def _bag(path: Path, start_s: float, count: int, lat0: float = 45.372) -> Path:
    """A ROS 1 bag: ``count`` Velodyne scans at 10 Hz and GPS fixes at 10 Hz."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    pc2, fix = "sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/NavSatFix"
    records = np.zeros(50, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    records["x"] = np.linspace(2, 20, 50)
    fields = [
        types["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
        for i, n in enumerate("x y z intensity".split())
    ]
    t0 = 1_750_000_000_000_000_000 + int(start_s * 1e9)
    with Writer(path) as writer:
        lidar = writer.add_connection("/points", pc2, typestore=store)
        gps = writer.add_connection("/fix", fix, typestore=store)
        for k in range(count):
            stamp = t0 + k * 100_000_000
            header = types["std_msgs/msg/Header"](
                seq=k,
                stamp=types["builtin_interfaces/msg/Time"](
                    sec=stamp // 10**9, nanosec=stamp % 10**9
                ),
                frame_id="lidar",
            )
            cloud = types["sensor_msgs/msg/PointCloud2"](
                header=header, height=1, width=50, fields=fields, is_bigendian=False,
                point_step=16, row_step=800, data=np.frombuffer(records.tobytes(), np.uint8),
                is_dense=True,
            )  # fmt: skip
            writer.write(lidar, stamp, store.serialize_ros1(cloud, pc2))
            status = types["sensor_msgs/msg/NavSatStatus"](status=2, service=1)
            navsat = types["sensor_msgs/msg/NavSatFix"](
                header=header, status=status, latitude=lat0 + k * 1e-6, longitude=7.789,
                altitude=250.0, position_covariance=np.zeros(9), position_covariance_type=0,
            )  # fmt: skip
            writer.write(gps, stamp, store.serialize_ros1(navsat, fix))
    return path


def _import(bag: Path, out: Path, *flags: str) -> tuple[int, str]:
    return _cli(
        "import-bag", bag, "--out", out, "--lidar", "velodyne=/points", "--gps", "/fix", *flags
    )


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.startswith(".")
    }


def test_second_import_into_a_run_keeps_the_first_gps(tmp_path: Path) -> None:
    first = _bag(tmp_path / "a.bag", 0.0, 5)
    second = _bag(tmp_path / "b.bag", 60.0, 4)
    out = tmp_path / "out"
    run = out / "vmd" / "vineyard" / "run1_01_v"
    assert _import(first, out)[0] == 0
    before = _snapshot(run)

    code, output = _import(second, out)
    assert code == 1
    assert f"{run} already holds an import (5 scans and a gps.csv)" in _error_line(output)
    assert "--append" in output and "--force" in output
    assert _snapshot(run) == before

    overlapping = _bag(tmp_path / "c.bag", 0.2, 3)
    code, output = _import(overlapping, out, "--append")
    assert code == 1 and "overlap the scans already in" in _error_line(output)
    assert _snapshot(run) == before

    code, output = _import(second, out, "--append")
    assert code == 0, output
    track = (run / "gps.csv").read_text().splitlines()[1:]
    stamps = [int(row.split(",")[0]) for row in track]
    assert len(stamps) == 9 and stamps == sorted(stamps)
    assert len(list((run / "pointcloud" / "lidar3d_0").glob("*.csv"))) == 9
    assert len(load_dataset(out, warn=False)) == 9  # every scan keeps its position

    code, output = _import(second, out, "--force")
    assert code == 0, output
    assert len(list((run / "pointcloud" / "lidar3d_0").glob("*.csv"))) == 4
    assert len((run / "gps.csv").read_text().splitlines()) == 5
    assert not [p for p in out.iterdir() if p.name.startswith(".vinelpr-import")]


def test_truncated_sqlite_bag_leaves_nothing_behind(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    ros1 = _bag(tmp_path / "a.bag", 0.0, 20)  # cut at 95 %: opens, then fails mid-way
    bag = tmp_path / "ros2"
    with (
        Reader1(ros1) as reader,
        Writer2(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer,
    ):
        from rosbags.typesys import Stores, get_typestore

        ros1_store, ros2_store = (
            get_typestore(Stores.ROS1_NOETIC),
            get_typestore(Stores.ROS2_HUMBLE),
        )
        conns = {
            c.topic: writer.add_connection(c.topic, c.msgtype, typestore=ros2_store)
            for c in reader.connections
        }
        for conn, stamp, raw in reader.messages():
            msg = ros1_store.deserialize_ros1(raw, conn.msgtype)
            writer.write(conns[conn.topic], stamp, ros2_store.serialize_cdr(msg, conn.msgtype))
    db = bag / "ros2.db3"
    data = db.read_bytes()
    db.write_bytes(data[: int(len(data) * 0.95)])

    out = tmp_path / "out"
    earlier = _bag(tmp_path / "earlier.bag", 0.0, 3)
    assert _import(earlier, out, "--run", "run2_01_v")[0] == 0
    before = _snapshot(out)
    code, output = _import(bag, out)
    line = _error_line(output)
    assert code == 1
    assert "cannot read bag" in line and "malformed" in line
    assert "nothing was written to" in line and "scans read before the error were discarded" in line
    assert _snapshot(out) == before  # no partial scans, the other run untouched
    assert not (out / "vmd" / "vineyard" / "run1_01_v").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".vinelpr-import")]


def test_gps_writer_and_utm_range_checks(tmp_path: Path) -> None:
    lat, lon = utm_to_latlon(np.array([405_000.0, 405_001.0]), np.array([5.0e6, 5.0e6]), "32N")
    gps = write_gps_csv(tmp_path / "gps.csv", np.array([0, 10**8]), lat, lon, np.zeros(2))
    assert json.dumps(_gps_rows(gps))
    from vinelpr.io import latlon_to_utm

    with pytest.raises(GpsError, match="outside the UTM range of zone 33N"):
        latlon_to_utm(lat, lon - 20.0, zone="33N")
