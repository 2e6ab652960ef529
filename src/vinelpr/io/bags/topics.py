"""Topics of a bag: listing, the supported message types, and ``sensor=topic`` mappings."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from vinelpr.errors import BagImportError

from .livox import LIVOX_MSGTYPES
from .reader import BagPaths, open_bags

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
#: Message types a LiDAR topic may carry.
LIDAR_MSGTYPES: tuple[str, ...] = (POINTCLOUD2, *LIVOX_MSGTYPES)
#: Message types a GPS topic may carry.
GPS_MSGTYPES: tuple[str, ...] = (NAVSATFIX,)

MIXED_TYPES = "<mixed types>"


def list_topics(bag_paths: BagPaths) -> list[tuple[str, str, int]]:
    """Return ``(topic, message type, message count)`` for every topic, sorted by topic."""
    with open_bags(bag_paths) as reader:
        return topic_table(reader.topics)


def topic_table(topics: Mapping[str, Any]) -> list[tuple[str, str, int]]:
    """Turn AnyReader's ``topics`` mapping into sorted ``(topic, type, count)`` rows."""
    return sorted(
        (name, info.msgtype or MIXED_TYPES, int(info.msgcount)) for name, info in topics.items()
    )


def format_topics(rows: Iterable[tuple[str, str, int]]) -> str:
    """Format ``(topic, type, count)`` rows as an aligned text table."""
    rows = list(rows)
    if not rows:
        return "  (no topics)"
    width_topic = max(len(row[0]) for row in rows)
    width_type = max(len(row[1]) for row in rows)
    return "\n".join(
        f"  {topic:<{width_topic}}  {msgtype:<{width_type}}  {count:>8d} msgs"
        for topic, msgtype, count in rows
    )


def resolve_topic(name: str, topics: Mapping[str, Any], expected: tuple[str, ...]) -> str:
    """Find topic ``name`` (with or without its leading slash) and check its message type.

    Raises :class:`~vinelpr.errors.BagImportError` listing the bag's topics when
    it is absent, and naming the type when it is not one of ``expected``.
    """
    candidates = [name, "/" + name.lstrip("/"), name.lstrip("/")]
    found = next((topic for topic in candidates if topic in topics), None)
    if found is None:
        raise BagImportError(
            f"topic {name!r} is not in the bag; available topics:\n"
            + format_topics(topic_table(topics))
        )
    msgtype = topics[found].msgtype
    if msgtype not in expected:
        raise BagImportError(
            f"topic {found!r} carries {msgtype or MIXED_TYPES}, expected one of: "
            + ", ".join(expected)
        )
    return found


def parse_topic_mapping(items: Iterable[str]) -> dict[str, str]:
    """Parse ``["velodyne=/points", "livox=/livox/lidar"]`` into ``{sensor: topic}``.

    Raises :class:`~vinelpr.errors.BagImportError` for an item without ``=``,
    an empty sensor or topic, or a sensor or topic given twice.
    """
    mapping: dict[str, str] = {}
    for item in items:
        sensor, sep, topic = str(item).partition("=")
        sensor, topic = sensor.strip(), topic.strip()
        if not sep or not sensor or not topic:
            raise BagImportError(
                f"bad sensor mapping {item!r}: expected SENSOR=TOPIC, "
                "e.g. velodyne=/velodyne_points"
            )
        if sensor in mapping:
            raise BagImportError(f"sensor {sensor!r} is mapped twice ({mapping[sensor]}, {topic})")
        if topic in mapping.values():
            raise BagImportError(f"topic {topic!r} is mapped to two sensors")
        mapping[sensor] = topic
    return mapping
