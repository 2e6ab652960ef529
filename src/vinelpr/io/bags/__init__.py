"""ROS bag reading and message decoding: ROS 1 ``.bag`` and ROS 2 (sqlite3, MCAP) bags.

Read through the pure-Python ``rosbags`` library; no ROS installation needed. Writing
the decoded scans and fixes into a dataset is
:func:`vinelpr.datasets.importers.bag.import_bag`.
"""

from __future__ import annotations

from .livox import (
    LIVOX_MSGTYPES,
    LivoxScan,
    decode_livox_custom,
    decode_livox_raw,
    livox_types,
    register_livox_types,
)
from .navsat import NAVSAT_TO_FIX_QUALITY, NavSatTrack, navsat_fix_quality
from .pointcloud2 import POINTFIELD_DTYPES, decode_pointcloud2, pointcloud2_points
from .reader import open_bags, resolve_bag_paths
from .topics import (
    GPS_MSGTYPES,
    LIDAR_MSGTYPES,
    format_topics,
    list_topics,
    parse_topic_mapping,
    resolve_topic,
)

__all__ = [
    "GPS_MSGTYPES",
    "LIDAR_MSGTYPES",
    "LIVOX_MSGTYPES",
    "NAVSAT_TO_FIX_QUALITY",
    "POINTFIELD_DTYPES",
    "LivoxScan",
    "NavSatTrack",
    "decode_livox_custom",
    "decode_livox_raw",
    "decode_pointcloud2",
    "format_topics",
    "list_topics",
    "livox_types",
    "navsat_fix_quality",
    "open_bags",
    "parse_topic_mapping",
    "pointcloud2_points",
    "register_livox_types",
    "resolve_bag_paths",
    "resolve_topic",
]
