"""The TEMPO-VINE export layout ("vmd"): writers, and the reader that builds a Manifest.

Layout::

    <root>/vmd/{vineyard|pergola}/<run>/pointcloud/<sensor_folder>/<timestamp_ns>.csv
    <root>/vmd/{vineyard|pergola}/<run>/gps.csv
    <root>/campaigns.yaml      (NN -> date, stage; also accepted in vmd/ or the site folder)
    <root>/calibration.yaml    (T_common_<sensor>)

Run folders are named ``run{1,2,3}_{NN}_{v|p}``: NN is the campaign index, ``v`` the
trellis vineyard and ``p`` the pergola. Sensor folders ``lidar3d_0``, ``lidar3d_1``
and ``lidar3d_2`` hold the Velodyne, Livox and Ouster scans; any other folder is a
sensor of that name (e.g. ``fused``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.datasets.calibration import read_calibration_yaml, write_calibration_yaml
from vinelpr.datasets.campaigns import (
    CAMPAIGNS_FILE,
    STAGES,
    Campaign,
    find_campaigns_yaml,
    read_campaigns_yaml,
    write_campaigns_yaml,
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
from vinelpr.datasets.report import (
    INVALID_GPS_FIX,
    RUN_WITHOUT_GPS,
    SCAN_WITHOUT_GPS,
    UNPARSABLE_FOLDER,
    LoadReport,
)
from vinelpr.datasets.scanfiles import list_timestamped_scans, write_scan_as
from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text

__all__ = [
    "FOLDER_SENSORS",
    "LAYOUT",
    "RUN_PATTERN",
    "SENSOR_FOLDERS",
    "SITES",
    "find_vmd",
    "gps_path",
    "parse_run_name",
    "read_calibration_yaml",
    "read_tempo_vine",
    "run_name",
    "scan_path",
    "sensor_folder",
    "write_calibration_yaml",
    "write_campaigns_yaml",
    "write_gps_csv",
    "write_scan",
]

LAYOUT = "tempo_vine"
VMD = "vmd"
SITES: tuple[str, ...] = ("vineyard", "pergola")
_SITE_SUFFIX = {"vineyard": "v", "pergola": "p"}

#: Sensor folder -> sensor name; any other folder name is a sensor of that name.
FOLDER_SENSORS: dict[str, str] = {
    "lidar3d_0": "velodyne",
    "lidar3d_1": "livox",
    "lidar3d_2": "ouster",
}
#: Sensor name -> sensor folder (the inverse of FOLDER_SENSORS).
SENSOR_FOLDERS: dict[str, str] = {sensor: folder for folder, sensor in FOLDER_SENSORS.items()}

#: Strict run-folder pattern: run index 1-3, two-digit campaign, site letter.
RUN_PATTERN = re.compile(r"^run([123])_(\d{2})_([vp])$")
_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def parse_run_name(name: str) -> tuple[str, str, str] | None:
    """Split ``run2_05_v`` into ``("run2", "05", "v")``; None when it does not match."""
    match = RUN_PATTERN.match(name)
    if match is None:
        return None
    return f"run{match.group(1)}", match.group(2), match.group(3)


def run_name(run: str, campaign: str, site: str) -> str:
    """Build the run folder name, e.g. ``run_name("run1", "05", "vineyard") == "run1_05_v"``."""
    if site not in _SITE_SUFFIX:
        raise DatasetError(f"site {site!r} is not one of {SITES}")
    name = f"{run}_{campaign}_{_SITE_SUFFIX[site]}"
    if RUN_PATTERN.match(name) is None:
        raise DatasetError(f"run {run!r} / campaign {campaign!r} do not form a valid run name")
    return name


def sensor_folder(sensor: str) -> str:
    """Folder name of ``sensor`` (``velodyne -> lidar3d_0``; other names map to themselves)."""
    if not _NAME_PATTERN.match(sensor):
        raise DatasetError(f"invalid sensor name {sensor!r}")
    return SENSOR_FOLDERS.get(sensor, sensor)


def _check_site_run(site: str, run: str) -> None:
    if site not in SITES:
        raise DatasetError(f"site {site!r} is not one of {SITES}")
    parsed = parse_run_name(run)
    if parsed is None:
        raise DatasetError(f"run folder name {run!r} does not match run{{1,2,3}}_{{NN}}_{{v|p}}")
    if parsed[2] != _SITE_SUFFIX[site]:
        raise DatasetError(
            f"run {run!r} ends in _{parsed[2]} but site {site!r} expects _{_SITE_SUFFIX[site]}"
        )


def scan_path(root: str | os.PathLike[str], site: str, run: str, sensor: str) -> Path:
    """The folder ``<root>/vmd/<site>/<run>/pointcloud/<sensor_folder>`` (not created)."""
    _check_site_run(site, run)
    return Path(root) / VMD / site / run / "pointcloud" / sensor_folder(sensor)


def gps_path(root: str | os.PathLike[str], site: str, run: str) -> Path:
    """The path ``<root>/vmd/<site>/<run>/gps.csv``."""
    _check_site_run(site, run)
    return Path(root) / VMD / site / run / "gps.csv"


def write_scan(
    root: str | os.PathLike[str],
    site: str,
    run: str,
    sensor: str,
    timestamp_ns: int,
    points: np.ndarray,
    scan_format: str = "csv",
) -> Path:
    """Write one scan as ``<timestamp_ns>.csv`` (x,y,z,intensity; the TEMPO-VINE text
    format) or, with ``scan_format="npz"``, as a compact ``<timestamp_ns>.npz``,
    atomically; returns its path."""
    timestamp = int(timestamp_ns)
    if timestamp < 0 or timestamp != timestamp_ns:
        raise DatasetError(
            f"scan timestamp must be a non-negative integer (ns), got {timestamp_ns!r}"
        )
    return write_scan_as(scan_path(root, site, run, sensor), timestamp, points, scan_format)


def write_gps_csv(
    path: str | os.PathLike[str],
    timestamps_ns: Sequence[int] | np.ndarray,
    latitude: Sequence[float] | np.ndarray,
    longitude: Sequence[float] | np.ndarray,
    altitude: Sequence[float] | np.ndarray,
    status: Sequence[int] | np.ndarray | None = None,
    segment: Sequence[int] | np.ndarray | None = None,
) -> Path:
    """Write a ``gps.csv`` (timestamp,latitude,longitude,altitude[,status][,segment]) atomically.

    Timestamps are integer nanoseconds; latitude/longitude are written with 10
    decimals (about 10 micrometres), altitude with 4. ``status`` is the NMEA GGA fix
    quality (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float).
    """
    stamps = np.asarray(timestamps_ns)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise DatasetError("gps timestamps must be a 1-D array of integer nanoseconds")
    columns: list[tuple[str, np.ndarray, str]] = [
        ("timestamp", stamps.astype(np.int64), "{:d}"),
        ("latitude", np.asarray(latitude, dtype=np.float64), "{:.10f}"),
        ("longitude", np.asarray(longitude, dtype=np.float64), "{:.10f}"),
        ("altitude", np.asarray(altitude, dtype=np.float64), "{:.4f}"),
    ]
    for name, values in (("status", status), ("segment", segment)):
        if values is not None:
            array = np.asarray(values)
            if not np.issubdtype(array.dtype, np.integer):
                raise DatasetError(f"gps {name} must be integers")
            columns.append((name, array.astype(np.int64), "{:d}"))
    for name, values, _ in columns:
        if values.shape != stamps.shape:
            raise DatasetError(
                f"gps column {name!r} has {values.shape} values, expected {stamps.shape}"
            )
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            raise DatasetError(f"gps column {name!r} has non-finite values")
    header = ",".join(name for name, _, _ in columns)
    row_format = ",".join(fmt for _, _, fmt in columns)
    lines = [header]
    lines += [
        row_format.format(*row)
        for row in zip(*(values.tolist() for _, values, _ in columns), strict=True)
    ]
    path = Path(path)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


# -- reader -------------------------------------------------------------------------------


@dataclass
class _RunScans:
    site: str
    run: str
    campaign: str
    folder: Path
    sensors: list[str]
    timestamps: list[np.ndarray]
    paths: list[list[str]]
    track: GpsTrack


def find_vmd(root: Path) -> Path | None:
    """The ``vmd`` folder of a TEMPO-VINE root (``root/vmd``, or ``root`` itself if named vmd)."""
    if (root / VMD).is_dir():
        return root / VMD
    if root.name == VMD and root.is_dir():
        return root
    return None


def _subfolders(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def _campaign_tables(
    vmd: Path, sites: Sequence[str], report: LoadReport
) -> dict[str, dict[str, Campaign] | None]:
    tables: dict[str, dict[str, Campaign] | None] = {}
    for site in sites:
        found = find_campaigns_yaml([vmd / site, vmd, vmd.parent])
        if found is None:
            report.note(
                f"no {CAMPAIGNS_FILE} found for site {site!r} (looked in the site folder, vmd/ "
                "and the dataset root): campaign dates and stages are empty"
            )
            tables[site] = None
            continue
        table = read_campaigns_yaml(found)
        for entry in table.values():
            if entry.stage and entry.stage not in STAGES:
                report.note(f"{found}: campaign {entry.key!r} has unknown stage {entry.stage!r}")
        tables[site] = table
    return tables


def _collect_runs(
    root: Path, vmd: Path, report: LoadReport, max_speed: float | None
) -> list[_RunScans]:
    """Every parsable run folder with scans and a usable gps.csv; the rest goes to report."""
    runs: list[_RunScans] = []
    for site_dir in _subfolders(vmd):
        if site_dir.name not in SITES:
            report.skip(UNPARSABLE_FOLDER, f"{site_dir.relative_to(vmd)} (site not in {SITES})")
            continue
        for run_dir in _subfolders(site_dir):
            shown = str(run_dir.relative_to(vmd))
            parsed = parse_run_name(run_dir.name)
            if parsed is None:
                report.skip(UNPARSABLE_FOLDER, f"{shown} (not run{{1,2,3}}_{{NN}}_{{v|p}})")
                continue
            run, campaign, suffix = parsed
            if suffix != _SITE_SUFFIX[site_dir.name]:
                report.note(f"{shown}: run suffix _{suffix} does not match site {site_dir.name!r}")
            sensors, stamps, paths = [], [], []
            cloud_dir = run_dir / "pointcloud"
            for sensor_dir in _subfolders(cloud_dir) if cloud_dir.is_dir() else []:
                ts, files = list_timestamped_scans(sensor_dir, report, root)
                if len(ts):
                    sensors.append(FOLDER_SENSORS.get(sensor_dir.name, sensor_dir.name))
                    stamps.append(ts)
                    paths.append(files)
            if not sensors:
                report.note(f"{shown}: no scans")
                continue
            num_scans = sum(len(ts) for ts in stamps)
            gps_file = run_dir / "gps.csv"
            if not gps_file.is_file():
                report.skip(RUN_WITHOUT_GPS, f"{shown} (no gps.csv; {num_scans} scans)")
                continue
            track = read_gps_csv(gps_file, max_speed=max_speed)
            report.skip(INVALID_GPS_FIX, str(gps_file.relative_to(root)), track.num_invalid)
            if len(track) == 0:
                report.skip(
                    RUN_WITHOUT_GPS, f"{shown} (gps.csv has no valid fix; {num_scans} scans)"
                )
                continue
            runs.append(
                _RunScans(site_dir.name, run, campaign, run_dir, sensors, stamps, paths, track)
            )
    return runs


def read_tempo_vine(
    root: str | os.PathLike[str],
    *,
    max_gap: float = DEFAULT_MAX_GAP_S,
    zone: str | None = None,
    allow_mixed_zones: bool = False,
    max_speed: float | None = DEFAULT_MAX_SPEED,
) -> tuple[Manifest, LoadReport]:
    """Read a TEMPO-VINE export into a Manifest (one row per scan with a GPS position).

    Unknown site or run folder names, non-integer scan names, runs without a usable
    ``gps.csv`` and scans without a fix within ``max_gap`` seconds are skipped and
    counted in the returned LoadReport. Each run's UTM zone is the one its own fixes lie
    in (``zone`` forces one); runs of one site in different zones are refused unless
    ``allow_mixed_zones``. GPS jumps faster than ``max_speed`` m/s are refused (see
    :func:`~vinelpr.datasets.gps.read_gps_csv`). Raises DatasetError when no scan is left.
    """
    root = Path(root).absolute()
    report = LoadReport(root=str(root), layout=LAYOUT)
    vmd = find_vmd(root)
    if vmd is None:
        raise DatasetError(f"{root} is not a TEMPO-VINE export: no vmd/ folder")

    runs = _collect_runs(root, vmd, report, max_speed)
    if not runs:
        raise DatasetError(f"no usable scans in TEMPO-VINE export {root}:\n{report}")
    tables = _campaign_tables(vmd, sorted({r.site for r in runs}), report)
    positions, zones = tracks_to_utm(
        [r.track for r in runs],
        zone=zone,
        labels=[f"run {r.folder.relative_to(vmd)}" for r in runs],
        sites=[r.site for r in runs],
        allow_mixed_zones=allow_mixed_zones,
    )

    parts: list[Manifest] = []
    for entry, fix_xy, zone_out in zip(runs, positions, zones, strict=True):
        table = tables[entry.site]
        campaign = table.get(entry.campaign) if table is not None else None
        if table is not None and campaign is None:
            report.note(
                f"campaign {entry.campaign!r} (site {entry.site!r}) is not in {CAMPAIGNS_FILE}: "
                "its date and stage are empty"
            )
        for sensor, ts, files in zip(entry.sensors, entry.timestamps, entry.paths, strict=True):
            match = associate(ts, entry.track.timestamps, fix_xy, entry.track.status, max_gap)
            label = f"{entry.folder.relative_to(vmd)}/{sensor}"
            report.skip(SCAN_WITHOUT_GPS, label, int(np.count_nonzero(~match.valid)))
            mismatch = time_mismatch_note(label, ts, entry.track.timestamps)
            if mismatch:
                report.note(mismatch)
            keep = np.flatnonzero(match.valid)
            parts.append(
                Manifest(
                    dataset=LAYOUT,
                    site=entry.site,
                    campaign=entry.campaign,
                    date=campaign.date if campaign else "",
                    stage=campaign.stage if campaign else "",
                    run=entry.run,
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
