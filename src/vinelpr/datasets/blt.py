"""The BLT (Bacchus Long-Term) export layout reader.

Layout::

    <root>/blt/<site>/<YYYY-MM-DD-hh-mm-ss>/robot0/lidar_3d/data/<ns>.csv
    <root>/blt/<site>/<YYYY-MM-DD-hh-mm-ss>/robot0/gps0/data.csv

``gps0/data.csv`` has ``#timestamp [ns]``, latitude, longitude, altitude,
covariance_d1..3, status (+ optional segment). Its status is ROS ``NavSatStatus``
by default (-1 no fix, 0 fix, 1 SBAS, 2 GBAS; mapped to NMEA codes in the
manifest), or NMEA fix quality with ``status_convention="nmea"``.

Each session is one run: ``campaign`` and ``run`` are the session name, ``date``
its date, ``sensor`` is ``ouster``. The stage comes from an optional
``campaigns.yaml`` (in the site folder, ``blt/`` or the root; nearest wins) keyed
by session name or by date; otherwise it is empty.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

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
from vinelpr.datasets.report import (
    INVALID_GPS_FIX,
    RUN_WITHOUT_GPS,
    SCAN_WITHOUT_GPS,
    UNPARSABLE_FOLDER,
    LoadReport,
)
from vinelpr.datasets.scanfiles import list_timestamped_scans
from vinelpr.errors import DatasetError

LAYOUT = "blt"
BLT = "blt"
SENSOR = "ouster"
SESSION_PATTERN = re.compile(r"^(\d{4}-\d{2}-\d{2})-\d{2}-\d{2}-\d{2}$")
_SCANS = Path("robot0") / "lidar_3d" / "data"
_GPS = Path("robot0") / "gps0" / "data.csv"


def find_blt(root: Path) -> Path | None:
    """The ``blt`` folder of a BLT root (``root/blt``, or ``root`` itself if named blt)."""
    if (root / BLT).is_dir():
        return root / BLT
    if root.name == BLT and root.is_dir():
        return root
    return None


def _subfolders(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def read_blt(
    root: str | os.PathLike[str],
    *,
    max_gap: float = DEFAULT_MAX_GAP_S,
    zone: str | None = None,
    status_convention: str = "navsat",
    allow_mixed_zones: bool = False,
    max_speed: float | None = DEFAULT_MAX_SPEED,
) -> tuple[Manifest, LoadReport]:
    """Read a BLT export into a Manifest; see the module docstring for the mapping.

    Sessions with unparsable names or without GPS and scans without a fix within
    ``max_gap`` seconds are skipped and counted in the LoadReport. Zones are chosen
    per session, as in :func:`~vinelpr.datasets.tempo_vine.read_tempo_vine`. Raises
    DatasetError when no scan is left.
    """
    root = Path(root).absolute()
    report = LoadReport(root=str(root), layout=LAYOUT)
    blt = find_blt(root)
    if blt is None:
        raise DatasetError(f"{root} is not a BLT export: no blt/ folder")

    sessions: list[tuple[str, str, str, np.ndarray, list[str], GpsTrack]] = []
    for site_dir in _subfolders(blt):
        for session_dir in _subfolders(site_dir):
            shown = str(session_dir.relative_to(blt))
            match = SESSION_PATTERN.match(session_dir.name)
            if match is None:
                report.skip(UNPARSABLE_FOLDER, f"{shown} (not YYYY-MM-DD-hh-mm-ss)")
                continue
            scan_dir = session_dir / _SCANS
            if not scan_dir.is_dir():
                report.note(f"{shown}: no {_SCANS.as_posix()} folder")
                continue
            stamps, paths = list_timestamped_scans(scan_dir, report, root)
            if not len(stamps):
                report.note(f"{shown}: no scans")
                continue
            gps_file = session_dir / _GPS
            if not gps_file.is_file():
                report.skip(RUN_WITHOUT_GPS, f"{shown} (no {_GPS.as_posix()}; {len(stamps)} scans)")
                continue
            track = read_gps_csv(gps_file, status_convention=status_convention, max_speed=max_speed)
            report.skip(INVALID_GPS_FIX, str(gps_file.relative_to(root)), track.num_invalid)
            if len(track) == 0:
                report.skip(RUN_WITHOUT_GPS, f"{shown} (no valid fix; {len(stamps)} scans)")
                continue
            sessions.append((site_dir.name, session_dir.name, match.group(1), stamps, paths, track))

    if not sessions:
        raise DatasetError(f"no usable scans in BLT export {root}:\n{report}")
    positions, zones = tracks_to_utm(
        [s[5] for s in sessions],
        zone=zone,
        labels=[f"session {s[0]}/{s[1]}" for s in sessions],
        sites=[s[0] for s in sessions],
        allow_mixed_zones=allow_mixed_zones,
    )

    stage_tables: dict[str, dict[str, str]] = {}
    for site in sorted({s[0] for s in sessions}):
        found = find_campaigns_yaml([blt / site, blt, blt.parent])
        table: dict[str, str] = {}
        if found is not None:
            for key, entry in read_campaigns_yaml(found).items():
                if entry.stage and entry.stage not in STAGES:
                    report.note(f"{found}: entry {key!r} has unknown stage {entry.stage!r}")
                table[key] = entry.stage
        stage_tables[site] = table
    if not any(stage_tables.values()):
        report.note(f"no {CAMPAIGNS_FILE} with stages: BLT stages are empty")

    parts = []
    for (site, session, date, stamps, paths, track), fix_xy, zone_out in zip(
        sessions, positions, zones, strict=True
    ):
        table = stage_tables[site]
        stage = table.get(session, table.get(date, ""))
        if table and session not in table and date not in table:
            report.note(f"session {site}/{session} is not in {CAMPAIGNS_FILE}: stage empty")
        found = associate(stamps, track.timestamps, fix_xy, track.status, max_gap)
        report.skip(SCAN_WITHOUT_GPS, f"{site}/{session}", int(np.count_nonzero(~found.valid)))
        mismatch = time_mismatch_note(f"{site}/{session}", stamps, track.timestamps)
        if mismatch:
            report.note(mismatch)
        keep = np.flatnonzero(found.valid)
        parts.append(
            Manifest(
                dataset=LAYOUT,
                site=site,
                campaign=session,
                date=date,
                stage=stage,
                run=session,
                sensor=SENSOR,
                timestamp=stamps[keep],
                path=np.asarray(paths, dtype=np.str_)[keep],
                easting=found.xy[keep, 0],
                northing=found.xy[keep, 1],
                zone=zone_out,
                gps_status=found.status[keep],
            )
        )
    manifest = Manifest.concat(parts)
    if len(manifest) == 0:
        raise DatasetError(f"no scan of {root} has a GPS fix within {max_gap} s:\n{report}")
    return manifest, report
