"""Livox ``CustomMsg`` point clouds (``livox_ros_driver`` and ``livox_ros_driver2``).

Livox drivers can publish their own message instead of PointCloud2::

    CustomMsg:   std_msgs/Header header, uint64 timebase, uint32 point_num,
                 uint8 lidar_id, uint8[3] rsvd, CustomPoint[] points
    CustomPoint: uint32 offset_time, float32 x, y, z, uint8 reflectivity, tag, line

Deserialising the point list object by object costs tens of milliseconds per
scan, so :func:`decode_livox_raw` reads the serialised bytes directly (ROS 1
or CDR) with a strided numpy view; :func:`decode_livox_custom` handles an
already deserialised message object.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from vinelpr.errors import CloudFormatError

#: Packages whose ``CustomMsg`` is read as a Livox scan.
LIVOX_PACKAGES: tuple[str, ...] = ("livox_ros_driver2", "livox_ros_driver")
#: Message type names of the Livox scans, as rosbags spells them.
LIVOX_MSGTYPES: tuple[str, ...] = tuple(f"{pkg}/msg/CustomMsg" for pkg in LIVOX_PACKAGES)

CUSTOM_MSG_DEFINITION = """\
std_msgs/Header header
uint64 timebase
uint32 point_num
uint8 lidar_id
uint8[3] rsvd
CustomPoint[] points
"""

CUSTOM_POINT_DEFINITION = """\
uint32 offset_time
float32 x
float32 y
float32 z
uint8 reflectivity
uint8 tag
uint8 line
"""

_POINT_FIELDS = ["offset_time", "x", "y", "z", "reflectivity", "tag", "line"]
_POINT_OFFSETS = [0, 4, 8, 12, 16, 17, 18]
_POINT_SIZE = 19  # packed size of one CustomPoint
_CDR_POINT_STRIDE = 20  # CDR aligns each element's leading uint32 to 4 bytes


@dataclass(frozen=True)
class LivoxScan:
    """A decoded Livox scan: finite points, how many were dropped, and its times."""

    points: np.ndarray  # (N, 4) float32 x, y, z, reflectivity
    dropped: int  # points with a non-finite coordinate
    stamp_ns: int  # header stamp (0 when the driver left it unset)
    timebase_ns: int  # time of the first point


def livox_types() -> dict[str, Any]:
    """Return the rosbags type definitions of both Livox packages, ready to register."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for pkg in LIVOX_PACKAGES:
        types.update(get_types_from_msg(CUSTOM_POINT_DEFINITION, f"{pkg}/msg/CustomPoint"))
        types.update(get_types_from_msg(CUSTOM_MSG_DEFINITION, f"{pkg}/msg/CustomMsg"))
    return types


def register_livox_types(typestore: Any) -> None:
    """Register the Livox ``CustomMsg``/``CustomPoint`` types with a rosbags typestore."""
    typestore.register(livox_types())


def decode_livox_custom(msg: Any) -> np.ndarray:
    """Return a deserialised Livox CustomMsg as float32 (N, 4) x, y, z, reflectivity.

    Points with a non-finite coordinate are dropped. For bag import prefer
    :func:`decode_livox_raw`, which skips the per-point message objects.
    """
    values = np.array(
        [(p.x, p.y, p.z, p.reflectivity) for p in msg.points], dtype=np.float32
    ).reshape(-1, 4)
    return values[np.isfinite(values).all(axis=1)]


def decode_livox_raw(rawdata: bytes | memoryview, *, cdr: bool) -> LivoxScan:
    """Decode a serialised Livox CustomMsg (ROS 1 when ``cdr`` is False, else ROS 2 CDR).

    Raises :class:`~vinelpr.errors.CloudFormatError` when the bytes do not
    hold a complete CustomMsg.
    """
    buffer = memoryview(rawdata).cast("B")
    try:
        if cdr:
            order, start, stamp_ns, timebase, count = _parse_cdr_prefix(buffer)
            stride = _CDR_POINT_STRIDE
        else:
            order, start, stamp_ns, timebase, count = _parse_ros1_prefix(buffer)
            stride = _POINT_SIZE
    except struct.error as err:
        raise CloudFormatError(f"Livox CustomMsg truncated before its points: {err}") from None

    extent = 0 if count == 0 else (count - 1) * stride + _POINT_SIZE
    remaining = len(buffer) - start
    # ROS 1 packs the points back to back; CDR may pad the message end to 4 bytes.
    slack = 3 + stride - _POINT_SIZE if cdr else 0
    if remaining < extent or remaining > extent + slack:
        raise CloudFormatError(
            f"Livox CustomMsg declares {count} points ({extent} bytes) but "
            f"{remaining} bytes follow its header"
        )
    if count == 0:
        return LivoxScan(np.zeros((0, 4), dtype=np.float32), 0, stamp_ns, timebase)
    formats = [order + code for code in ("u4", "f4", "f4", "f4", "u1", "u1", "u1")]
    point_dtype = np.dtype(
        {
            "names": _POINT_FIELDS,
            "formats": formats,
            "offsets": _POINT_OFFSETS,
            "itemsize": _POINT_SIZE,
        }
    )
    raw_points = np.ndarray(
        shape=(count,), dtype=point_dtype, buffer=buffer, offset=start, strides=(stride,)
    )
    points = np.empty((count, 4), dtype=np.float32)
    for column, name in enumerate(("x", "y", "z", "reflectivity")):
        points[:, column] = raw_points[name]
    finite = np.isfinite(points[:, :3]).all(axis=1)
    dropped = int(count - np.count_nonzero(finite))
    if dropped:
        points = points[finite]
    return LivoxScan(points, dropped, stamp_ns, timebase)


def _parse_ros1_prefix(buffer: memoryview) -> tuple[str, int, int, int, int]:
    """Parse a ROS 1 CustomMsg up to its points: (byte order, offset, stamp, timebase, count)."""
    _seq, sec, nsec, name_len = struct.unpack_from("<IIII", buffer, 0)
    pos = 16 + name_len
    timebase, _point_num, _lidar_id = struct.unpack_from("<QIB", buffer, pos)
    pos += 8 + 4 + 1 + 3
    (count,) = struct.unpack_from("<I", buffer, pos)
    return "<", pos + 4, sec * 1_000_000_000 + nsec, timebase, count


def _parse_cdr_prefix(buffer: memoryview) -> tuple[str, int, int, int, int]:
    """Parse a CDR CustomMsg up to its points: (byte order, offset, stamp, timebase, count)."""
    if len(buffer) < 4 or buffer[0] != 0 or buffer[1] not in (0, 1):
        head = bytes(buffer[:4]).hex()
        raise CloudFormatError(f"Livox CustomMsg is not plain CDR (encapsulation {head})")
    order = "<" if buffer[1] == 1 else ">"
    body = buffer[4:]
    sec, nsec, name_len = struct.unpack_from(order + "iII", body, 0)
    pos = _align(12 + name_len, 8)
    timebase, _point_num, _lidar_id = struct.unpack_from(order + "QIB", body, pos)
    pos = _align(pos + 8 + 4 + 1 + 3, 4)
    (count,) = struct.unpack_from(order + "I", body, pos)
    return order, 4 + pos + 4, sec * 1_000_000_000 + nsec, timebase, count


def _align(pos: int, alignment: int) -> int:
    """Round ``pos`` up to a multiple of ``alignment``."""
    return (pos + alignment - 1) // alignment * alignment
