"""ROS bag import: PointCloud2 / Livox / NavSatFix decoding and bags -> TEMPO-VINE layout.

The bags are written with rosbags' own ROS 1 and ROS 2 (sqlite3, MCAP) writers and
imported back; expected values come from the arrays the messages were built from.
"""

from __future__ import annotations

import csv
import sqlite3
import struct
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from vinelpr.datasets.importers import import_bag
from vinelpr.errors import BagImportError, CloudFormatError, DatasetError, VinelprError
from vinelpr.io.bags import (
    decode_livox_custom,
    decode_livox_raw,
    decode_pointcloud2,
    list_topics,
    navsat_fix_quality,
    parse_topic_mapping,
    pointcloud2_points,
    register_livox_types,
)

PC2 = "sensor_msgs/msg/PointCloud2"
FIX = "sensor_msgs/msg/NavSatFix"
LIVOX2 = "livox_ros_driver2/msg/CustomMsg"
LIVOX1 = "livox_ros_driver/msg/CustomMsg"
STRING = "std_msgs/msg/String"
SEC = 1_000_000_000
T0 = 1_700_000_000 * SEC  # a plausible epoch for header stamps and bag times

# PointField datatype codes, written out independently of the decoder's table.
FIELD_CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def _store(ros1: bool) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    register_livox_types(store)
    return store


ROS1 = _store(ros1=True)
ROS2 = _store(ros1=False)


# --------------------------------------------------------------------------- message builders


def _header(store: Any, stamp_ns: int, frame: str = "lidar") -> Any:
    header_type = store.types["std_msgs/msg/Header"]
    time_type = store.types["builtin_interfaces/msg/Time"]
    stamp = time_type(sec=stamp_ns // SEC, nanosec=stamp_ns % SEC)
    if store is ROS1:
        return header_type(seq=0, stamp=stamp, frame_id=frame)
    return header_type(stamp=stamp, frame_id=frame)


def _cloud_data(records: np.ndarray, row_pad: int = 0) -> tuple[bytes, int]:
    """Serialise a (height, width) structured array row by row, each row padded by 0xFF bytes."""
    rows = [row.tobytes() + b"\xff" * row_pad for row in records]
    return b"".join(rows), records.shape[1] * records.dtype.itemsize + row_pad


def _fields(store: Any | None, dtype: np.dtype) -> list[Any]:
    out = []
    for name in dtype.names:
        base, offset = dtype.fields[name][:2]
        kw = {"name": name, "offset": offset, "datatype": FIELD_CODES[base.str[1:]], "count": 1}
        out.append(
            store.types["sensor_msgs/msg/PointField"](**kw) if store else SimpleNamespace(**kw)
        )
    return out


def _cloud_msg(
    store: Any | None,
    stamp_ns: int,
    records: np.ndarray,
    *,
    row_pad: int = 0,
    is_dense: bool = True,
) -> Any:
    """A PointCloud2 (rosbags message, or a plain object when ``store`` is None)."""
    records = records.reshape(1, -1) if records.ndim == 1 else records
    data, row_step = _cloud_data(records, row_pad)
    kw = {
        "height": records.shape[0],
        "width": records.shape[1],
        "fields": _fields(store, records.dtype),
        "is_bigendian": records.dtype[0].byteorder == ">",
        "point_step": records.dtype.itemsize,
        "row_step": row_step,
        "data": np.frombuffer(data, dtype=np.uint8),
        "is_dense": is_dense,
    }
    if store is None:
        return SimpleNamespace(**kw)
    return store.types[PC2](header=_header(store, stamp_ns), **kw)


# Velodyne-like point: x, y, z, intensity float32, ring uint16, t uint32, padded to 32 bytes.
VELODYNE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "t"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<u4"],
        "offsets": [0, 4, 8, 16, 20, 24],
        "itemsize": 32,
    }
)


def _velodyne_records(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    records = np.zeros(n, dtype=VELODYNE)
    # Multiples of 1/16 below 10 m are exact in float32 and in a short decimal.
    for name in ("x", "y", "z"):
        records[name] = rng.integers(-160, 160, n) / 16
    records["intensity"] = rng.integers(0, 256, n)
    records["ring"] = rng.integers(0, 16, n)
    records["t"] = rng.integers(0, 100_000, n)
    return records


def _xyzi(records: np.ndarray, intensity: str = "intensity") -> np.ndarray:
    return np.stack([records["x"], records["y"], records["z"], records[intensity]], axis=1).astype(
        np.float32
    )


def _fix(store: Any, stamp_ns: int, lat: float, lon: float, alt: float, status: int) -> Any:
    return store.types[FIX](
        header=_header(store, stamp_ns, "gps"),
        status=store.types["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
        latitude=lat,
        longitude=lon,
        altitude=alt,
        position_covariance=np.zeros(9),
        position_covariance_type=0,
    )


def _livox_msg(store: Any, msgtype: str, stamp_ns: int, timebase: int, points: np.ndarray) -> Any:
    point_type = store.types[msgtype.replace("CustomMsg", "CustomPoint")]
    pts = [
        point_type(
            offset_time=i * 10, x=p[0], y=p[1], z=p[2], reflectivity=int(p[3]), tag=0, line=i % 4
        )
        for i, p in enumerate(points.tolist())
    ]
    return store.types[msgtype](
        header=_header(store, stamp_ns, "livox"),
        timebase=timebase,
        point_num=len(pts),
        lidar_id=1,
        rsvd=np.zeros(3, dtype=np.uint8),
        points=pts,
    )


def _livox_points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = rng.integers(-320, 320, (n, 3)) / 32
    return np.column_stack([xyz, rng.integers(0, 256, n)]).astype(np.float32)


Message = tuple[str, str, int, Any]  # topic, msgtype, bag time, message


def _write_ros1(path: Path, messages: list[Message], empty_topics: dict[str, str] | None = None):
    with Writer1(path) as writer:
        conns = {}
        for topic, msgtype, _, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ROS1)
        for topic, msgtype in (empty_topics or {}).items():
            writer.add_connection(topic, msgtype, typestore=ROS1)
        for topic, msgtype, bag_time, msg in sorted(messages, key=lambda m: m[2]):
            writer.write(conns[topic], bag_time, ROS1.serialize_ros1(msg, msgtype))
    return path


def _write_ros2(path: Path, messages: list[Message], storage: StoragePlugin, empty_topics=None):
    with Writer2(path, version=9, storage_plugin=storage) as writer:
        conns = {}
        for topic, msgtype, _, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ROS2)
        for topic, msgtype in (empty_topics or {}).items():
            writer.add_connection(topic, msgtype, typestore=ROS2)
        for topic, msgtype, bag_time, msg in sorted(messages, key=lambda m: m[2]):
            writer.write(conns[topic], bag_time, ROS2.serialize_cdr(msg, msgtype))
    return path


# Fixes: (header stamp offset s, lat, lon, alt, NavSatStatus) -> GGA quality expected.
GPS_FIXES = [
    (0.05, 41.6, 2.2, 120.5, 2, 4),
    (0.55, 41.6000012345, 2.2000054321, 120.75, 1, 2),
    (1.05, float("nan"), float("nan"), float("nan"), -1, None),  # dropped
    (1.3, 41.6000018, 2.2000081, float("nan"), 0, None),  # no altitude: dropped
    (1.4, 91.0, 2.2000081, 121.0, 0, None),  # latitude out of range: dropped
    (1.55, 41.6000024, 2.2000108, 121.0, 0, 1),
    (2.05, 41.6000036, 2.2000162, 121.25, -1, 0),
]


def _gps_messages(store: Any, topic: str = "/gps/fix") -> list[Message]:
    return [
        (topic, FIX, T0 + int(dt * SEC) + 3_000_000, _fix(store, T0 + int(dt * SEC), *values))
        for dt, *values, _ in GPS_FIXES
    ]


def _read_scan(path: Path) -> np.ndarray:
    """Read a scan CSV without vinelpr: header line, then x,y,z,intensity rows."""
    lines = path.read_text().splitlines()
    assert [c.strip().lower() for c in lines[0].split(",")][:4] == ["x", "y", "z", "intensity"]
    return np.loadtxt(lines[1:], delimiter=",", ndmin=2)[:, :4]


def _read_gps(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _scan_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.csv"), key=lambda p: int(p.stem))


def _check_gps(path: Path) -> None:
    rows = _read_gps(path)
    expected = [fix for fix in GPS_FIXES if fix[5] is not None]
    assert len(rows) == len(expected)
    for row, (dt, lat, lon, alt, _, quality) in zip(rows, expected, strict=True):
        assert int(row["timestamp"]) == T0 + int(dt * SEC)
        assert float(row["latitude"]) == pytest.approx(lat, abs=1e-9)
        assert float(row["longitude"]) == pytest.approx(lon, abs=1e-9)
        assert float(row["altitude"]) == pytest.approx(alt, abs=1e-4)
        assert int(row["status"]) == quality


# --------------------------------------------------------------------------- PointCloud2


def test_pointcloud2_reads_named_fields_through_padding():
    records = _velodyne_records(50, seed=1)
    msg = _cloud_msg(None, 0, records)
    points = decode_pointcloud2(msg)
    assert points.dtype == np.float32
    np.testing.assert_array_equal(points, _xyzi(records))


def test_pointcloud2_accepts_bytes_and_int_lists():
    records = _velodyne_records(5, seed=2)
    msg = _cloud_msg(None, 0, records)
    for data in (bytes(msg.data), list(msg.data.tolist())):
        msg.data = data
        np.testing.assert_array_equal(decode_pointcloud2(msg), _xyzi(records))


def test_pointcloud2_big_endian_mixed_types_any_field_order():
    dtype = np.dtype(
        {
            "names": ["intensity", "z", "x", "y"],
            "formats": [">u2", ">f8", ">f8", ">i2"],
            "offsets": [0, 2, 10, 18],
            "itemsize": 24,
        }
    )
    records = np.zeros(4, dtype=dtype)
    records["x"] = [1.5, -2.25, 1e-3, 7.0]
    records["y"] = [-3, 4, 0, 32000]
    records["z"] = [0.125, 9.5, -1.0, 2.0]
    records["intensity"] = [0, 65535, 17, 300]
    msg = _cloud_msg(None, 0, records)
    assert msg.is_bigendian
    expected = np.array(
        [[1.5, -3, 0.125, 0], [-2.25, 4, 9.5, 65535], [1e-3, 0, -1.0, 17], [7.0, 32000, 2.0, 300]],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(decode_pointcloud2(msg), expected)
    # The same bytes read as little-endian give different numbers: the flag matters.
    msg.is_bigendian = False
    assert not np.array_equal(decode_pointcloud2(msg), expected)


def test_pointcloud2_organised_cloud_row_padding_and_nan_points():
    dtype = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4})
    grid = np.zeros((3, 4), dtype=dtype)
    values = np.arange(48, dtype=np.float32).reshape(3, 4, 4)
    for k, name in enumerate(dtype.names):
        grid[name] = values[:, :, k]
    grid["x"][0, 1] = np.nan
    grid["z"][2, 3] = np.inf
    grid["y"][1, 0] = np.nan
    msg = _cloud_msg(None, 0, grid, row_pad=8, is_dense=False)
    assert msg.row_step == 4 * 16 + 8
    points, dropped = pointcloud2_points(msg)
    keep = np.ones((3, 4), dtype=bool)
    keep[0, 1] = keep[2, 3] = keep[1, 0] = False
    assert dropped == 3
    np.testing.assert_array_equal(points, values[keep])  # row-major order, padding skipped


def test_pointcloud2_intensity_falls_back_to_reflectivity_then_zero():
    dtype = np.dtype(
        {"names": ["x", "y", "z", "reflectivity"], "formats": ["<f4", "<f4", "<f4", "<u2"]}
    )
    records = np.zeros(3, dtype=dtype)
    records["x"], records["reflectivity"] = [1, 2, 3], [10, 20, 1000]
    np.testing.assert_array_equal(
        decode_pointcloud2(_cloud_msg(None, 0, records))[:, 3], [10, 20, 1000]
    )
    xyz_only = np.zeros(3, dtype=np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3}))
    xyz_only["y"] = [4, 5, 6]
    np.testing.assert_array_equal(
        decode_pointcloud2(_cloud_msg(None, 0, xyz_only)),
        [[0, 4, 0, 0], [0, 5, 0, 0], [0, 6, 0, 0]],
    )


def test_pointcloud2_empty_cloud():
    msg = _cloud_msg(None, 0, _velodyne_records(3, seed=3))
    msg.width, msg.data = 0, np.zeros(0, dtype=np.uint8)
    assert decode_pointcloud2(msg).shape == (0, 4)


def _broken(change: str) -> Any:
    msg = _cloud_msg(None, 0, _velodyne_records(6, seed=4).reshape(2, 3))
    if change == "no z":
        msg.fields = [f for f in msg.fields if f.name != "z"]
    elif change == "datatype":
        msg.fields[1].datatype = 9
    elif change == "offset":
        msg.fields[0].offset = 30
    elif change == "truncated":
        msg.data = msg.data[:-1]
    elif change == "row_step":
        msg.row_step = 2 * msg.point_step
    return msg


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ("no z", "lacks x/y/z"),
        ("datatype", "unknown datatype 9"),
        ("offset", "does not fit in point_step"),
        ("truncated", "need 192"),
        ("row_step", "row_step 64 is smaller"),
    ],
)
def test_pointcloud2_malformed_messages_raise(change, match):
    with pytest.raises(CloudFormatError, match=match):
        decode_pointcloud2(_broken(change))


# --------------------------------------------------------------------------- Livox, NavSatFix


@pytest.mark.parametrize(
    ("store", "little_endian"),
    [(ROS1, True), (ROS2, True), (ROS2, False)],
    ids=["ros1", "cdr-le", "cdr-be"],
)
@pytest.mark.parametrize("msgtype", [LIVOX2, LIVOX1])
def test_livox_raw_decoder_matches_rosbags_deserialiser(store, little_endian, msgtype):
    points = _livox_points(37, seed=5)
    points[4, 1] = np.nan
    msg = _livox_msg(store, msgtype, T0 + 123, T0 + 99, points)
    if store is ROS1:
        raw = store.serialize_ros1(msg, msgtype)
        reference = decode_livox_custom(store.deserialize_ros1(raw, msgtype))
    else:
        raw = store.serialize_cdr(msg, msgtype, little_endian=little_endian)
        reference = decode_livox_custom(store.deserialize_cdr(raw, msgtype))
    scan = decode_livox_raw(raw, cdr=store is ROS2)
    expected = np.delete(points, 4, axis=0)
    np.testing.assert_array_equal(scan.points, expected)
    np.testing.assert_array_equal(reference, expected)
    assert (scan.dropped, scan.stamp_ns, scan.timebase_ns) == (1, T0 + 123, T0 + 99)


def test_livox_raw_decoder_rejects_truncated_and_foreign_bytes():
    msg = _livox_msg(ROS2, LIVOX2, T0, T0, _livox_points(5, seed=6))
    raw = bytes(ROS2.serialize_cdr(msg, LIVOX2))
    with pytest.raises(CloudFormatError, match="declares 5 points"):
        decode_livox_raw(raw[:-8], cdr=True)
    with pytest.raises(CloudFormatError, match="truncated"):
        decode_livox_raw(raw[:20], cdr=True)
    with pytest.raises(CloudFormatError, match="not plain CDR"):
        decode_livox_raw(b"\x00\x07" + raw[2:], cdr=True)


def test_navsat_status_maps_to_gga_quality():
    assert navsat_fix_quality([-1, 0, 1, 2, 7, -3]).tolist() == [0, 1, 2, 4, 0, 0]


def test_parse_topic_mapping():
    assert parse_topic_mapping(["velodyne=/points", " livox = /livox/lidar "]) == {
        "velodyne": "/points",
        "livox": "/livox/lidar",
    }
    for bad, match in [
        (["velodyne"], "expected SENSOR=TOPIC"),
        (["=/points"], "expected SENSOR=TOPIC"),
        (["velodyne="], "expected SENSOR=TOPIC"),
        (["a=/x", "a=/y"], "mapped twice"),
        (["a=/x", "b=/x"], "two sensors"),
    ]:
        with pytest.raises(BagImportError, match=match):
            parse_topic_mapping(bad)


# --------------------------------------------------------------------------- whole bags


def _velodyne_scans(
    store: Any, topic: str, count: int = 3
) -> tuple[list[Message], list[np.ndarray]]:
    messages, expected = [], []
    for k in range(count):
        records = _velodyne_records(40 + k, seed=10 + k)
        records["x"][k] = np.nan  # one NaN point per scan (is_dense=False)
        stamp = T0 + k * SEC // 10
        msg = _cloud_msg(store, stamp, records, is_dense=False)
        messages.append((topic, PC2, stamp + 20_000_000, msg))  # received 20 ms later
        expected.append(np.delete(_xyzi(records), k, axis=0))
    return messages, expected


def test_import_ros1_bag_pointcloud2_and_navsatfix(tmp_path):
    scans, expected = _velodyne_scans(ROS1, "/velodyne_points")
    bag = _write_ros1(tmp_path / "run.bag", scans + _gps_messages(ROS1))
    report = import_bag(
        bag,
        tmp_path / "out",
        {"velodyne": "/velodyne_points"},
        "/gps/fix",
        run_name="run2_05_v",
        progress=False,
    )
    run_dir = tmp_path / "out" / "vmd" / "vineyard" / "run2_05_v"
    files = _scan_files(run_dir / "pointcloud" / "lidar3d_0")
    assert [int(f.stem) for f in files] == [T0 + k * SEC // 10 for k in range(3)]
    for path, points in zip(files, expected, strict=True):
        np.testing.assert_allclose(_read_scan(path), points, rtol=0, atol=1e-6)
    _check_gps(run_dir / "gps.csv")
    sensor = report.sensors["velodyne"]
    assert (sensor.scans, sensor.nan_points_dropped, sensor.points) == (3, 3, 40 + 41 + 42 - 3)
    assert (report.gps_fixes, report.gps_dropped, report.messages) == (4, 3, 10)
    assert report.run_dir == run_dir and report.warnings == []
    assert "velodyne (/velodyne_points, sensor_msgs/msg/PointCloud2): 3 scans" in str(report)


@pytest.mark.parametrize(
    "storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP], ids=["sqlite3", "mcap"]
)
def test_import_ros2_bag_pointcloud2_livox_and_gps(tmp_path, storage):
    scans, expected = _velodyne_scans(ROS2, "/sensors/lidar3d_0/points")
    livox_expected, livox = [], []
    for k in range(2):
        points = _livox_points(30, seed=20 + k)
        stamp = T0 + 50_000_000 + k * SEC // 10
        livox.append(
            ("/livox/lidar", LIVOX2, stamp + 1000, _livox_msg(ROS2, LIVOX2, stamp, stamp, points))
        )
        livox_expected.append(points)
    bag = _write_ros2(tmp_path / "bag", scans + livox + _gps_messages(ROS2, "/fix"), storage)
    out = tmp_path / "out"
    report = import_bag(
        bag,
        out,
        # ROS 2 topic names are accepted without their leading slash.
        {"velodyne": "sensors/lidar3d_0/points", "livox": "/livox/lidar"},
        "fix",
        site="pergola",
        run_name="run1_02_p",
        campaign=("2025-03-20", "early_growth"),
        progress=False,
    )
    run_dir = out / "vmd" / "pergola" / "run1_02_p"
    for folder, want in (("lidar3d_0", expected), ("lidar3d_1", livox_expected)):
        files = _scan_files(run_dir / "pointcloud" / folder)
        assert len(files) == len(want)
        for path, points in zip(files, want, strict=True):
            np.testing.assert_allclose(_read_scan(path), points, rtol=0, atol=1e-6)
    assert [int(f.stem) for f in _scan_files(run_dir / "pointcloud" / "lidar3d_1")] == [
        T0 + 50_000_000,
        T0 + 150_000_000,
    ]
    _check_gps(run_dir / "gps.csv")
    assert report.sensors["livox"].msgtype == LIVOX2
    assert (out / "campaigns.yaml").read_text().count("2025-03-20") == 1


@pytest.mark.parametrize("strip", ["all", "PointCloud2"])
def test_ros2_sqlite3_bag_without_embedded_definitions(tmp_path, strip):
    """Humble records no message definitions; vinelpr falls back to its own types."""
    scans, expected = _velodyne_scans(ROS2, "/points", count=2)
    points = _livox_points(8, seed=25)
    livox = [("/livox", LIVOX2, T0 + 7, _livox_msg(ROS2, LIVOX2, T0 + 5, T0 + 5, points))]
    bag = _write_ros2(tmp_path / "bag", scans + livox + _gps_messages(ROS2), StoragePlugin.SQLITE3)
    where = "" if strip == "all" else f" WHERE topic_type = '{PC2}'"
    with sqlite3.connect(bag / "bag.db3") as db:
        db.execute("DELETE FROM message_definitions" + where)
    report = import_bag(
        bag,
        tmp_path / "out",
        {"velodyne": "/points", "livox": "/livox"},
        "/gps/fix",
        progress=False,
    )
    files = _scan_files(report.sensors["velodyne"].folder)
    for path, want in zip(files, expected, strict=True):
        np.testing.assert_allclose(_read_scan(path), want, rtol=0, atol=1e-6)
    livox_files = _scan_files(report.sensors["livox"].folder)
    np.testing.assert_allclose(_read_scan(livox_files[0]), points, rtol=0, atol=1e-6)
    _check_gps(report.gps_path)


def test_import_livox_v1_stamp_fallbacks_in_ros1_bag(tmp_path):
    points = _livox_points(10, seed=30)
    messages = [
        ("/livox/lidar", LIVOX1, T0 + 5, _livox_msg(ROS1, LIVOX1, T0 + 1, T0 + 2, points)),
        ("/livox/lidar", LIVOX1, T0 + 6 * SEC, _livox_msg(ROS1, LIVOX1, 0, T0 + 3 * SEC, points)),
        ("/livox/lidar", LIVOX1, T0 + 9 * SEC, _livox_msg(ROS1, LIVOX1, 0, 0, points)),
    ]
    bag = _write_ros1(tmp_path / "livox.bag", messages)
    report = import_bag(bag, tmp_path / "out", {"livox": "/livox/lidar"}, progress=False)
    folder = tmp_path / "out" / "vmd" / "vineyard" / "run1_01_v" / "pointcloud" / "lidar3d_1"
    # header stamp, then the Livox timebase, then the bag time
    assert [int(f.stem) for f in _scan_files(folder)] == [T0 + 1, T0 + 3 * SEC, T0 + 9 * SEC]
    assert report.sensors["livox"].bag_time_stamps == 1
    assert not (folder.parent.parent / "gps.csv").exists()

    by_bag_time = import_bag(
        bag, tmp_path / "bagtime", {"livox": "/livox/lidar"}, stamp_source="bag", progress=False
    )
    folder = by_bag_time.sensors["livox"].folder
    assert [int(f.stem) for f in _scan_files(folder)] == [T0 + 5, T0 + 6 * SEC, T0 + 9 * SEC]


def test_max_scans_stops_lidar_but_reads_all_gps(tmp_path):
    scans, _ = _velodyne_scans(ROS1, "/points", count=5)
    bag = _write_ros1(tmp_path / "a.bag", scans + _gps_messages(ROS1))
    report = import_bag(
        bag, tmp_path / "out", {"velodyne": "/points"}, "/gps/fix", max_scans=2, progress=False
    )
    assert len(_scan_files(report.sensors["velodyne"].folder)) == 2
    _check_gps(report.gps_path)  # includes the fixes recorded after the second scan


def test_gps_only_import_with_progress_bar(tmp_path, capsys):
    bag = _write_ros1(tmp_path / "g.bag", _gps_messages(ROS1))
    report = import_bag(bag, tmp_path / "out", {}, "/gps/fix", progress=True)
    _check_gps(report.gps_path)
    assert report.sensors == {} and not (report.run_dir / "pointcloud").exists()
    assert "import-bag" in capsys.readouterr().err


def test_duplicate_header_stamps_and_empty_scans_are_skipped(tmp_path):
    records = _velodyne_records(4, seed=40)
    empty = records.copy()
    empty["z"] = np.nan
    messages = [
        ("/points", PC2, T0 + 10, _cloud_msg(ROS1, T0, records)),
        ("/points", PC2, T0 + 20, _cloud_msg(ROS1, T0, records)),  # same header stamp
        ("/points", PC2, T0 + 30, _cloud_msg(ROS1, T0 + SEC, empty, is_dense=False)),
    ]
    report = import_bag(
        _write_ros1(tmp_path / "d.bag", messages),
        tmp_path / "out",
        {"ouster": "/points"},
        progress=False,
    )
    sensor = report.sensors["ouster"]
    assert sensor.folder.name == "lidar3d_2"
    assert (sensor.scans, sensor.duplicate_stamps_skipped, sensor.empty_scans_skipped) == (1, 1, 1)
    assert sensor.nan_points_dropped == 4


def test_two_ros1_bags_read_as_one_recording(tmp_path):
    scans, _ = _velodyne_scans(ROS1, "/points", count=4)
    gps = _gps_messages(ROS1)
    first = _write_ros1(tmp_path / "part1.bag", scans[:2] + gps[:2])
    second = _write_ros1(tmp_path / "part2.bag", scans[2:] + gps[2:])
    report = import_bag(
        [second, first], tmp_path / "out", {"velodyne": "/points"}, "/gps/fix", progress=False
    )
    assert report.sensors["velodyne"].scans == 4
    _check_gps(report.gps_path)


def test_list_topics_reports_types_and_counts(tmp_path):
    scans, _ = _velodyne_scans(ROS2, "/points", count=2)
    bag = _write_ros2(tmp_path / "bag", scans + _gps_messages(ROS2), StoragePlugin.MCAP)
    assert list_topics(bag) == [("/gps/fix", FIX, 7), ("/points", PC2, 2)]
    assert list_topics(bag / "bag.mcap") == list_topics(bag)  # the storage file names its folder


def test_imported_run_loads_as_a_dataset(tmp_path):
    import vinelpr.datasets

    load_dataset = getattr(vinelpr.datasets, "load_dataset", None)
    if load_dataset is None:  # not yet re-exported by the package
        load_dataset = pytest.importorskip("vinelpr.datasets.loader").load_dataset
    scans, _ = _velodyne_scans(ROS1, "/points", count=3)
    bag = _write_ros1(tmp_path / "a.bag", scans + _gps_messages(ROS1))
    import_bag(
        bag,
        tmp_path / "out",
        {"velodyne": "/points"},
        "/gps/fix",
        run_name="run1_05_v",
        campaign=("2025-06-25", "flowering"),
        progress=False,
    )
    manifest = load_dataset(tmp_path / "out", warn=False)  # it skips the invalid fix
    assert len(manifest) == 3
    assert np.asarray(manifest.gps_status).tolist() == [4, 4, 4]  # nearest fix, at 0.05 s
    assert np.isfinite(np.asarray(manifest.easting)).all()
    assert sorted(np.asarray(manifest.timestamp).tolist()) == [T0 + k * SEC // 10 for k in range(3)]
    assert set(np.asarray(manifest.sensor).tolist()) == {"velodyne"}
    assert set(np.asarray(manifest.stage).tolist()) == {"flowering"}


# --------------------------------------------------------------------------- failures


@pytest.fixture
def small_bag(tmp_path) -> Path:
    scans, _ = _velodyne_scans(ROS1, "/points", count=1)
    messages = [
        *scans,
        *_gps_messages(ROS1)[:1],
        ("/note", STRING, T0, ROS1.types[STRING](data="hi")),
    ]
    return _write_ros1(tmp_path / "small.bag", messages, empty_topics={"/silent": PC2})


def test_missing_bag(tmp_path):
    with pytest.raises(BagImportError, match="bag not found"):
        import_bag(tmp_path / "nope.bag", tmp_path / "out", {"velodyne": "/points"}, progress=False)


def test_paths_that_are_not_bags(tmp_path):
    (tmp_path / "empty_folder").mkdir()
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "lone.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp_path / "garbage.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    for name, match in [
        ("empty_folder", "without metadata.yaml"),
        ("notes.txt", "not a ROS bag"),
        ("lone.mcap", "without a metadata.yaml"),
        ("garbage.bag", "cannot read bag"),
    ]:
        with pytest.raises(BagImportError, match=match):
            list_topics(tmp_path / name)


def test_unknown_topic_lists_available_topics(small_bag, tmp_path):
    with pytest.raises(BagImportError, match="'/velodyne' is not in the bag") as info:
        import_bag(small_bag, tmp_path / "out", {"velodyne": "/velodyne"}, progress=False)
    message = str(info.value)
    for topic, msgtype in [
        ("/points", PC2),
        ("/gps/fix", FIX),
        ("/note", STRING),
        ("/silent", PC2),
    ]:
        assert topic in message and msgtype in message


@pytest.mark.parametrize(
    ("lidar", "gps", "match"),
    [
        ({"velodyne": "/note"}, None, f"carries {STRING}"),
        ({"velodyne": "/points", "ouster": "points"}, None, "mapped to two sensors"),
        ({"velodyne": "/gps/fix"}, None, f"carries {FIX}"),
        ({}, "/points", f"carries {PC2}"),
        ({"velodyne": "/silent"}, None, "no messages on topic"),
        ({}, None, "nothing to import"),
    ],
)
def test_bad_topic_choices(small_bag, tmp_path, lidar, gps, match):
    with pytest.raises(BagImportError, match=match):
        import_bag(small_bag, tmp_path / "out", lidar, gps, progress=False)
    assert not (tmp_path / "out").exists()


def test_bad_site_or_run_name_fails_before_reading(small_bag, tmp_path):
    with pytest.raises(DatasetError):
        import_bag(
            small_bag,
            tmp_path / "out",
            {"velodyne": "/points"},
            run_name="run1_01_p",
            progress=False,
        )
    with pytest.raises(DatasetError):
        import_bag(
            small_bag, tmp_path / "out", {"velodyne": "/points"}, site="orchard", progress=False
        )
    for campaign in [("2025-13-01", "flowering"), ("2025-06-01", "blooming"), ("2025-06-01",)]:
        with pytest.raises(DatasetError, match="campaign"):
            import_bag(small_bag, tmp_path / "out", {"velodyne": "/points"}, campaign=campaign)
    assert not (tmp_path / "out").exists()


def test_ros2_bag_with_unknown_definition_encoding(tmp_path):
    points = _livox_points(3, seed=50)
    livox = [("/livox", LIVOX2, T0, _livox_msg(ROS2, LIVOX2, T0, T0, points))]
    bag = _write_ros2(tmp_path / "bag", livox, StoragePlugin.SQLITE3)
    with sqlite3.connect(bag / "bag.db3") as db:
        db.execute("UPDATE message_definitions SET encoding = 'unknown'")
    with pytest.raises(BagImportError, match="encoding 'unknown'"):
        list_topics(bag)


def test_corrupt_message_names_topic(tmp_path):
    with Writer1(tmp_path / "bad.bag") as writer:
        conn = writer.add_connection("/points", PC2, typestore=ROS1)
        writer.write(conn, T0, struct.pack("<I", 7) + b"\x01" * 10)
    with pytest.raises(BagImportError, match="/points") as info:
        import_bag(tmp_path / "bad.bag", tmp_path / "out", {"velodyne": "/points"}, progress=False)
    assert isinstance(info.value, VinelprError)
