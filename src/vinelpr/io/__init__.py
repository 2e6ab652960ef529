"""Point-cloud files (read and write by extension) and GPS <-> UTM conversion."""

from __future__ import annotations

from vinelpr.io.clouds import (
    NonFinitePointsWarning,
    ReadReport,
    read_cloud,
    read_cloud_with_report,
    write_cloud,
)
from vinelpr.io.gps import latlon_to_utm, parse_utm_zone, utm_to_latlon, utm_zone, utm_zones

__all__ = [
    "NonFinitePointsWarning",
    "ReadReport",
    "latlon_to_utm",
    "parse_utm_zone",
    "read_cloud",
    "read_cloud_with_report",
    "utm_to_latlon",
    "utm_zone",
    "utm_zones",
    "write_cloud",
]
