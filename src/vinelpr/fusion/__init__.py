"""Heterogeneous early fusion of LiDAR scans and scan pairing in time."""

from vinelpr.fusion.early import (
    FusedCloud,
    FusionError,
    RangeBand,
    early_fusion,
    fuse_livox_velodyne,
    fuse_pair,
    point_range,
)
from vinelpr.fusion.pairing import ScanPairing, pair_by_timestamp

__all__ = [
    "FusedCloud",
    "FusionError",
    "RangeBand",
    "ScanPairing",
    "early_fusion",
    "fuse_livox_velodyne",
    "fuse_pair",
    "pair_by_timestamp",
    "point_range",
]
