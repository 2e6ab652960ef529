"""Scans to localise, in time order, from a run folder, a dataset root or a ROS bag.

A fused map needs Livox + Velodyne pairs: within each run, every Livox scan is paired
with the Velodyne scan nearest in time (:func:`vinelpr.fusion.pairing.pair_by_timestamp`,
the fusion config's tolerance), as ``vinelpr fuse`` paired the map scans. Livox scans
without a partner and Velodyne scans never used are counted in the report, not
localised. Where a run has a ``gps.csv`` each frame carries its true UTM position
(interpolated like the dataset loader does), else NaN.

A dataset of any layout (:mod:`vinelpr.datasets.layouts`) or one run folder of it can
be streamed; the layout finds each run's scans and true positions. A ROS bag is first
imported (:func:`vinelpr.datasets.importers.bag.import_bag`) into a temporary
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

from vinelpr.datasets.gps import DEFAULT_MAX_GAP_S
from vinelpr.datasets.importers.bag import import_bag
from vinelpr.datasets.layouts import LAYOUTS, Layout, RunFolder, detect, get_layout
from vinelpr.errors import DatasetError
from vinelpr.fusion.pairing import pair_by_timestamp
from vinelpr.io import read_cloud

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


def _run_frames(
    layout: Layout,
    run: RunFolder,
    label: str,
    sensors: Sequence[str],
    tolerance_s: float,
    zone: str | None,
    max_gap: float,
    report: StreamReport,
) -> list[ScanFrame]:
    def scans(sensor: str) -> tuple[np.ndarray, list[str], np.ndarray]:
        found = layout.run_scans(run, sensor, zone=zone, max_gap=max_gap)
        if not len(found[0]):
            report.notes.append(f"{label}: no {sensor} scans")
        return found

    if len(sensors) == 1:
        stamps, files, xy = scans(sensors[0])
        return [
            ScanFrame(int(t), label, {sensors[0]: f}, xy[i])
            for i, (t, f) in enumerate(zip(stamps, files, strict=True))
        ]
    livox_ts, livox_files, livox_xy = scans("livox")
    velodyne_ts, velodyne_files, _ = scans("velodyne")
    start = time.perf_counter()
    pairing = pair_by_timestamp(livox_ts, velodyne_ts, tolerance_s)
    share = (time.perf_counter() - start) * 1e3 / max(len(pairing), 1)
    report.unpaired_livox += len(pairing.unpaired_reference)
    report.unused_velodyne += len(pairing.unused_partner)
    return [
        ScanFrame(
            int(livox_ts[i]),
            label,
            {"livox": livox_files[i], "velodyne": velodyne_files[j]},
            livox_xy[i],
            share,
        )
        for i, j in zip(pairing.reference, pairing.partner, strict=True)
    ]


def _dataset_runs(
    layout: Layout,
    root: Path,
    runs: Sequence[str] | None,
    campaigns: Sequence[str] | None,
    sites: Sequence[str] | None,
) -> list[RunFolder]:
    found = [
        run
        for run in layout.runs(root)
        if (runs is None or run.id.run in runs)
        and (campaigns is None or run.id.campaign in campaigns)
        and (sites is None or run.id.site in sites)
    ]
    if not found:
        raise DatasetError(
            f"{root}: no run folder matches runs={runs} campaigns={campaigns} sites={sites}"
        )
    return found


def _single_run(path: Path) -> tuple[Layout, RunFolder] | None:
    """The layout and run of a run folder given on its own (e.g. ``vmd/vineyard/run2_05_v``)."""
    for layout in LAYOUTS.values():
        run = layout.open_run(path)
        if run is not None:
            return layout, run
    return None


def _dataset_layout(path: Path) -> Layout:
    """The layout of the dataset ``path``, or an error naming every source kind."""
    try:
        return detect(path)
    except DatasetError:
        expected = ", ".join(layout.title for layout in LAYOUTS.values())
        raise DatasetError(
            f"{path}: not a dataset ({expected}), one of its run folders, or a ROS bag"
        ) from None


def open_stream(
    source: str | Path,
    sensors: Sequence[str],
    *,
    runs: Sequence[str] | None = None,
    campaigns: Sequence[str] | None = None,
    sites: Sequence[str] | None = None,
    tolerance_s: float = 0.05,
    zone: str | None = None,
    gps_max_gap_s: float = DEFAULT_MAX_GAP_S,
    topics: Mapping[str, str] | None = None,
    progress: bool = False,
) -> ScanStream:
    """Frames of ``source`` for a map of ``sensors`` (``("livox", "velodyne")`` for a fused
    map, else one sensor). ``source``: a dataset root of any layout (filtered by
    ``runs``/``campaigns``/``sites``), one run folder of it (a generic sequence is both)
    or a ROS bag (``topics``: sensor -> topic, plus ``gps`` -> NavSatFix topic)."""
    path = Path(source)
    if not path.exists():
        raise DatasetError(f"localisation source not found: {path}")
    sensors = tuple(sensors)
    report = StreamReport(source=str(path))
    workdir = None
    if is_bag(path):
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
        report.notes += imported.warnings
        layout = get_layout("tempo_vine")
        bag_run = layout.open_run(imported.run_dir)
        run_list = [] if bag_run is None else [(bag_run, path.name)]
    elif (single := _single_run(path)) is not None:
        layout, run_list = single[0], [(single[1], path.name)]
    else:
        layout = _dataset_layout(path)
        run_list = [(r, r.id.label) for r in _dataset_runs(layout, path, runs, campaigns, sites)]
    frames: list[ScanFrame] = []
    try:
        for run, label in run_list:
            report.runs.append(label)
            frames += _run_frames(
                layout, run, label, sensors, tolerance_s, zone, gps_max_gap_s, report
            )
    except BaseException:
        if workdir is not None:
            workdir.cleanup()
        raise
    report.frames = len(frames)
    report.without_gps = sum(not frame.has_gps for frame in frames)
    return ScanStream(frames, report, workdir)
