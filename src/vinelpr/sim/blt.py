"""Writer for the BLT (Bacchus Long-Term) export layout.

Layout::

    <root>/blt/<site>/<YYYY-MM-DD-hh-mm-ss>/robot0/lidar_3d/data/<ns>.csv
    <root>/blt/<site>/<YYYY-MM-DD-hh-mm-ss>/robot0/gps0/data.csv

``gps0/data.csv`` has the columns ``#timestamp [ns]``, latitude, longitude,
altitude, covariance_d1, covariance_d2, covariance_d3 (diagonal of the position
covariance, m^2: east, north, up) and status (NMEA GGA fix quality).
"""

from __future__ import annotations

import datetime as _dt
import os
import re
from pathlib import Path

import numpy as np

from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text

__all__ = [
    "BLT",
    "GPS_HEADER",
    "blt_session_dir",
    "session_name",
    "write_blt_gps",
    "write_blt_scan",
]

BLT = "blt"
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
_SESSION = re.compile(r"^\d{4}-\d{2}-\d{2}-\d{2}-\d{2}-\d{2}$")
_SITE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def session_name(start: _dt.datetime) -> str:
    """Session folder name of a recording that starts at ``start``: ``YYYY-MM-DD-hh-mm-ss``."""
    return start.strftime("%Y-%m-%d-%H-%M-%S")


def blt_session_dir(root: str | os.PathLike[str], site: str, session: str) -> Path:
    """``<root>/blt/<site>/<session>`` after checking both names."""
    if not _SITE.match(site):
        raise DatasetError(f"invalid BLT site name {site!r}")
    if not _SESSION.match(session):
        raise DatasetError(f"BLT session {session!r} is not YYYY-MM-DD-hh-mm-ss")
    return Path(root) / BLT / site / session


def write_blt_scan(
    root: str | os.PathLike[str],
    site: str,
    session: str,
    timestamp_ns: int,
    points: np.ndarray,
    scan_format: str = "csv",
) -> Path:
    """Write one scan as ``robot0/lidar_3d/data/<ns>.csv`` (x,y,z,intensity) or, with
    ``scan_format="npz"``, as a compact ``<ns>.npz``, atomically."""
    from vinelpr.datasets.scanfiles import write_scan_as

    stamp = int(timestamp_ns)
    if stamp < 0 or stamp != timestamp_ns:
        raise DatasetError(
            f"scan timestamp must be a non-negative integer (ns), got {timestamp_ns!r}"
        )
    folder = blt_session_dir(root, site, session) / "robot0" / "lidar_3d" / "data"
    return write_scan_as(folder, stamp, points, scan_format)


def write_blt_gps(
    root: str | os.PathLike[str],
    site: str,
    session: str,
    timestamps_ns: np.ndarray,
    latitude: np.ndarray,
    longitude: np.ndarray,
    altitude: np.ndarray,
    covariance: np.ndarray,
    status: np.ndarray,
) -> Path:
    """Write ``robot0/gps0/data.csv`` atomically; ``covariance`` is (N, 3) in m^2."""
    stamps = np.asarray(timestamps_ns)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise DatasetError("BLT gps timestamps must be a 1-D array of integer nanoseconds")
    n = stamps.size
    cov = np.asarray(covariance, dtype=np.float64)
    columns = [np.asarray(c, dtype=np.float64) for c in (latitude, longitude, altitude)]
    if cov.shape != (n, 3) or any(c.shape != (n,) for c in columns):
        raise DatasetError("BLT gps columns must all have one value per timestamp")
    state = np.asarray(status)
    if state.shape != (n,) or not np.issubdtype(state.dtype, np.integer):
        raise DatasetError("BLT gps status must be one integer per timestamp")
    lines = [",".join(GPS_HEADER)]
    rows = zip(
        stamps.tolist(),
        *(c.tolist() for c in columns),
        *(cov[:, k].tolist() for k in range(3)),
        state.tolist(),
        strict=True,
    )
    lines += [
        f"{t:d},{la:.10f},{lo:.10f},{al:.4f},{c1:.6g},{c2:.6g},{c3:.6g},{s:d}"
        for t, la, lo, al, c1, c2, c3, s in rows
    ]
    path = blt_session_dir(root, site, session) / "robot0" / "gps0" / "data.csv"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
