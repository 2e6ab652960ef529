"""The TEMPO-VINE export layout ("vmd").

Layout::

    <root>/vmd/{vineyard|pergola}/<run>/pointcloud/<sensor_folder>/<timestamp_ns>.csv
    <root>/vmd/{vineyard|pergola}/<run>/gps.csv
    <root>/campaigns.yaml      (NN -> date, stage; also accepted in vmd/ or the site folder)
    <root>/calibration.yaml    (T_common_<sensor>)

Run folders are named ``run{1,2,3}_{NN}_{v|p}``: NN is the campaign index, ``v`` the
trellis vineyard and ``p`` the pergola. Sensor folders ``lidar3d_0``, ``lidar3d_1``
and ``lidar3d_2`` hold the Velodyne, Livox and Ouster scans; any other folder is a
sensor of that name (e.g. ``fused``). A run is ``RunId(site, campaign, run)``, e.g.
``RunId("vineyard", "05", "run2")`` for ``vmd/vineyard/run2_05_v``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np

from vinelpr.datasets.campaigns import CAMPAIGNS_FILE
from vinelpr.datasets.layouts.base import GpsFixes, GpsLayout, RunFolder, RunId, subfolders
from vinelpr.datasets.report import UNPARSABLE_FOLDER, LoadReport
from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text

__all__ = [
    "FOLDER_SENSORS",
    "RUN_PATTERN",
    "SENSOR_FOLDERS",
    "SITES",
    "TempoVineLayout",
    "find_vmd",
    "parse_run_name",
    "run_name",
    "sensor_folder",
    "write_gps_csv",
]

VMD = "vmd"
GPS_FILE = "gps.csv"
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


def find_vmd(root: Path) -> Path | None:
    """The ``vmd`` folder of a TEMPO-VINE root: ``root/vmd``, or ``root`` itself when it is
    named vmd and holds a site folder."""
    if (root / VMD).is_dir():
        return root / VMD
    if root.name == VMD and root.is_dir() and any((root / site).is_dir() for site in SITES):
        return root
    return None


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


class TempoVineLayout(GpsLayout):
    """``vmd/<site>/run<i>_<NN>_<v|p>/{pointcloud/<sensor folder>/, gps.csv}``."""

    name: ClassVar[str] = "tempo_vine"
    title: ClassVar[str] = "TEMPO-VINE export"
    signature: ClassVar[str] = "vmd/ folder"
    gps_name: ClassVar[str] = GPS_FILE

    def find(self, root: Path) -> Path | None:
        return find_vmd(root)

    def base(self, root: str | os.PathLike[str]) -> Path:
        return find_vmd(Path(root)) or Path(root) / VMD

    def parse_run(self, site: str, folder_name: str) -> RunId | None:
        parsed = parse_run_name(folder_name)
        if parsed is None or site not in SITES:
            return None
        return RunId(site, parsed[1], parsed[0])

    def checked_run(self, site: str, folder_name: str) -> RunId:
        """The RunId of ``folder_name`` in ``site``; raises DatasetError naming what is wrong."""
        if site not in SITES:
            raise DatasetError(f"site {site!r} is not one of {SITES}")
        parsed = parse_run_name(folder_name)
        if parsed is None:
            raise DatasetError(
                f"run folder name {folder_name!r} does not match run{{1,2,3}}_{{NN}}_{{v|p}}"
            )
        if parsed[2] != _SITE_SUFFIX[site]:
            raise DatasetError(
                f"run {folder_name!r} ends in _{parsed[2]} but site {site!r} expects "
                f"_{_SITE_SUFFIX[site]}"
            )
        return RunId(site, parsed[1], parsed[0])

    def run_folder(self, root: str | os.PathLike[str], run: RunId) -> Path:
        return self.base(root) / run.site / run_name(run.run, run.campaign, run.site)

    def scan_folder(self, root: str | os.PathLike[str], run: RunId, sensor: str) -> Path:
        return self.run_folder(root, run) / "pointcloud" / sensor_folder(sensor)

    def gps_file(self, root: str | os.PathLike[str], run: RunId) -> Path:
        return self.run_folder(root, run) / GPS_FILE

    def _run(self, run_dir: Path, site: str, campaign: str, run: str, shown: str) -> RunFolder:
        cloud_dir = run_dir / "pointcloud"
        sensors = {
            FOLDER_SENSORS.get(folder.name, folder.name): folder
            for folder in (subfolders(cloud_dir) if cloud_dir.is_dir() else [])
        }
        return RunFolder(RunId(site, campaign, run), run_dir, shown, sensors, run_dir / GPS_FILE)

    def open_run(self, folder: str | os.PathLike[str]) -> RunFolder | None:
        path = Path(folder)
        if not (path / "pointcloud").is_dir():
            return None
        parsed = parse_run_name(path.name)
        if parsed is None:
            site, campaign, run = "", "", path.name
        else:
            run, campaign, suffix = parsed
            site = next(name for name, letter in _SITE_SUFFIX.items() if letter == suffix)
        return self._run(path, site, campaign, run, path.name)

    def runs(
        self, root: str | os.PathLike[str], report: LoadReport | None = None
    ) -> list[RunFolder]:
        report = report if report is not None else LoadReport()
        vmd = find_vmd(Path(root))
        if vmd is None:
            return []
        found = []
        for site_dir in subfolders(vmd):
            if site_dir.name not in SITES:
                report.skip(UNPARSABLE_FOLDER, f"{site_dir.relative_to(vmd)} (site not in {SITES})")
                continue
            for run_dir in subfolders(site_dir):
                shown = str(run_dir.relative_to(vmd))
                parsed = parse_run_name(run_dir.name)
                if parsed is None:
                    report.skip(UNPARSABLE_FOLDER, f"{shown} (not run{{1,2,3}}_{{NN}}_{{v|p}})")
                    continue
                run, campaign, suffix = parsed
                if suffix != _SITE_SUFFIX[site_dir.name]:
                    report.note(
                        f"{shown}: run suffix _{suffix} does not match site {site_dir.name!r}"
                    )
                found.append(self._run(run_dir, site_dir.name, campaign, run, shown))
        return found

    def campaign_info(
        self, base: Path, runs: Sequence[RunFolder], report: LoadReport
    ) -> dict[RunId, tuple[str, str]]:
        tables = self.stage_tables(base, sorted({r.id.site for r in runs}), report)
        for site, table in tables.items():
            if table is None:
                report.note(
                    f"no {CAMPAIGNS_FILE} found for site {site!r} (looked in the site folder, "
                    "vmd/ and the dataset root): campaign dates and stages are empty"
                )
        info = {}
        for run in runs:
            table = tables[run.id.site]
            if table is None:
                continue
            if run.id.campaign not in table:
                report.note(
                    f"campaign {run.id.campaign!r} (site {run.id.site!r}) is not in "
                    f"{CAMPAIGNS_FILE}: its date and stage are empty"
                )
                continue
            info[run.id] = table[run.id.campaign]
        return info

    def write_gps(self, root: str | os.PathLike[str], run: RunId, fixes: GpsFixes) -> Path:
        return write_gps_csv(
            self.gps_file(root, run),
            fixes.timestamps,
            fixes.latitude,
            fixes.longitude,
            fixes.altitude,
            status=fixes.status,
        )
