"""What every dataset layout provides, and the reading skeleton of the GPS layouts.

A *layout* knows where a dataset keeps its runs, the scans of each sensor, the GPS
(or pose) file and the campaign table, and how to write them. Everything else
(fusion, localisation, the simulator's output, the bag importer) asks the layout
instead of building paths by hand. A run is named by a :class:`RunId` whose fields
are the Manifest's ``site``, ``campaign`` and ``run`` columns, so a Manifest row
leads back to its folder: ``layout.scan_folder(root, RunId.of(row), sensor)``.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from vinelpr.datasets.campaigns import (
    CAMPAIGNS_FILE,
    STAGES,
    find_campaigns_yaml,
    read_campaigns_yaml,
)
from vinelpr.datasets.gps import (
    DEFAULT_MAX_GAP_S,
    DEFAULT_MAX_SPEED,
    GpsTrack,
    associate,
    read_gps_csv,
    time_mismatch_note,
    tracks_to_utm,
)
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.report import INVALID_GPS_FIX, RUN_WITHOUT_GPS, SCAN_WITHOUT_GPS, LoadReport
from vinelpr.datasets.scanfiles import list_timestamped_scans, write_scan_as
from vinelpr.errors import DatasetError

__all__ = [
    "GpsFixes",
    "GpsLayout",
    "Layout",
    "RunFolder",
    "RunId",
    "subfolders",
]

#: Files at a dataset root that every layout shares (copied beside derived datasets).
ROOT_METADATA: tuple[str, ...] = (CAMPAIGNS_FILE, "calibration.yaml")


@dataclass(frozen=True, order=True)
class RunId:
    """One run of a dataset, by the Manifest columns that name it."""

    site: str
    campaign: str
    run: str

    @classmethod
    def of(cls, row: Mapping[str, Any] | Sequence[Any]) -> RunId:
        """From a Manifest row mapping (``site``, ``campaign``, ``run``) or a triple."""
        if isinstance(row, Mapping):
            return cls(str(row["site"]), str(row["campaign"]), str(row["run"]))
        site, campaign, run = row
        return cls(str(site), str(campaign), str(run))

    @property
    def label(self) -> str:
        """``site/campaign/run`` without empty parts (a generic sequence is its name)."""
        parts = [self.site, self.campaign, self.run]
        unique = [p for i, p in enumerate(parts) if p and p not in parts[:i]]
        return "/".join(unique)


@dataclass
class RunFolder:
    """A run as found on disk: its folder, its sensors' scan folders and its GPS file."""

    id: RunId
    folder: Path
    shown: str  # how reports name it (relative to the layout folder)
    sensors: dict[str, Path] = field(default_factory=dict)  # sensor -> scan folder
    gps: Path | None = None
    date: str = ""  # known from the folder name (BLT sessions), else from campaigns.yaml


@dataclass(frozen=True)
class GpsFixes:
    """GPS fixes to write: times (ns), WGS-84 position, NMEA fix quality, covariance (m^2)."""

    timestamps: np.ndarray
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray
    status: np.ndarray  # NMEA GGA fix quality (4 RTK fixed, 5 RTK float)
    covariance: np.ndarray | None = None  # (N, 3): east, north, up variances


def subfolders(folder: Path) -> list[Path]:
    """Visible subfolders of ``folder``, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def check_timestamp(timestamp_ns: int) -> int:
    """``timestamp_ns`` as an int; refuses negative or fractional values."""
    stamp = int(timestamp_ns)
    if stamp < 0 or stamp != timestamp_ns:
        raise DatasetError(
            f"scan timestamp must be a non-negative integer (ns), got {timestamp_ns!r}"
        )
    return stamp


class Layout(ABC):
    """A dataset layout: detect it, read it into a Manifest, find and write its files."""

    #: Registry name, also the Manifest's ``dataset`` column (e.g. ``tempo_vine``).
    name: ClassVar[str]
    #: How messages name it (e.g. ``TEMPO-VINE export``).
    title: ClassVar[str]
    #: What :meth:`detect` looks for, for the "unknown layout" error.
    signature: ClassVar[str]
    #: Whether a run holds several sensors (so fused scans can sit beside the real ones).
    multi_sensor: ClassVar[bool] = True
    #: The keyword options :meth:`read` accepts.
    read_options: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def find(self, root: Path) -> Path | None:
        """The layout's own folder under ``root`` (``vmd/``, ``blt/``, the sequences), or None."""

    def detect(self, root: str | os.PathLike[str]) -> bool:
        """True when ``root`` is a dataset of this layout."""
        path = Path(root)
        return path.is_dir() and self.find(path) is not None

    @abstractmethod
    def read(self, root: str | os.PathLike[str], **options: Any) -> tuple[Manifest, LoadReport]:
        """Read ``root`` into a Manifest and a LoadReport of what was skipped."""

    @abstractmethod
    def runs(
        self, root: str | os.PathLike[str], report: LoadReport | None = None
    ) -> list[RunFolder]:
        """Every run folder of ``root`` in name order (unparsable folders go to ``report``)."""

    @abstractmethod
    def base(self, root: str | os.PathLike[str]) -> Path:
        """The folder under ``root`` that holds the runs (may not exist yet)."""

    @abstractmethod
    def parse_run(self, site: str, folder_name: str) -> RunId | None:
        """The RunId of the run folder ``folder_name`` of ``site``; None when unparsable."""

    def open_run(self, folder: str | os.PathLike[str]) -> RunFolder | None:
        """``folder`` as one run of this layout given on its own (e.g. a run folder copied
        out of its dataset); None when it is not one."""
        return None

    @abstractmethod
    def run_folder(self, root: str | os.PathLike[str], run: RunId) -> Path:
        """The folder of ``run`` (not created)."""

    @abstractmethod
    def scan_folder(self, root: str | os.PathLike[str], run: RunId, sensor: str) -> Path:
        """Where ``run`` keeps the scans of ``sensor`` (not created)."""

    @abstractmethod
    def gps_file(self, root: str | os.PathLike[str], run: RunId) -> Path:
        """The GPS (or pose) file of ``run`` (not created)."""

    def campaign_key(self, run: RunId) -> str:
        """The key of ``run`` in ``campaigns.yaml``."""
        return run.campaign

    def run_metadata(self, root: str | os.PathLike[str], run: RunId) -> list[Path]:
        """Files besides scans that ``run`` needs to load (its GPS or pose file)."""
        gps = self.gps_file(root, run)
        return [gps] if gps.is_file() else []

    def write_scan(
        self,
        root: str | os.PathLike[str],
        run: RunId,
        sensor: str,
        timestamp_ns: int,
        points: np.ndarray,
        scan_format: str = "csv",
    ) -> Path:
        """Write one scan as ``<timestamp_ns>.<csv|npz>`` where the layout expects it."""
        folder = self.scan_folder(root, run, sensor)
        return write_scan_as(folder, check_timestamp(timestamp_ns), points, scan_format)

    @abstractmethod
    def write_gps(self, root: str | os.PathLike[str], run: RunId, fixes: GpsFixes) -> Path:
        """Write the GPS file of ``run`` atomically; returns its path."""

    @abstractmethod
    def run_scans(
        self, run: RunFolder, sensor: str, *, zone: str | None = None, max_gap: float
    ) -> tuple[np.ndarray, list[str], np.ndarray]:
        """The scans of ``sensor`` in ``run`` in time order: timestamps (ns), paths and
        true positions (N, 2), NaN where the run has no position for a scan."""


@dataclass
class _RunScans:
    folder: RunFolder
    sensors: list[str]
    timestamps: list[np.ndarray]
    paths: list[list[str]]
    track: GpsTrack


class GpsLayout(Layout):
    """A layout of runs with GPS files; the reading skeleton TEMPO-VINE and BLT share."""

    #: How the GPS file is named in messages (``gps.csv``).
    gps_name: ClassVar[str]
    #: How a run is named in messages about UTM zones (``run``, ``session``).
    run_word: ClassVar[str] = "run"
    read_options: ClassVar[tuple[str, ...]] = ("max_gap", "zone", "allow_mixed_zones", "max_speed")

    def read_track(self, path: Path, *, max_speed: float | None, **options: Any) -> GpsTrack:
        """Read one GPS file (``options``: layout-specific, e.g. BLT's status convention)."""
        return read_gps_csv(path, max_speed=max_speed, **options)

    def run_scans(
        self, run: RunFolder, sensor: str, *, zone: str | None = None, max_gap: float
    ) -> tuple[np.ndarray, list[str], np.ndarray]:
        folder = run.sensors.get(sensor)
        if folder is None or not folder.is_dir():
            return np.zeros(0, dtype=np.int64), [], np.zeros((0, 2))
        stamps, files = list_timestamped_scans(folder, LoadReport(root=str(run.folder)))
        xy = np.full((len(stamps), 2), np.nan)
        if run.gps is None or not run.gps.is_file() or not len(stamps):
            return stamps, files, xy
        track = self.read_track(run.gps, max_speed=DEFAULT_MAX_SPEED)
        if len(track) == 0:
            return stamps, files, xy
        (fix_xy,), _ = tracks_to_utm([track], zone=zone or None, labels=[run.shown])
        xy = associate(stamps, track.timestamps, fix_xy, track.status, max_gap).xy
        return stamps, files, xy

    def scan_label(self, run: RunFolder, sensor: str) -> str:
        """How the report names the scans of ``sensor`` in ``run``."""
        return f"{run.shown}/{sensor}"

    @abstractmethod
    def campaign_info(
        self, base: Path, runs: Sequence[RunFolder], report: LoadReport
    ) -> dict[RunId, tuple[str, str]]:
        """(date, stage) of every run, from the campaign tables (notes go to ``report``)."""

    def stage_tables(
        self, base: Path, sites: Sequence[str], report: LoadReport
    ) -> dict[str, dict[str, tuple[str, str]] | None]:
        """Per site, the nearest ``campaigns.yaml`` (site folder, layout folder, root) as
        ``{key: (date, stage)}``; None where none was found. Unknown stages are noted."""
        tables: dict[str, dict[str, tuple[str, str]] | None] = {}
        for site in sites:
            found = find_campaigns_yaml([base / site, base, base.parent])
            if found is None:
                tables[site] = None
                continue
            table = {}
            for key, entry in read_campaigns_yaml(found).items():
                if entry.stage and entry.stage not in STAGES:
                    report.note(f"{found}: campaign {key!r} has unknown stage {entry.stage!r}")
                table[key] = (entry.date, entry.stage)
            tables[site] = table
        return tables

    def _collect(
        self, root: Path, report: LoadReport, max_speed: float | None, options: dict[str, Any]
    ) -> list[_RunScans]:
        collected = []
        for run in self.runs(root, report):
            sensors, stamps, paths = [], [], []
            for sensor, folder in run.sensors.items():
                ts, files = list_timestamped_scans(folder, report, root)
                if len(ts):
                    sensors.append(sensor)
                    stamps.append(ts)
                    paths.append(files)
            if not sensors:
                report.note(f"{run.shown}: no scans")
                continue
            num_scans = sum(len(ts) for ts in stamps)
            if run.gps is None or not run.gps.is_file():
                report.skip(RUN_WITHOUT_GPS, f"{run.shown} (no {self.gps_name}; {num_scans} scans)")
                continue
            track = self.read_track(run.gps, max_speed=max_speed, **options)
            report.skip(INVALID_GPS_FIX, str(run.gps.relative_to(root)), track.num_invalid)
            if len(track) == 0:
                report.skip(
                    RUN_WITHOUT_GPS,
                    f"{run.shown} ({self.gps_name} has no valid fix; {num_scans} scans)",
                )
                continue
            collected.append(_RunScans(run, sensors, stamps, paths, track))
        return collected

    def read(
        self,
        root: str | os.PathLike[str],
        *,
        max_gap: float = DEFAULT_MAX_GAP_S,
        zone: str | None = None,
        allow_mixed_zones: bool = False,
        max_speed: float | None = DEFAULT_MAX_SPEED,
        **options: Any,
    ) -> tuple[Manifest, LoadReport]:
        """Read the dataset into a Manifest (one row per scan with a GPS position).

        Unknown folder names, non-integer scan names, runs without a usable GPS file
        and scans without a fix within ``max_gap`` seconds are skipped and counted in
        the LoadReport. Each run's UTM zone is the one its own fixes lie in (``zone``
        forces one); runs of one site in different zones are refused unless
        ``allow_mixed_zones``. GPS jumps faster than ``max_speed`` m/s are refused (see
        :func:`~vinelpr.datasets.gps.read_gps_csv`). Raises DatasetError when no scan
        is left.
        """
        root = Path(root).absolute()
        report = LoadReport(root=str(root), layout=self.name)
        base = self.find(root)
        if base is None:
            raise DatasetError(f"{root} is not a {self.title}: no {self.signature}")
        runs = self._collect(root, report, max_speed, options)
        if not runs:
            raise DatasetError(f"no usable scans in {self.title} {root}:\n{report}")
        info = self.campaign_info(base, [r.folder for r in runs], report)
        positions, zones = tracks_to_utm(
            [r.track for r in runs],
            zone=zone,
            labels=[f"{self.run_word} {r.folder.shown}" for r in runs],
            sites=[r.folder.id.site for r in runs],
            allow_mixed_zones=allow_mixed_zones,
        )
        parts: list[Manifest] = []
        for entry, fix_xy, zone_out in zip(runs, positions, zones, strict=True):
            run = entry.folder
            date, stage = info.get(run.id, (run.date, ""))
            for sensor, ts, files in zip(entry.sensors, entry.timestamps, entry.paths, strict=True):
                match = associate(ts, entry.track.timestamps, fix_xy, entry.track.status, max_gap)
                label = self.scan_label(run, sensor)
                report.skip(SCAN_WITHOUT_GPS, label, int(np.count_nonzero(~match.valid)))
                mismatch = time_mismatch_note(label, ts, entry.track.timestamps)
                if mismatch:
                    report.note(mismatch)
                keep = np.flatnonzero(match.valid)
                parts.append(
                    Manifest(
                        dataset=self.name,
                        site=run.id.site,
                        campaign=run.id.campaign,
                        date=date,
                        stage=stage,
                        run=run.id.run,
                        sensor=sensor,
                        timestamp=ts[keep],
                        path=np.asarray(files, dtype=np.str_)[keep],
                        easting=match.xy[keep, 0],
                        northing=match.xy[keep, 1],
                        zone=zone_out,
                        gps_status=match.status[keep],
                    )
                )
        manifest = Manifest.concat(parts)
        if len(manifest) == 0:
            raise DatasetError(f"no scan of {root} has a GPS fix within {max_gap} s:\n{report}")
        return manifest, report
