"""The BLT (Bacchus Long-Term) export layout.

Layout::

    <root>/blt/<site>/<YYYY-MM-DD-hh-mm-ss>/robot0/lidar_3d/data/<ns>.csv
    <root>/blt/<site>/<YYYY-MM-DD-hh-mm-ss>/robot0/gps0/data.csv

``gps0/data.csv`` has ``#timestamp [ns]``, latitude, longitude, altitude,
covariance_d1..3 (diagonal of the position covariance, m^2: east, north, up), status
(+ optional segment). Its status is ROS ``NavSatStatus`` by default (-1 no fix, 0 fix,
1 SBAS, 2 GBAS; mapped to NMEA codes in the manifest), or NMEA fix quality with
``status_convention="nmea"``.

Each session is one run: ``RunId(site, session, session)``; ``date`` is the session's
date and ``sensor`` is ``ouster`` (the one sensor of a session). The stage comes from
an optional ``campaigns.yaml`` (in the site folder, ``blt/`` or the root; nearest
wins) keyed by session name or by date; otherwise it is empty.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from vinelpr.datasets.campaigns import CAMPAIGNS_FILE
from vinelpr.datasets.gps import GpsTrack, read_gps_csv
from vinelpr.datasets.layouts.base import GpsFixes, GpsLayout, RunFolder, RunId, subfolders
from vinelpr.datasets.report import UNPARSABLE_FOLDER, LoadReport
from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text

__all__ = ["GPS_HEADER", "SENSOR", "BltLayout", "find_blt", "session_name"]

BLT = "blt"
SENSOR = "ouster"
SESSION_PATTERN = re.compile(r"^(\d{4}-\d{2}-\d{2})-\d{2}-\d{2}-\d{2}$")
SCANS = Path("robot0") / "lidar_3d" / "data"
GPS = Path("robot0") / "gps0" / "data.csv"
GPS_HEADER = (
    "#timestamp [ns]",
    "latitude",
    "longitude",
    "altitude",
    "covariance_d1",
    "covariance_d2",
    "covariance_d3",
    "status",
)
#: NMEA fix quality -> ROS NavSatStatus when writing (RTK fixed -> GBAS fix, else a fix).
NMEA_RTK_FIXED = 4
NAVSAT_FIX = 0
NAVSAT_GBAS_FIX = 2
_SITE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def session_name(start: _dt.datetime) -> str:
    """Session folder name of a recording that starts at ``start``: ``YYYY-MM-DD-hh-mm-ss``."""
    return start.strftime("%Y-%m-%d-%H-%M-%S")


def find_blt(root: Path) -> Path | None:
    """The ``blt`` folder of a BLT root: ``root/blt``, or ``root`` itself when it is named
    blt and holds a ``<site>/<session>`` folder."""
    if (root / BLT).is_dir():
        return root / BLT
    if root.name == BLT and root.is_dir():
        for site in subfolders(root):
            if any(SESSION_PATTERN.match(p.name) for p in subfolders(site)):
                return root
    return None


class BltLayout(GpsLayout):
    """``blt/<site>/<session>/robot0/{lidar_3d/data/, gps0/data.csv}``."""

    name: ClassVar[str] = "blt"
    title: ClassVar[str] = "BLT export"
    signature: ClassVar[str] = "blt/ folder"
    gps_name: ClassVar[str] = GPS.as_posix()
    run_word: ClassVar[str] = "session"
    multi_sensor: ClassVar[bool] = False
    read_options: ClassVar[tuple[str, ...]] = (*GpsLayout.read_options, "status_convention")

    def find(self, root: Path) -> Path | None:
        return find_blt(root)

    def base(self, root: str | os.PathLike[str]) -> Path:
        return find_blt(Path(root)) or Path(root) / BLT

    def parse_run(self, site: str, folder_name: str) -> RunId | None:
        if SESSION_PATTERN.match(folder_name) is None or not _SITE.match(site):
            return None
        return RunId(site, folder_name, folder_name)

    def run_folder(self, root: str | os.PathLike[str], run: RunId) -> Path:
        if not _SITE.match(run.site):
            raise DatasetError(f"invalid BLT site name {run.site!r}")
        if not SESSION_PATTERN.match(run.run):
            raise DatasetError(f"BLT session {run.run!r} is not YYYY-MM-DD-hh-mm-ss")
        return self.base(root) / run.site / run.run

    def scan_folder(self, root: str | os.PathLike[str], run: RunId, sensor: str) -> Path:
        if sensor != SENSOR:
            raise DatasetError(f"a BLT session holds {SENSOR} scans only, not {sensor!r}")
        return self.run_folder(root, run) / SCANS

    def gps_file(self, root: str | os.PathLike[str], run: RunId) -> Path:
        return self.run_folder(root, run) / GPS

    def campaign_key(self, run: RunId) -> str:
        return run.run

    def read_track(self, path: Path, *, max_speed: float | None, **options: Any) -> GpsTrack:
        """Read ``gps0/data.csv`` (``status_convention``: ``"navsat"`` (default) or ``"nmea"``)."""
        convention = options.get("status_convention", "navsat")
        return read_gps_csv(path, status_convention=convention, max_speed=max_speed)

    def scan_label(self, run: RunFolder, sensor: str) -> str:
        return run.shown

    def open_run(self, folder: str | os.PathLike[str]) -> RunFolder | None:
        path = Path(folder)
        if not (path / SCANS).is_dir():
            return None
        match = SESSION_PATTERN.match(path.name)
        return RunFolder(
            RunId(path.parent.name, path.name, path.name),
            path,
            path.name,
            {SENSOR: path / SCANS},
            path / GPS,
            date=match.group(1) if match else "",
        )

    def runs(
        self, root: str | os.PathLike[str], report: LoadReport | None = None
    ) -> list[RunFolder]:
        report = report if report is not None else LoadReport()
        blt = find_blt(Path(root))
        if blt is None:
            return []
        found = []
        for site_dir in subfolders(blt):
            for session_dir in subfolders(site_dir):
                shown = str(session_dir.relative_to(blt))
                match = SESSION_PATTERN.match(session_dir.name)
                if match is None:
                    report.skip(UNPARSABLE_FOLDER, f"{shown} (not YYYY-MM-DD-hh-mm-ss)")
                    continue
                scan_dir = session_dir / SCANS
                if not scan_dir.is_dir():
                    report.note(f"{shown}: no {SCANS.as_posix()} folder")
                    continue
                session = session_dir.name
                found.append(
                    RunFolder(
                        RunId(site_dir.name, session, session),
                        session_dir,
                        shown,
                        {SENSOR: scan_dir},
                        session_dir / GPS,
                        date=match.group(1),
                    )
                )
        return found

    def campaign_info(
        self, base: Path, runs: Sequence[RunFolder], report: LoadReport
    ) -> dict[RunId, tuple[str, str]]:
        tables = self.stage_tables(base, sorted({r.id.site for r in runs}), report)
        if not any(tables.values()):
            report.note(f"no {CAMPAIGNS_FILE} with stages: BLT stages are empty")
        info = {}
        for run in runs:
            table = tables[run.id.site] or {}
            entry = table.get(run.id.run, table.get(run.date))
            if table and entry is None:
                report.note(f"session {run.shown} is not in {CAMPAIGNS_FILE}: stage empty")
            info[run.id] = (run.date, entry[1] if entry else "")
        return info

    def write_gps(self, root: str | os.PathLike[str], run: RunId, fixes: GpsFixes) -> Path:
        """Write ``robot0/gps0/data.csv`` atomically: NMEA status 4 (RTK fixed) becomes
        NavSatStatus 2 (GBAS fix), anything else 0 (fix); the covariance defaults to 0."""
        stamps = np.asarray(fixes.timestamps)
        if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
            raise DatasetError("BLT gps timestamps must be a 1-D array of integer nanoseconds")
        n = stamps.size
        cov = np.zeros((n, 3)) if fixes.covariance is None else np.asarray(fixes.covariance, float)
        columns = [
            np.asarray(c, dtype=np.float64)
            for c in (fixes.latitude, fixes.longitude, fixes.altitude)
        ]
        if cov.shape != (n, 3) or any(c.shape != (n,) for c in columns):
            raise DatasetError("BLT gps columns must all have one value per timestamp")
        state = np.asarray(fixes.status)
        if state.shape != (n,) or not np.issubdtype(state.dtype, np.integer):
            raise DatasetError("BLT gps status must be one integer per timestamp")
        navsat = np.where(state == NMEA_RTK_FIXED, NAVSAT_GBAS_FIX, NAVSAT_FIX)
        lines = [",".join(GPS_HEADER)]
        rows = zip(
            stamps.tolist(),
            *(c.tolist() for c in columns),
            *(cov[:, k].tolist() for k in range(3)),
            navsat.tolist(),
            strict=True,
        )
        lines += [
            f"{t:d},{la:.10f},{lo:.10f},{al:.4f},{c1:.6g},{c2:.6g},{c3:.6g},{s:d}"
            for t, la, lo, al, c1, c2, c3, s in rows
        ]
        path = self.gps_file(root, run)
        atomic_write_text(path, "\n".join(lines) + "\n")
        return path
