"""``sensor_msgs/NavSatFix`` messages gathered into the columns of a gps.csv.

gps.csv stores the NMEA GGA fix quality, NavSatFix a ``NavSatStatus``. The
mapping (:data:`NAVSAT_TO_FIX_QUALITY`):

====================  =====  ===============================================
NavSatStatus          GGA    meaning in gps.csv
====================  =====  ===============================================
-1 STATUS_NO_FIX      0      invalid
0  STATUS_FIX         1      GPS (autonomous)
1  STATUS_SBAS_FIX    2      DGPS (satellite-based augmentation)
2  STATUS_GBAS_FIX    4      RTK fixed (ground-based augmentation: what RTK
                             receivers report through NavSatFix)
other                 0      invalid
====================  =====  ===============================================

NavSatFix cannot tell RTK float from RTK fixed, so quality 5 never appears.
Fixes with a non-finite latitude, longitude or altitude (NavSatFix uses NaN
for "no fix" and "no altitude") or coordinates out of range are dropped and
counted: gps.csv holds finite numbers only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: NavSatStatus.status -> NMEA GGA fix quality; other values map to 0 (invalid).
NAVSAT_TO_FIX_QUALITY: dict[int, int] = {-1: 0, 0: 1, 1: 2, 2: 4}


def navsat_fix_quality(status: Any) -> np.ndarray:
    """Map NavSatStatus values (scalar or array) to GGA fix qualities as int64."""
    status = np.asarray(status, dtype=np.int64)
    quality = np.zeros(status.shape, dtype=np.int64)
    for navsat, gga in NAVSAT_TO_FIX_QUALITY.items():
        quality[status == navsat] = gga
    return quality


@dataclass
class NavSatTrack:
    """Fixes gathered from NavSatFix messages, in the order they were added."""

    timestamps_ns: list[int] = field(default_factory=list)
    latitude: list[float] = field(default_factory=list)
    longitude: list[float] = field(default_factory=list)
    altitude: list[float] = field(default_factory=list)
    navsat_status: list[int] = field(default_factory=list)
    dropped: int = 0  # fixes with a non-finite or out-of-range value

    def add(self, msg: Any, timestamp_ns: int) -> bool:
        """Add one NavSatFix at ``timestamp_ns``; return False when it was dropped."""
        lat, lon, alt = float(msg.latitude), float(msg.longitude), float(msg.altitude)
        if not (np.isfinite([lat, lon, alt]).all() and abs(lat) <= 90 and abs(lon) <= 180):
            self.dropped += 1
            return False
        self.timestamps_ns.append(int(timestamp_ns))
        self.latitude.append(lat)
        self.longitude.append(lon)
        self.altitude.append(alt)
        self.navsat_status.append(int(msg.status.status))
        return True

    def __len__(self) -> int:
        return len(self.timestamps_ns)

    def columns(self) -> dict[str, np.ndarray]:
        """Return the gps.csv columns sorted by time (timestamp ns, lat, lon, alt, GGA status)."""
        timestamps = np.asarray(self.timestamps_ns, dtype=np.int64)
        order = np.argsort(timestamps, kind="stable")
        return {
            "timestamp": timestamps[order],
            "latitude": np.asarray(self.latitude, dtype=np.float64)[order],
            "longitude": np.asarray(self.longitude, dtype=np.float64)[order],
            "altitude": np.asarray(self.altitude, dtype=np.float64)[order],
            "status": navsat_fix_quality(np.asarray(self.navsat_status, dtype=np.int64)[order]),
        }
