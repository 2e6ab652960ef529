"""``import_bag``: ROS bag topics -> the TEMPO-VINE export layout.

Each LiDAR message becomes ``pointcloud/<sensor folder>/<stamp_ns>.csv``
(x,y,z,intensity) and the NavSatFix topic becomes ``gps.csv``, both written by
the TEMPO-VINE layout (:mod:`vinelpr.datasets.layouts.tempo_vine`); the messages are
decoded by :mod:`vinelpr.io.bags`. Scans are stamped with their header stamp
(the acquisition time) unless ``stamp_source="bag"``; a zero header stamp
falls back to the Livox ``timebase`` and then to the bag (receive) time.
"""

from __future__ import annotations

import datetime
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vinelpr.datasets.campaigns import (
    CAMPAIGNS_FILE,
    STAGES,
    read_campaigns_yaml,
    write_campaigns_yaml,
)
from vinelpr.datasets.gps import read_gps_csv
from vinelpr.datasets.layouts import GpsFixes, RunId
from vinelpr.datasets.layouts.tempo_vine import TempoVineLayout
from vinelpr.errors import BagImportError, CloudFormatError, DatasetError
from vinelpr.io.bags.livox import LIVOX_MSGTYPES, decode_livox_raw
from vinelpr.io.bags.navsat import NavSatTrack
from vinelpr.io.bags.pointcloud2 import pointcloud2_points
from vinelpr.io.bags.reader import STORAGE_ERRORS, BagPaths, is_ros2, open_bags, resolve_bag_paths
from vinelpr.io.bags.topics import GPS_MSGTYPES, LIDAR_MSGTYPES, resolve_topic
from vinelpr.locking import lock_folder

#: The layout imports are written in.
LAYOUT = TempoVineLayout()
#: Scans are written as the TEMPO-VINE export's CSV text.
SCAN_FORMAT = "csv"

StampSource = Literal["header", "bag"]

#: Header stamps further than this from the bag time earn a warning in the report.
STAMP_OFFSET_WARNING_NS = 60 * 1_000_000_000


@dataclass
class SensorReport:
    """What was imported from one LiDAR topic."""

    sensor: str
    topic: str
    msgtype: str
    folder: Path
    scans: int = 0  # scan files written
    points: int = 0  # points written, over all scans
    nan_points_dropped: int = 0  # non-finite points removed
    empty_scans_skipped: int = 0  # messages without a single finite point
    duplicate_stamps_skipped: int = 0  # messages whose stamp was already written
    bag_time_stamps: int = 0  # scans stamped with the bag time (no header stamp)
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    max_stamp_offset_ns: int = 0  # largest |header stamp - bag time|


@dataclass
class ImportReport:
    """Summary of one :func:`import_bag` call."""

    bags: list[Path]
    run_dir: Path
    sensors: dict[str, SensorReport]
    gps_topic: str | None = None
    gps_path: Path | None = None
    gps_fixes: int = 0  # rows written to gps.csv
    gps_dropped: int = 0  # fixes with non-finite or out-of-range values
    campaigns_path: Path | None = None
    messages: int = 0  # bag messages read
    elapsed_s: float = 0.0
    warnings: list[str] = field(default_factory=list)

    @property
    def scans(self) -> int:
        """Scan files written over all sensors."""
        return sum(sensor.scans for sensor in self.sensors.values())

    @property
    def scans_per_second(self) -> float:
        """Import speed in scans written per second of wall time."""
        return self.scans / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def summary(self) -> str:
        """Human-readable multi-line summary (what the command line prints)."""
        lines = [f"imported {len(self.bags)} bag(s) into {self.run_dir}"]
        for report in self.sensors.values():
            line = (
                f"  {report.sensor} ({report.topic}, {report.msgtype}): {report.scans} scans, "
                f"{report.points} points -> {report.folder}"
            )
            skipped = [
                (report.nan_points_dropped, "non-finite points dropped"),
                (report.empty_scans_skipped, "empty scans skipped"),
                (report.duplicate_stamps_skipped, "duplicate stamps skipped"),
                (report.bag_time_stamps, "scans stamped with bag time"),
            ]
            extras = [f"{count} {what}" for count, what in skipped if count]
            lines.append(line + (f" ({'; '.join(extras)})" if extras else ""))
        if self.gps_topic is not None:
            lines.append(
                f"  gps ({self.gps_topic}): {self.gps_fixes} fixes -> {self.gps_path}"
                + (f" ({self.gps_dropped} invalid fixes dropped)" if self.gps_dropped else "")
            )
        if self.campaigns_path is not None:
            lines.append(f"  campaign table: {self.campaigns_path}")
        lines.append(
            f"  {self.messages} messages in {self.elapsed_s:.1f} s "
            f"({self.scans_per_second:.1f} scans/s)"
        )
        lines += [f"  warning: {warning}" for warning in self.warnings]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def import_bag(
    bag_paths: BagPaths,
    out_root: str | os.PathLike[str],
    lidar_topics: Mapping[str, str],
    gps_topic: str | None = None,
    *,
    site: str = "vineyard",
    run_name: str = "run1_01_v",
    campaign: tuple[str, str] | None = None,
    max_scans: int | None = None,
    stamp_source: StampSource = "header",
    progress: bool = True,
    append: bool = False,
    force: bool = False,
) -> ImportReport:
    """Import LiDAR and GPS topics of ROS bags into ``<out_root>/vmd/<site>/<run_name>/``.

    The bags are first imported into a hidden folder of ``out_root``; the run folder
    only changes once every message was read, so a bag that fails half way (truncated,
    corrupt) leaves nothing behind. A run folder that already holds scans or a
    ``gps.csv`` is refused unless ``append`` (add this bag's scans and fixes; their
    time ranges must not overlap the run's) or ``force`` (replace the run, and break a
    stale lock) is given.

    Args:
        bag_paths: ROS 1 ``.bag`` file(s) or one or more ROS 2 bag folders.
        out_root: dataset root; the run folder is created below ``vmd/``.
        lidar_topics: sensor name -> topic (``{"velodyne": "/velodyne_points"}``);
            sensors ``velodyne``/``livox``/``ouster`` go to ``lidar3d_0/1/2``,
            other names to a folder of that name. Topics must carry
            ``sensor_msgs/PointCloud2`` or a Livox ``CustomMsg``.
        gps_topic: a ``sensor_msgs/NavSatFix`` topic written to ``gps.csv``, or None.
        site: ``vineyard`` or ``pergola``.
        run_name: run folder, ``run{1,2,3}_{NN}_{v|p}``.
        campaign: optional ``(date, stage)`` of campaign NN, merged into
            ``<out_root>/campaigns.yaml``.
        max_scans: stop each LiDAR topic after this many scans (GPS is read in full).
        stamp_source: ``"header"`` (acquisition time) or ``"bag"`` (receive time).
        progress: show a progress bar over the messages.
        append: add to a run that already holds an import.
        force: replace a run that already holds an import.

    Raises:
        BagImportError: missing or unreadable bag, unknown topic (the message
            lists the bag's topics), topic of an unsupported type, topic
            without messages, a message that cannot be decoded, or a run folder
            that is not empty (without ``append``/``force``) or overlaps in time.
        DatasetError: invalid site, run name, sensor name or campaign.
    """
    started = time.perf_counter()
    if not lidar_topics and gps_topic is None:
        raise BagImportError("nothing to import: give at least one LiDAR topic or a GPS topic")
    if max_scans is not None and max_scans < 1:
        raise BagImportError(f"max_scans must be at least 1, got {max_scans}")
    if stamp_source not in ("header", "bag"):
        raise BagImportError(f"stamp_source must be 'header' or 'bag', got {stamp_source!r}")
    if append and force:
        raise BagImportError("append and force exclude each other: add to the run, or replace it")
    if campaign is not None:
        _check_campaign(campaign)
    run = LAYOUT.checked_run(site, run_name)
    gps_file = LAYOUT.gps_file(out_root, run)
    run_dir = LAYOUT.run_folder(out_root, run)
    folders = {sensor: LAYOUT.scan_folder(out_root, run, sensor) for sensor in lidar_topics}
    paths = resolve_bag_paths(bag_paths)
    _refuse_existing(out_root, run, append, force)

    with open_bags(paths) as reader:
        topics = reader.topics
        topic_sensor = _select_lidar_topics(topics, lidar_topics)
        gps_resolved = None if gps_topic is None else resolve_topic(gps_topic, topics, GPS_MSGTYPES)
        selected = [*topic_sensor, *([gps_resolved] if gps_resolved else [])]
        if empty := [topic for topic in selected if topics[topic].msgcount == 0]:
            raise BagImportError(
                f"no messages on topic(s) {', '.join(empty)} in "
                + ", ".join(str(path) for path in paths)
            )
        sensor_reports = {
            sensor: SensorReport(sensor, topic, str(topics[topic].msgtype), folders[sensor])
            for topic, sensor in topic_sensor.items()
        }
        report = ImportReport(
            bags=paths,
            run_dir=run_dir,
            sensors=sensor_reports,
            gps_topic=gps_resolved,
            gps_path=gps_file if gps_resolved else None,
        )
        created = not run_dir.exists()
        try:
            _stage_and_commit(
                reader, report, topics, topic_sensor, gps_resolved, out_root, run,
                stamp_source, is_ros2(paths), progress, max_scans, append, force,
            )  # fmt: skip
        except BaseException:
            if created:  # leave no empty run folder behind
                _remove_empty(run_dir, Path(out_root))
            raise

    if campaign is not None:
        report.campaigns_path = _merge_campaign(out_root, run, campaign)
    report.warnings += _stamp_warnings(report)
    report.elapsed_s = time.perf_counter() - started
    return report


def _stage_and_commit(
    reader: Any,
    report: ImportReport,
    topics: Mapping[str, Any],
    topic_sensor: Mapping[str, str],
    gps_resolved: str | None,
    out_root: str | os.PathLike[str],
    run: RunId,
    stamp_source: StampSource,
    cdr: bool,
    progress: bool,
    max_scans: int | None,
    append: bool,
    force: bool,
) -> None:
    """Import into a hidden staging folder of ``out_root``, then commit it to the run folder
    (locked meanwhile); a failure discards the staging folder and names what was lost."""
    run_dir = report.run_dir
    with lock_folder(run_dir, "run", force=force):
        _refuse_existing(out_root, run, append, force)
        staging = Path(tempfile.mkdtemp(prefix=".vinelpr-import-", dir=_mkdirs(out_root)))
        try:
            importer = _Importer(
                reader, staging, run, topic_sensor, report, stamp_source, cdr, progress
            )
            _read_messages(reader, importer, topics, topic_sensor, gps_resolved, max_scans)
            if gps_resolved is not None:
                importer.write_gps()
            _commit(staging, Path(out_root), run, append)
        except BagImportError as err:
            partial = sum(1 for _ in staging.rglob("*.csv"))
            lost = f" (the {partial} scans read before the error were discarded)" if partial else ""
            raise BagImportError(f"{err}; nothing was written to {run_dir}{lost}") from err
        finally:
            shutil.rmtree(staging, ignore_errors=True)


def _remove_empty(folder: Path, stop: Path) -> None:
    """Remove ``folder`` and its parents up to (not including) ``stop`` while empty."""
    stop = stop.absolute()
    current = folder.absolute()
    while current != stop and stop in current.parents:
        try:
            current.rmdir()
        except OSError:
            return
        current = current.parent


def _mkdirs(folder: str | os.PathLike[str]) -> Path:
    path = Path(folder)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _visible(folder: Path) -> list[Path]:
    """Entries of ``folder`` that are not hidden (locks, partial writes)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if not p.name.startswith("."))


def _sensor_folders(root: str | os.PathLike[str], run: RunId) -> dict[str, Path]:
    """Sensor -> scan folder of ``run`` as it stands in ``root`` (none before an import)."""
    found = LAYOUT.open_run(LAYOUT.run_folder(root, run))
    return found.sensors if found is not None else {}


def _refuse_existing(
    out_root: str | os.PathLike[str], run: RunId, append: bool, force: bool
) -> None:
    """A run folder that already holds data is only written with ``append`` or ``force``."""
    run_dir = LAYOUT.run_folder(out_root, run)
    if not _visible(run_dir) or append or force:
        return
    scans = sum(len(_visible(folder)) for folder in _sensor_folders(out_root, run).values())
    gps = " and a gps.csv" if LAYOUT.gps_file(out_root, run).is_file() else ""
    raise BagImportError(
        f"{run_dir} already holds an import ({scans} scans{gps}); pass --append to add this "
        "bag's scans and GPS fixes to it, --force to replace it, or choose another --run"
    )


def _read_messages(
    reader: Any,
    importer: _Importer,
    topics: Mapping[str, Any],
    topic_sensor: Mapping[str, str],
    gps_resolved: str | None,
    max_scans: int | None,
) -> None:
    """Stream the selected topics through ``importer`` (scans written, fixes gathered)."""
    report = importer.report
    sensor_reports = report.sensors
    lidar_conns = [c for c in reader.connections if c.topic in topic_sensor]
    gps_conns = [c for c in reader.connections if c.topic == gps_resolved]
    total = sum(
        topics[topic].msgcount if max_scans is None else min(topics[topic].msgcount, max_scans)
        for topic in topic_sensor
    ) + (topics[gps_resolved].msgcount if gps_resolved else 0)

    def lidar_done() -> bool:
        return max_scans is not None and all(
            sensor.scans >= max_scans for sensor in sensor_reports.values()
        )

    stream = _message_stream(reader, lidar_conns, gps_conns, lidar_done)
    with _progress_bar(total, importer.progress) as bar:
        for connection, bag_time, rawdata in stream:
            report.messages += 1
            bar.update(1)
            if connection.topic == gps_resolved:
                importer.add_gps(connection, bag_time, rawdata)
            else:
                sensor = sensor_reports[topic_sensor[connection.topic]]
                if max_scans is None or sensor.scans < max_scans:
                    importer.add_scan(sensor, connection, bag_time, rawdata)


def _time_range(stamps: Sequence[int]) -> tuple[int, int] | None:
    return (min(stamps), max(stamps)) if len(stamps) else None


def _overlap(a: tuple[int, int] | None, b: tuple[int, int] | None) -> bool:
    return a is not None and b is not None and a[0] <= b[1] and b[0] <= a[1]


def _scan_stamps(folder: Path) -> list[int]:
    return [int(p.stem) for p in folder.glob("*.*") if p.stem.isdigit()] if folder.is_dir() else []


def _commit(staging: Path, out_root: Path, run: RunId, append: bool) -> None:
    """Move the staged import of ``run`` into ``out_root``: added to the run (``append``,
    after checking that no time range overlaps), or replacing whatever it held."""
    staged, run_dir = LAYOUT.run_folder(staging, run), LAYOUT.run_folder(out_root, run)
    if not staged.is_dir():
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    if append and _visible(run_dir):
        _append(staging, out_root, run)
        return
    trash = staging / ".replaced"
    trash.mkdir()
    for entry in _visible(run_dir):  # only with force: the old import goes
        shutil.move(str(entry), str(trash / entry.name))
    for entry in _visible(staged):
        shutil.move(str(entry), str(run_dir / entry.name))


def _append(staging: Path, out_root: Path, run: RunId) -> None:
    staged = _sensor_folders(staging, run)
    run_dir = LAYOUT.run_folder(out_root, run)
    for sensor, folder in staged.items():
        old = _time_range(_scan_stamps(LAYOUT.scan_folder(out_root, run, sensor)))
        new = _time_range(_scan_stamps(folder))
        if _overlap(old, new):
            raise BagImportError(
                f"the bag's {folder.name} scans ({new[0]}..{new[1]} ns) overlap the scans "
                f"already in {run_dir} ({old[0]}..{old[1]} ns); import it into another run"
            )
    new_gps, old_gps = LAYOUT.gps_file(staging, run), LAYOUT.gps_file(out_root, run)
    merged = None
    if new_gps.is_file() and old_gps.is_file():
        old_track, new_track = read_gps_csv(old_gps), read_gps_csv(new_gps)
        old = _time_range(old_track.timestamps.tolist())
        new = _time_range(new_track.timestamps.tolist())
        if _overlap(old, new):
            raise BagImportError(
                f"the bag's GPS fixes ({new[0]}..{new[1]} ns) overlap the fixes already in "
                f"{old_gps} ({old[0]}..{old[1]} ns); import it into another run"
            )
        merged = [
            np.concatenate([getattr(old_track, name), getattr(new_track, name)])
            for name in ("timestamps", "latitude", "longitude", "altitude", "status")
        ]
        order = np.argsort(merged[0], kind="stable")
        merged = [column[order] for column in merged]
    for sensor, folder in staged.items():
        target = LAYOUT.scan_folder(out_root, run, sensor)
        target.mkdir(parents=True, exist_ok=True)
        for scan in _visible(folder):
            shutil.move(str(scan), str(target / scan.name))
    if merged is not None:
        LAYOUT.write_gps(out_root, run, GpsFixes(*merged))
    elif new_gps.is_file():
        shutil.move(str(new_gps), str(old_gps))


def _select_lidar_topics(
    topics: Mapping[str, Any], lidar_topics: Mapping[str, str]
) -> dict[str, str]:
    """Resolve the requested LiDAR topics; return ``{bag topic: sensor}``."""
    topic_sensor: dict[str, str] = {}
    for sensor, requested in lidar_topics.items():
        topic = resolve_topic(requested, topics, LIDAR_MSGTYPES)
        if topic in topic_sensor:
            raise BagImportError(
                f"topic {topic!r} is mapped to two sensors ({topic_sensor[topic]}, {sensor})"
            )
        topic_sensor[topic] = sensor
    return topic_sensor


def _check_campaign(campaign: tuple[str, str]) -> None:
    """Check a ``(date, stage)`` pair before any file is written."""
    try:
        date, stage = campaign
        datetime.date.fromisoformat(str(date))
    except (TypeError, ValueError) as err:
        raise DatasetError(
            f"campaign must be (YYYY-MM-DD date, stage), got {campaign!r}: {err}"
        ) from None
    if stage not in STAGES:
        raise DatasetError(f"campaign stage {stage!r} is not one of {STAGES}")


class _Importer:
    """Decodes messages and writes scans; gathers the GPS track."""

    def __init__(
        self,
        reader: Any,
        out_root: str | os.PathLike[str],
        run: RunId,
        topic_sensor: Mapping[str, str],
        report: ImportReport,
        stamp_source: StampSource,
        cdr: bool,
        progress: bool = True,
    ) -> None:
        self.reader = reader
        self.out_root = out_root
        self.run = run
        self.report = report
        self.stamp_source = stamp_source
        self.cdr = cdr
        self.progress = progress
        self.gps = NavSatTrack()
        self.written: dict[str, set[int]] = {sensor: set() for sensor in topic_sensor.values()}

    def _deserialize(self, connection: Any, bag_time: int, rawdata: bytes) -> Any:
        try:
            return self.reader.deserialize(rawdata, connection.msgtype)
        except Exception as err:  # rosbags raises several types for undecodable bytes
            raise BagImportError(
                f"cannot deserialise {connection.msgtype} on {connection.topic} at bag time "
                f"{bag_time} ns: {err}"
            ) from err

    def add_scan(
        self, sensor: SensorReport, connection: Any, bag_time: int, rawdata: bytes
    ) -> None:
        """Decode one LiDAR message and write it as a scan file."""
        try:
            if connection.msgtype in LIVOX_MSGTYPES:
                scan = decode_livox_raw(rawdata, cdr=self.cdr)
                points, dropped = scan.points, scan.dropped
                header_stamp = scan.stamp_ns or scan.timebase_ns
            else:
                msg = self._deserialize(connection, bag_time, rawdata)
                points, dropped = pointcloud2_points(msg)
                header_stamp = _stamp_ns(msg.header.stamp)
        except CloudFormatError as err:
            raise BagImportError(
                f"{connection.topic} message at bag time {bag_time} ns: {err}"
            ) from err

        sensor.nan_points_dropped += dropped
        if header_stamp:
            offset = abs(header_stamp - bag_time)
            sensor.max_stamp_offset_ns = max(sensor.max_stamp_offset_ns, offset)
        if self.stamp_source == "header" and header_stamp:
            stamp = header_stamp
        else:
            stamp = bag_time
            if self.stamp_source == "header":
                sensor.bag_time_stamps += 1
        if points.shape[0] == 0:
            sensor.empty_scans_skipped += 1
            return
        written = self.written[sensor.sensor]
        if stamp in written:
            sensor.duplicate_stamps_skipped += 1
            return
        LAYOUT.write_scan(self.out_root, self.run, sensor.sensor, stamp, points, SCAN_FORMAT)
        written.add(stamp)
        sensor.scans += 1
        sensor.points += int(points.shape[0])
        if sensor.first_stamp_ns is None or stamp < sensor.first_stamp_ns:
            sensor.first_stamp_ns = stamp
        if sensor.last_stamp_ns is None or stamp > sensor.last_stamp_ns:
            sensor.last_stamp_ns = stamp

    def add_gps(self, connection: Any, bag_time: int, rawdata: bytes) -> None:
        """Decode one NavSatFix and add it to the track."""
        msg = self._deserialize(connection, bag_time, rawdata)
        header_stamp = _stamp_ns(msg.header.stamp)
        stamp = header_stamp if self.stamp_source == "header" and header_stamp else bag_time
        self.gps.add(msg, stamp)

    def write_gps(self) -> None:
        """Write the gathered track as gps.csv (when it holds at least one fix)."""
        self.report.gps_dropped = self.gps.dropped
        if len(self.gps) == 0:
            self.report.gps_path = None
            self.report.warnings.append(
                f"no valid fix on {self.report.gps_topic} ({self.gps.dropped} dropped); "
                "gps.csv not written"
            )
            return
        columns = self.gps.columns()
        fixes = GpsFixes(
            columns["timestamp"],
            columns["latitude"],
            columns["longitude"],
            columns["altitude"],
            columns["status"],
        )
        LAYOUT.write_gps(self.out_root, self.run, fixes)
        self.report.gps_fixes = len(self.gps)


def _stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS time (``sec``/``nanosec`` as rosbags spells both ROS versions)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _message_stream(
    reader: Any,
    lidar_conns: Sequence[Any],
    gps_conns: Sequence[Any],
    lidar_done: Callable[[], bool],
) -> Iterator[tuple[Any, int, bytes]]:
    """Yield ``(connection, bag time, raw bytes)`` of the selected topics in time order.

    Once ``lidar_done()`` turns true (every LiDAR topic reached ``max_scans``),
    the rest of the bag is read for the GPS topic only.
    """
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error

    gps_ids = {id(conn) for conn in gps_conns}
    last_time: int | None = None
    gps_at_last = 0
    try:
        selected = [*lidar_conns, *gps_conns]
        for connection, bag_time, rawdata in reader.messages(connections=selected):
            yield connection, bag_time, rawdata
            if bag_time != last_time:
                last_time, gps_at_last = bag_time, 0
            gps_at_last += id(connection) in gps_ids
            if lidar_conns and lidar_done():
                break
        else:
            return
        if not gps_conns:
            return
        skip = gps_at_last  # GPS messages at last_time already yielded
        rest = reader.messages(connections=gps_conns, start=last_time)
        for connection, bag_time, rawdata in rest:
            if bag_time == last_time and skip:
                skip -= 1
                continue
            yield connection, bag_time, rawdata
    except (Reader1Error, Reader2Error, *STORAGE_ERRORS) as err:
        raise BagImportError(f"cannot read bag: {err} (truncated or corrupt?)") from err


class _NoBar:
    """Stand-in for tqdm when the progress bar is off."""

    def update(self, n: int = 1) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def _progress_bar(total: int, enabled: bool) -> Any:
    """A tqdm bar over ``total`` messages, or a no-op bar."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="msg", desc="import-bag", dynamic_ncols=True)


def _merge_campaign(
    out_root: str | os.PathLike[str], run: RunId, campaign: tuple[str, str]
) -> Path:
    """Add (or replace) the run's campaign in ``<out_root>/campaigns.yaml``."""
    path = Path(out_root) / CAMPAIGNS_FILE
    table = (
        {key: (entry.date, entry.stage) for key, entry in read_campaigns_yaml(path).items()}
        if path.is_file()
        else {}
    )
    table[LAYOUT.campaign_key(run)] = (str(campaign[0]), str(campaign[1]))
    return write_campaigns_yaml(out_root, table)


def _stamp_warnings(report: ImportReport) -> list[str]:
    """Warn about header stamps far from the bag time (unsynchronised sensor clocks)."""
    return [
        f"{sensor.topic}: header stamps differ from the bag time by up to "
        f"{sensor.max_stamp_offset_ns / 1e9:.0f} s; if the sensor clock was not synchronised, "
        "import with stamp_source='bag' so scans match the GPS"
        for sensor in report.sensors.values()
        if sensor.max_stamp_offset_ns > STAMP_OFFSET_WARNING_NS
    ]
