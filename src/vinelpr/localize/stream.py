"""Scans to localise, in time order, from a run folder, a dataset root or a ROS bag.

A fused map needs Livox + Velodyne pairs: within each run, every Livox scan is paired
with the Velodyne scan nearest in time (:func:`vinelpr.fusion.pairing.pair_by_timestamp`,
the fusion config's tolerance), as ``vinelpr fuse`` paired the map scans. Livox scans
without a partner and Velodyne scans never used are counted in the report, not
localised. Where a run has a ``gps.csv`` each frame carries its true UTM position
(interpolated like the dataset loader does), else NaN.

A ROS bag is first imported (:func:`vinelpr.io.bags.import_bag`) into a temporary
TEMPO-VINE-layout folder, removed when the stream is closed.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.errors import DatasetError

__all__ = [
    "DEFAULT_TOPICS",
    "ScanFrame",
    "ScanStream",
    "StreamReport",
    "is_bag",
    "open_stream",
]

DEFAULT_TOPICS: dict[str, str] = {"livox": "/livox/lidar", "velodyne": "/velodyne_points"}


@dataclass(frozen=True)
class ScanFrame:
    """One scan (or scan pair) to localise: its time, run, files and true position."""

    timestamp: int
    run: str
    paths: dict[str, str]  # sensor -> scan file
    true_xy: np.ndarray  # (2,), NaN without GPS
    pairing_ms: float = 0.0  # this frame's share of the run's pairing time

    @property
    def has_gps(self) -> bool:
        """True when the frame has a true position."""
        return bool(np.all(np.isfinite(self.true_xy)))

    def clouds(self) -> dict[str, np.ndarray]:
        """The scans, read with :func:`vinelpr.io.read_cloud`."""
        from vinelpr.io import read_cloud

        return {sensor: read_cloud(path) for sensor, path in self.paths.items()}


@dataclass
class StreamReport:
    """What a stream holds and what it had to leave out."""

    source: str
    runs: list[str] = field(default_factory=list)
    frames: int = 0
    unpaired_livox: int = 0
    unused_velodyne: int = 0
    without_gps: int = 0
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line per fact."""
        lines = [f"{self.frames} scans to localise from {len(self.runs)} run(s) of {self.source}"]
        if self.unpaired_livox or self.unused_velodyne:
            lines.append(
                f"skipped: {self.unpaired_livox} Livox scans without a Velodyne partner, "
                f"{self.unused_velodyne} Velodyne scans unused"
            )
        if self.without_gps:
            lines.append(f"{self.without_gps} scans without a GPS position (not scored)")
        lines += [f"note: {note}" for note in self.notes]
        return "\n".join(lines)


class ScanStream:
    """Frames in time order per run (runs in name order); a context manager that removes
    the temporary folder of an imported bag on exit."""

    def __init__(
        self, frames: list[ScanFrame], report: StreamReport, workdir: Any | None = None
    ) -> None:
        self.frames = frames
        self.report = report
        self._workdir = workdir

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[ScanFrame]:
        return iter(self.frames)

    def close(self) -> None:
        """Remove the temporary import folder (if any)."""
        if self._workdir is not None:
            self._workdir.cleanup()
            self._workdir = None

    def __enter__(self) -> ScanStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def is_bag(path: Path) -> bool:
    """A ROS 1 ``.bag`` file or a ROS 2 bag folder (with ``metadata.yaml``)."""
    return (path.is_file() and path.suffix == ".bag") or (
        path.is_dir() and (path / "metadata.yaml").is_file()
    )


def _scans(run_dir: Path, sensor: str) -> tuple[np.ndarray, list[str]]:
    from vinelpr.datasets.report import LoadReport
    from vinelpr.datasets.scanfiles import list_timestamped_scans
    from vinelpr.datasets.tempo_vine import SENSOR_FOLDERS

    folder = run_dir / "pointcloud" / SENSOR_FOLDERS.get(sensor, sensor)
    if not folder.is_dir():
        return np.zeros(0, dtype=np.int64), []
    return list_timestamped_scans(folder, LoadReport(root=str(run_dir)))


def _true_positions(
    run_dir: Path, timestamps: np.ndarray, zone: str | None, max_gap: float
) -> np.ndarray:
    from vinelpr.datasets import associate, read_gps_csv
    from vinelpr.io import latlon_to_utm

    xy = np.full((len(timestamps), 2), np.nan)
    gps = run_dir / "gps.csv"
    if not gps.is_file() or not len(timestamps):
        return xy
    track = read_gps_csv(gps)
    if len(track) == 0:
        return xy
    east, north, _ = latlon_to_utm(track.latitude, track.longitude, zone=zone or None)
    fix_xy = np.column_stack([np.asarray(east, float), np.asarray(north, float)])
    return associate(timestamps, track.timestamps, fix_xy, track.status, max_gap).xy


def _run_frames(
    run_dir: Path,
    label: str,
    sensors: Sequence[str],
    tolerance_s: float,
    zone: str | None,
    max_gap: float,
    report: StreamReport,
) -> list[ScanFrame]:
    from vinelpr.fusion.pairing import pair_by_timestamp

    if len(sensors) == 1:
        stamps, files = _scans(run_dir, sensors[0])
        if not len(stamps):
            report.notes.append(f"{label}: no {sensors[0]} scans")
        xy = _true_positions(run_dir, stamps, zone, max_gap)
        return [
            ScanFrame(int(t), label, {sensors[0]: f}, xy[i])
            for i, (t, f) in enumerate(zip(stamps, files, strict=True))
        ]
    livox_ts, livox_files = _scans(run_dir, "livox")
    velodyne_ts, velodyne_files = _scans(run_dir, "velodyne")
    for name, stamps in (("livox", livox_ts), ("velodyne", velodyne_ts)):
        if not len(stamps):
            report.notes.append(f"{label}: no {name} scans")
    start = time.perf_counter()
    pairing = pair_by_timestamp(livox_ts, velodyne_ts, tolerance_s)
    share = (time.perf_counter() - start) * 1e3 / max(len(pairing), 1)
    report.unpaired_livox += len(pairing.unpaired_reference)
    report.unused_velodyne += len(pairing.unused_partner)
    xy = _true_positions(run_dir, livox_ts[pairing.reference], zone, max_gap)
    return [
        ScanFrame(
            int(livox_ts[i]),
            label,
            {"livox": livox_files[i], "velodyne": velodyne_files[j]},
            xy[k],
            share,
        )
        for k, (i, j) in enumerate(zip(pairing.reference, pairing.partner, strict=True))
    ]


def _dataset_runs(
    root: Path,
    runs: Sequence[str] | None,
    campaigns: Sequence[str] | None,
    sites: Sequence[str] | None,
) -> list[tuple[Path, str]]:
    from vinelpr.datasets.tempo_vine import find_vmd, parse_run_name

    vmd = find_vmd(root)
    assert vmd is not None
    found = []
    for run_dir in sorted(vmd.glob("*/*/pointcloud")):
        run_dir = run_dir.parent
        parsed = parse_run_name(run_dir.name)
        site = run_dir.parent.name
        if parsed is None:
            continue
        run, campaign, _ = parsed
        if (
            (runs is None or run in runs)
            and (campaigns is None or campaign in campaigns)
            and (sites is None or site in sites)
        ):
            found.append((run_dir, f"{site}/{campaign}/{run}"))
    if not found:
        raise DatasetError(
            f"{root}: no run folder matches runs={runs} campaigns={campaigns} sites={sites}"
        )
    return found


def open_stream(
    source: str | Path,
    sensors: Sequence[str],
    *,
    runs: Sequence[str] | None = None,
    campaigns: Sequence[str] | None = None,
    sites: Sequence[str] | None = None,
    tolerance_s: float = 0.05,
    zone: str | None = None,
    gps_max_gap_s: float = 0.2,
    topics: Mapping[str, str] | None = None,
    progress: bool = False,
) -> ScanStream:
    """Frames of ``source`` for a map of ``sensors`` (``("livox", "velodyne")`` for a fused
    map, else one sensor). ``source``: a run folder (``<run>/pointcloud/...``), a
    TEMPO-VINE dataset root (filtered by ``runs``/``campaigns``/``sites``) or a ROS bag
    (``topics``: sensor -> topic, plus ``gps`` -> NavSatFix topic)."""
    from vinelpr.datasets.tempo_vine import find_vmd

    path = Path(source)
    if not path.exists():
        raise DatasetError(f"localisation source not found: {path}")
    sensors = tuple(sensors)
    report = StreamReport(source=str(path))
    workdir = None
    if is_bag(path):
        from vinelpr.io.bags import import_bag

        mapping = {**DEFAULT_TOPICS, **dict(topics or {})}
        gps_topic = mapping.pop("gps", None)
        workdir = tempfile.TemporaryDirectory(prefix="vinelpr-localize-")
        imported = import_bag(
            path,
            workdir.name,
            {sensor: mapping[sensor] for sensor in sensors},
            gps_topic,
            progress=progress,
        )
        run_list = [(imported.run_dir, path.name)]
        report.notes += imported.warnings
    elif (path / "pointcloud").is_dir():
        run_list = [(path, path.name)]
    elif find_vmd(path) is not None:
        run_list = _dataset_runs(path, runs, campaigns, sites)
    else:
        raise DatasetError(
            f"{path}: not a run folder (no pointcloud/), a TEMPO-VINE root (no vmd/) or a ROS bag"
        )
    frames: list[ScanFrame] = []
    try:
        for run_dir, label in run_list:
            report.runs.append(label)
            frames += _run_frames(run_dir, label, sensors, tolerance_s, zone, gps_max_gap_s, report)
    except BaseException:
        if workdir is not None:
            workdir.cleanup()
        raise
    report.frames = len(frames)
    report.without_gps = sum(not frame.has_gps for frame in frames)
    return ScanStream(frames, report, workdir)
