"""Decode ``sensor_msgs/PointCloud2`` messages into (N, 4) x, y, z, intensity arrays.

The decoder works on any object with the PointCloud2 attributes (``height``,
``width``, ``fields``, ``is_bigendian``, ``point_step``, ``row_step``, ``data``),
so it serves messages deserialised by ``rosbags`` as well as hand-built ones.
It reads the fields by name through a strided numpy view of the buffer: no
per-point Python loop, arbitrary field order and padding, rows padded up to
``row_step``, organised (``height > 1``) clouds and either byte order.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vinelpr.errors import CloudFormatError

#: ``sensor_msgs/PointField`` datatype codes and their numpy type characters.
POINTFIELD_DTYPES: dict[int, str] = {
    1: "i1",  # INT8
    2: "u1",  # UINT8
    3: "i2",  # INT16
    4: "u2",  # UINT16
    5: "i4",  # INT32
    6: "u4",  # UINT32
    7: "f4",  # FLOAT32
    8: "f8",  # FLOAT64
}

#: Fields read as intensity, first present wins; a cloud with none gets intensity 0.
INTENSITY_FIELDS: tuple[str, ...] = ("intensity", "reflectivity")


def decode_pointcloud2(msg: Any) -> np.ndarray:
    """Return the finite points of a PointCloud2 message as float32 (N, 4) x, y, z, intensity.

    Points with a non-finite coordinate or intensity (the NaN placeholders of
    ``is_dense=False`` clouds, or float64 values beyond the float32 range) are
    dropped; :func:`pointcloud2_points` also
    returns how many.
    """
    points, _ = pointcloud2_points(msg)
    return points


def pointcloud2_points(msg: Any) -> tuple[np.ndarray, int]:
    """Decode a PointCloud2 message; return ``(points (N, 4) float32, dropped)``.

    ``dropped`` counts the points removed because a value was NaN or infinite.
    Raises :class:`~vinelpr.errors.CloudFormatError` when the message lacks
    x/y/z, declares an unknown datatype or a field outside ``point_step``, or
    its buffer is shorter than ``height``, ``row_step`` and ``point_step`` imply.
    """
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    fields = _fields_by_name(msg.fields)
    if "x" not in fields or "y" not in fields or "z" not in fields:
        raise CloudFormatError(
            f"PointCloud2 lacks x/y/z fields (has: {', '.join(fields) or 'none'})"
        )
    if height == 0 or width == 0:
        return np.zeros((0, 4), dtype=np.float32), 0
    if point_step <= 0:
        raise CloudFormatError(f"PointCloud2 point_step must be positive, got {point_step}")
    if height > 1 and row_step < width * point_step:
        raise CloudFormatError(
            f"PointCloud2 row_step {row_step} is smaller than width * point_step "
            f"= {width} * {point_step}"
        )

    wanted = ["x", "y", "z"]
    intensity = next((name for name in INTENSITY_FIELDS if name in fields), None)
    if intensity is not None:
        wanted.append(intensity)
    order = ">" if bool(msg.is_bigendian) else "<"
    formats = []
    offsets = []
    for name in wanted:
        offset, datatype = fields[name]
        code = POINTFIELD_DTYPES.get(datatype)
        if code is None:
            raise CloudFormatError(
                f"PointCloud2 field {name!r} has unknown datatype {datatype} (expected 1..8)"
            )
        dtype = np.dtype(order + code)
        if offset < 0 or offset + dtype.itemsize > point_step:
            raise CloudFormatError(
                f"PointCloud2 field {name!r} at offset {offset} ({dtype.itemsize} bytes) "
                f"does not fit in point_step {point_step}"
            )
        formats.append(dtype)
        offsets.append(offset)
    point_dtype = np.dtype(
        {"names": wanted, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )

    buffer = _as_bytes(msg.data)
    needed = (height - 1) * row_step + width * point_step
    if buffer.size < needed:
        raise CloudFormatError(
            f"PointCloud2 data holds {buffer.size} bytes, {height} rows x {width} points "
            f"(row_step {row_step}, point_step {point_step}) need {needed}"
        )
    grid = np.ndarray(
        shape=(height, width),
        dtype=point_dtype,
        buffer=buffer,
        strides=(row_step if height > 1 else needed, point_step),
    )
    points = np.zeros((height * width, 4), dtype=np.float32)
    with np.errstate(over="ignore"):  # float64 beyond float32 range -> inf, dropped below
        for column, name in enumerate(wanted):
            points[:, column] = grid[name].reshape(-1)
    finite = np.isfinite(points).all(axis=1)
    dropped = int(points.shape[0] - np.count_nonzero(finite))
    if dropped:
        points = points[finite]
    return points, dropped


def _fields_by_name(fields: Any) -> dict[str, tuple[int, int]]:
    """Map field name to ``(offset, datatype)``; the first field of a name wins."""
    by_name: dict[str, tuple[int, int]] = {}
    for field in fields:
        by_name.setdefault(str(field.name), (int(field.offset), int(field.datatype)))
    return by_name


def _as_bytes(data: Any) -> np.ndarray:
    """View a message's ``data`` (bytes, memoryview, uint8 array or int list) as uint8."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise CloudFormatError(f"PointCloud2 data must be uint8, got {data.dtype}")
        return np.ascontiguousarray(data).reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)
