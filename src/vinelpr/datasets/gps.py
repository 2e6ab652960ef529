"""GPS tracks: reading ``gps.csv`` / BLT ``data.csv``, UTM conversion, scan association.

Reading is forgiving about the header (case, spaces, a leading ``#``, units in
brackets such as ``#timestamp [ns]``, common aliases like ``lat``/``lon``) and
strict about values (a non-numeric field raises GpsError naming file and line).

Association (:func:`associate`): each scan gets the position of the GPS fixes
around its timestamp. When fixes exist on both sides of the scan and both are at
most ``max_gap`` seconds away, the position is linearly interpolated between them;
otherwise the nearest fix is used if it is within ``max_gap``; otherwise the scan
has no position (readers skip and count it). The default gap,
:data:`DEFAULT_MAX_GAP_S` = 0.5 s, accepts 1 Hz receivers (every scan is at most
0.5 s from a fix and is interpolated) and bounds the error of a nearest-fix
fallback to about 0.5 m at the robot's 1 m/s, well inside the 5 m positive radius.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.config import DEFAULT_GPS_MAX_GAP_S, DEFAULT_GPS_MAX_SPEED
from vinelpr.errors import GpsError
from vinelpr.io import latlon_to_utm, utm_zones
from vinelpr.utils import read_text_file

#: Default maximum time between a scan and the GPS fix(es) used for its position.
DEFAULT_MAX_GAP_S = DEFAULT_GPS_MAX_GAP_S

#: Status value recorded when a GPS file has no status column (every fix counts as valid).
STATUS_UNKNOWN_VALID = 1

#: Default fastest plausible motion between two fixes (m/s; ``data.gps_max_speed``).
DEFAULT_MAX_SPEED = DEFAULT_GPS_MAX_SPEED
#: Jumps up to this many metres beyond ``max_speed * dt`` are GPS noise, not errors.
JUMP_SLACK_M = 1.0
EARTH_RADIUS_M = 6_371_008.8

_ALIASES = {
    "timestamp": ("timestamp", "time", "stamp", "t", "timestamp_ns", "time_ns", "stamp_ns"),
    "latitude": ("latitude", "lat"),
    "longitude": ("longitude", "lon", "lng", "long"),
    "altitude": ("altitude", "alt", "height"),
    "status": ("status", "fix", "fix_quality", "quality", "gps_status"),
}
_NAVSAT_TO_NMEA = {-1: 0, 0: 1, 1: 2, 2: 2}


@dataclass(frozen=True)
class GpsTrack:
    """Valid GPS fixes of one run, sorted by time (duplicated timestamps removed).

    ``status`` holds NMEA GGA fix qualities (1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float).
    ``num_invalid`` counts the rows dropped as invalid (status 0 or non-finite).
    """

    path: str
    timestamps: np.ndarray  # int64 ns
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray
    status: np.ndarray  # int64
    num_invalid: int = 0

    def __len__(self) -> int:
        return len(self.timestamps)


def normalise_header(name: str) -> str:
    """``' #Timestamp [ns] '`` -> ``'timestamp'``; ``'Fix Quality'`` -> ``'fix_quality'``."""
    text = re.sub(r"[\[(].*?[\])]", "", name.strip().lstrip("#")).strip().lower()
    return re.sub(r"\s+", "_", text)


def _parse_float(values: Sequence[str], path: Path, column: str) -> np.ndarray:
    cleaned = [v if v else "nan" for v in values]
    try:
        return np.asarray(cleaned, dtype=np.float64)
    except ValueError:
        for line, value in enumerate(cleaned, start=2):
            try:
                float(value)
            except ValueError:
                raise GpsError(f"{path}, line {line}: {column} {value!r} is not a number") from None
        raise


def _parse_timestamps(values: Sequence[str], path: Path) -> np.ndarray:
    """Integer nanoseconds; decimal values below 1e11 are read as seconds."""
    try:
        return np.asarray(values, dtype=np.int64)
    except (ValueError, OverflowError):
        pass
    seconds_or_ns = _parse_float(values, path, "timestamp")
    if not np.all(np.isfinite(seconds_or_ns)):
        raise GpsError(f"{path}: timestamp column has empty or non-finite values")
    scale = 1e9 if np.nanmax(np.abs(seconds_or_ns), initial=0.0) < 1e11 else 1.0
    return np.round(seconds_or_ns * scale).astype(np.int64)


def _distances_m(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Great-circle distance (haversine, metres) between consecutive positions."""
    phi, lam = np.radians(lat), np.radians(lon)
    dphi, dlam = np.diff(phi), np.diff(lam)
    h = np.sin(dphi / 2) ** 2 + np.cos(phi[:-1]) * np.cos(phi[1:]) * np.sin(dlam / 2) ** 2
    return 2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def _check_jumps(
    path: Path,
    stamps: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    lines: np.ndarray,
    speed: float,
) -> None:
    """Refuse consecutive fixes further apart than ``speed`` allows (plus GPS noise);
    a repeated timestamp with another position is such a jump."""
    if len(stamps) < 2:
        return
    dt = np.diff(stamps).astype(np.float64) / 1e9
    dist = _distances_m(lat, lon)
    bad = dist > speed * dt + JUMP_SLACK_M
    if not bad.any():
        return
    k = int(np.flatnonzero(bad)[0])
    what = "at the same timestamp" if dt[k] == 0 else f"in {dt[k]:.3f} s"
    more = f" ({int(bad.sum())} such jumps)" if bad.sum() > 1 else ""
    raise GpsError(
        f"GPS file {path}, lines {lines[k]} and {lines[k + 1]}: the position jumps "
        f"{dist[k]:.1f} m {what}, faster than {speed:g} m/s{more}; remove the wrong fix(es) "
        "or raise data.gps_max_speed"
    )


def read_gps_csv(
    path: str | os.PathLike[str],
    status_convention: str = "nmea",
    max_speed: float | None = DEFAULT_MAX_SPEED,
) -> GpsTrack:
    """Read a GPS CSV (timestamp, latitude, longitude[, altitude][, status][, ...]).

    ``status_convention``: ``"nmea"`` (GGA fix quality; 0 is invalid) or ``"navsat"``
    (ROS ``NavSatStatus``: -1 no fix, 0 fix, 1 SBAS, 2 GBAS), which is mapped to NMEA
    codes (-1 -> 0, 0 -> 1, 1 and 2 -> 2). Rows with an invalid status or non-finite
    latitude/longitude are dropped and counted. A missing status column makes every
    fix valid (status :data:`STATUS_UNKNOWN_VALID`). Valid fixes further apart than
    ``max_speed`` (m/s, plus :data:`JUMP_SLACK_M` of noise) allows, including a repeated
    timestamp with another position, are refused naming their lines (``None``: no
    check); repeated timestamps at the same position are kept once. Raises GpsError for
    a missing or malformed file; an empty file (or a header only) gives an empty track.
    """
    if status_convention not in ("nmea", "navsat"):
        raise GpsError(f"unknown GPS status convention {status_convention!r}")
    path = Path(path)
    text = read_text_file(path, "GPS file", GpsError, encoding="utf-8-sig")
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        empty_i, empty_f = np.zeros(0, dtype=np.int64), np.zeros(0)
        return GpsTrack(str(path), empty_i, empty_f, empty_f, empty_f, empty_i)
    header = [normalise_header(name) for name in lines[0].split(",")]
    index: dict[str, int] = {}
    for key, aliases in _ALIASES.items():
        for alias in aliases:
            if alias in header:
                index[key] = header.index(alias)
                break
    missing = [key for key in ("timestamp", "latitude", "longitude") if key not in index]
    if missing:
        raise GpsError(f"GPS file {path}: no column for {missing} in header {lines[0]!r}")
    rows = [[field.strip() for field in line.split(",")] for line in lines[1:]]
    for number, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise GpsError(
                f"GPS file {path}, line {number}: {len(row)} fields, expected {len(header)}"
            )
    columns = list(zip(*rows, strict=True)) if rows else [()] * len(header)

    stamps = _parse_timestamps(columns[index["timestamp"]], path)
    lat = _parse_float(columns[index["latitude"]], path, "latitude")
    lon = _parse_float(columns[index["longitude"]], path, "longitude")
    alt = (
        _parse_float(columns[index["altitude"]], path, "altitude")
        if "altitude" in index
        else np.zeros(len(stamps))
    )
    if "status" in index:
        raw = _parse_float(columns[index["status"]], path, "status")
        if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            raise GpsError(f"GPS file {path}: status column must hold integers")
        status = raw.astype(np.int64)
        if status_convention == "navsat":
            unknown = sorted(set(np.unique(status).tolist()) - set(_NAVSAT_TO_NMEA))
            if unknown:
                raise GpsError(f"GPS file {path}: NavSatStatus values {unknown} not in -1..2")
            lookup = np.array([_NAVSAT_TO_NMEA[s] for s in (-1, 0, 1, 2)], dtype=np.int64)
            status = lookup[status + 1]
    else:
        status = np.full(len(stamps), STATUS_UNKNOWN_VALID, dtype=np.int64)

    finite = np.isfinite(lat) & np.isfinite(lon)
    bad_range = finite & ((np.abs(lat) > 90.0) | (np.abs(lon) > 180.0))
    if np.any(bad_range):
        line = int(np.flatnonzero(bad_range)[0]) + 2
        raise GpsError(
            f"GPS file {path}, line {line}: latitude/longitude out of range "
            f"({lat[line - 2]}, {lon[line - 2]})"
        )
    valid = finite & (status > 0)
    order = np.argsort(stamps[valid], kind="stable")
    sorted_rows = np.flatnonzero(valid)[order]
    if max_speed is not None:
        _check_jumps(
            path, stamps[sorted_rows], lat[sorted_rows], lon[sorted_rows], sorted_rows + 2,
            max_speed,
        )  # fmt: skip
    kept_stamps = stamps[sorted_rows]
    unique = np.ones(len(kept_stamps), dtype=bool)
    unique[1:] = kept_stamps[1:] != kept_stamps[:-1]
    take = sorted_rows[unique]
    return GpsTrack(
        path=str(path),
        timestamps=stamps[take],
        latitude=lat[take],
        longitude=lon[take],
        altitude=alt[take],
        status=status[take],
        num_invalid=int(np.count_nonzero(~valid)),
    )


def run_zone(track: GpsTrack) -> str:
    """The UTM zone most of a run's own fixes lie in (``""`` without fixes)."""
    if len(track) == 0:
        return ""
    zones, counts = np.unique(utm_zones(track.latitude, track.longitude), return_counts=True)
    return str(zones[int(np.argmax(counts))])


def tracks_to_utm(
    tracks: Sequence[GpsTrack],
    zone: str | None = None,
    *,
    labels: Sequence[str] | None = None,
    sites: Sequence[str] | None = None,
    allow_mixed_zones: bool = False,
) -> tuple[list[np.ndarray], list[str]]:
    """Convert every track (one run each) to UTM; returns (M_i, 2) easting/northing arrays
    and the zone of each track.

    With ``zone=None`` each run's zone is the one most of its own fixes lie in, so one bad
    run cannot move the others. The runs of one site (``sites``, else all) must share a
    zone: a run in another zone is refused by name (``labels``) unless
    ``allow_mixed_zones``. An explicit ``zone`` puts every run in it. Eastings and
    northings outside the UTM grid are refused.
    """
    names = list(labels) if labels is not None else [f"track {i}" for i in range(len(tracks))]
    groups = list(sites) if sites is not None else [""] * len(tracks)
    zones = [zone or run_zone(track) for track in tracks]
    if zone is None and not allow_mixed_zones:
        _refuse_mixed_zones(names, groups, zones, [len(track) for track in tracks])
    positions = []
    for i, (track, name) in enumerate(zip(tracks, names, strict=True)):
        if len(track) == 0:
            positions.append(np.zeros((0, 2)))
            continue
        try:
            easting, northing, zones[i] = latlon_to_utm(
                track.latitude, track.longitude, zone=zones[i]
            )
        except GpsError as exc:
            raise GpsError(f"{name} ({track.path}): {exc}") from None
        positions.append(
            np.column_stack(
                (np.asarray(easting, dtype=np.float64), np.asarray(northing, dtype=np.float64))
            )
        )
    return positions, zones


def _refuse_mixed_zones(
    names: Sequence[str], sites: Sequence[str], zones: Sequence[str], sizes: Sequence[int]
) -> None:
    """Every run of a site in the site's main zone (the zone of most runs, then most fixes)."""
    for site in dict.fromkeys(sites):
        members = [i for i, s in enumerate(sites) if s == site and zones[i]]
        votes: dict[str, tuple[int, int]] = {}
        for i in members:
            runs, fixes = votes.get(zones[i], (0, 0))
            votes[zones[i]] = (runs + 1, fixes + sizes[i])
        if len(votes) < 2:
            continue
        main = max(votes, key=lambda z: votes[z])
        odd = [f"{names[i]} ({zones[i]})" for i in members if zones[i] != main]
        where = f"site {site!r}" if site else "the dataset"
        raise GpsError(
            f"UTM zones differ within {where}: {', '.join(odd)} against {main} for the other "
            "runs (swapped latitude/longitude in its GPS file?); fix the file, force one zone "
            "with data.zone, or allow it with data.allow_mixed_zones=true"
        )


@dataclass(frozen=True)
class Association:
    """Positions of scans from GPS fixes; ``valid`` is False where no fix was close enough."""

    xy: np.ndarray  # (N, 2) float64, NaN where invalid
    status: np.ndarray  # (N,) int64, status of the nearest fix (0 where invalid)
    valid: np.ndarray  # (N,) bool


def associate(
    scan_times: np.ndarray,
    fix_times: np.ndarray,
    fix_xy: np.ndarray,
    fix_status: np.ndarray,
    max_gap: float = DEFAULT_MAX_GAP_S,
) -> Association:
    """Position every scan from the fixes around it (see the module docstring).

    ``scan_times`` and ``fix_times`` are int64 nanoseconds, ``fix_times`` sorted and
    strictly increasing; ``max_gap`` is in seconds.
    """
    scans = np.asarray(scan_times, dtype=np.int64)
    fixes = np.asarray(fix_times, dtype=np.int64)
    fix_xy = np.asarray(fix_xy, dtype=np.float64).reshape(-1, 2)
    fix_status = np.asarray(fix_status, dtype=np.int64)
    n = len(scans)
    if len(fixes) == 0:
        return Association(np.full((n, 2), np.nan), np.zeros(n, dtype=np.int64), np.zeros(n, bool))
    if np.any(np.diff(fixes) <= 0):
        raise GpsError("GPS fix timestamps must be strictly increasing")
    gap = np.int64(round(max_gap * 1e9))
    right = np.searchsorted(fixes, scans, side="left")  # first fix at or after the scan
    left = right - 1
    has_left = left >= 0
    has_right = right < len(fixes)
    left_c = np.clip(left, 0, len(fixes) - 1)
    right_c = np.clip(right, 0, len(fixes) - 1)
    big = np.iinfo(np.int64).max
    d_left = np.where(has_left, scans - fixes[left_c], big)
    d_right = np.where(has_right, fixes[right_c] - scans, big)
    ok_left = d_left <= gap
    ok_right = d_right <= gap
    both = ok_left & ok_right
    nearest = np.where(d_right <= d_left, right_c, left_c)
    valid = ok_left | ok_right

    xy = fix_xy[nearest].copy()
    if np.any(both):
        span = (d_left[both] + d_right[both]).astype(np.float64)
        weight = np.where(span > 0, d_left[both] / np.where(span > 0, span, 1.0), 0.0)[:, None]
        xy[both] = (1.0 - weight) * fix_xy[left_c[both]] + weight * fix_xy[right_c[both]]
    xy[~valid] = np.nan
    status = np.where(valid, fix_status[nearest], 0)
    return Association(xy=xy, status=status.astype(np.int64), valid=valid)


def time_mismatch_note(label: str, scan_times: np.ndarray, fix_times: np.ndarray) -> str | None:
    """A note when no scan time falls inside the GPS time range (e.g. a unit mix-up)."""
    if len(scan_times) == 0 or len(fix_times) == 0:
        return None
    if scan_times.max() >= fix_times.min() and scan_times.min() <= fix_times.max():
        return None
    return (
        f"{label}: scan times {int(scan_times.min())}..{int(scan_times.max())} lie outside the "
        f"GPS times {int(fix_times.min())}..{int(fix_times.max())} (both must be nanoseconds)"
    )
