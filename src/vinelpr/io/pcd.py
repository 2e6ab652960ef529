"""PCD (Point Cloud Library) files: ``ascii``, ``binary`` and ``binary_compressed``.

The header lists FIELDS with their SIZE (bytes), TYPE (F float, U unsigned,
I signed) and COUNT (elements per field, default 1), then WIDTH, HEIGHT, POINTS
and the DATA line. Fields other than x, y, z and the intensity (see
:data:`vinelpr.io._fields.INTENSITY_ALIASES`) are read past and ignored:
padding fields ``_``, ``rgb``, normals, multi-element descriptors and so on. A
field with COUNT > 1 contributes its first element.

- ``binary``: POINTS records of ``sum(SIZE * COUNT)`` bytes, little endian.
- ``binary_compressed``: two little-endian uint32 (compressed size, raw size),
  then the LZF-compressed raw data, which stores the fields one after the other
  ("column major"): all values of the first field, then all of the second, ...
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.errors import CloudFormatError
from vinelpr.io._fields import assemble, locate_fields
from vinelpr.io._text import format_rows, parse_rows
from vinelpr.io.lzf import LzfError, lzf_compress, lzf_decompress

PCD_FORMATS = ("ascii", "binary", "binary_compressed")
_TYPES = {
    ("F", 2): "<f2",
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
}
_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS")
_MAX_HEADER_LINES = 64


@dataclass(frozen=True)
class PcdHeader:
    """The parsed header of a PCD file."""

    fields: tuple[str, ...]
    dtypes: tuple[np.dtype, ...]
    counts: tuple[int, ...]
    num_points: int
    data: str
    data_offset: int

    @property
    def point_step(self) -> int:
        """Bytes per point in the binary layout."""
        return sum(dt.itemsize * c for dt, c in zip(self.dtypes, self.counts, strict=True))


def _int_values(path: Path, key: str, values: list[str]) -> list[int]:
    try:
        numbers = [int(v) for v in values]
    except ValueError as err:
        raise CloudFormatError(f"{path}: PCD header {key} must hold integers: {values}") from err
    if any(n < 0 for n in numbers):
        raise CloudFormatError(f"{path}: PCD header {key} holds a negative value: {values}")
    return numbers


def parse_header(path: Path, data: bytes) -> PcdHeader:
    """Parse the header of a PCD file from its bytes."""
    entries: dict[str, list[str]] = {}
    pos = 0
    data_kind = None
    for _ in range(_MAX_HEADER_LINES):
        if pos >= len(data):
            break
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end
        raw = data[pos:end]
        pos = end + 1
        line = raw.decode("ascii", "replace").strip()
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.upper()
        if key == "DATA":
            if len(values) != 1 or values[0].lower() not in PCD_FORMATS:
                raise CloudFormatError(
                    f"{path}: PCD DATA must be one of {', '.join(PCD_FORMATS)}, got {line!r}"
                )
            data_kind = values[0].lower()
            break
        if key not in _KEYS:
            raise CloudFormatError(f"{path}: unexpected line in the PCD header: {line[:60]!r}")
        entries[key] = values
    if data_kind is None:
        raise CloudFormatError(f"{path}: PCD header has no DATA line")

    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in entries:
            raise CloudFormatError(f"{path}: PCD header has no {key} line")
    fields = [name.lower() for name in entries["FIELDS"]]
    sizes = _int_values(path, "SIZE", entries["SIZE"])
    types = [t.upper() for t in entries["TYPE"]]
    counts = _int_values(path, "COUNT", entries.get("COUNT", ["1"] * len(fields)))
    for key, values in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(values) != len(fields):
            raise CloudFormatError(
                f"{path}: PCD header lists {len(fields)} FIELDS but {len(values)} {key} values"
            )
    dtypes = []
    for name, kind, size in zip(fields, types, sizes, strict=True):
        if (kind, size) not in _TYPES:
            raise CloudFormatError(
                f"{path}: PCD field {name!r} has unsupported TYPE {kind} with SIZE {size}"
            )
        dtypes.append(np.dtype(_TYPES[(kind, size)]))
    if any(c < 1 for c in counts):
        raise CloudFormatError(f"{path}: PCD COUNT values must be at least 1: {counts}")

    width = _int_values(path, "WIDTH", entries["WIDTH"])[0] if "WIDTH" in entries else None
    height = _int_values(path, "HEIGHT", entries["HEIGHT"])[0] if "HEIGHT" in entries else 1
    if "POINTS" in entries:
        num_points = _int_values(path, "POINTS", entries["POINTS"])[0]
        if width is not None and width * height != num_points:
            raise CloudFormatError(
                f"{path}: PCD POINTS {num_points} disagrees with WIDTH*HEIGHT "
                f"{width}*{height}={width * height}"
            )
    elif width is not None:
        num_points = width * height
    else:
        raise CloudFormatError(f"{path}: PCD header has neither POINTS nor WIDTH")
    return PcdHeader(
        fields=tuple(fields),
        dtypes=tuple(dtypes),
        counts=tuple(counts),
        num_points=num_points,
        data=data_kind,
        data_offset=min(pos, len(data)),
    )


def _selected(path: Path, header: PcdHeader) -> list[int | None]:
    xyz, intensity = locate_fields(path, header.fields, "PCD fields")
    return [*xyz, intensity]


def _record_dtype(header: PcdHeader) -> np.dtype:
    """Structured dtype of one binary record; fields get unique names (padding '_' repeats)."""
    names, formats, offsets = [], [], []
    offset = 0
    for index, (dt, count) in enumerate(zip(header.dtypes, header.counts, strict=True)):
        names.append(f"f{index}")
        formats.append(dt if count == 1 else (dt, (count,)))
        offsets.append(offset)
        offset += dt.itemsize * count
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": offset})


def _first_element(column: np.ndarray) -> np.ndarray:
    return column if column.ndim == 1 else column[:, 0]


def _read_ascii(path: Path, header: PcdHeader, data: bytes) -> list[np.ndarray]:
    text = data[header.data_offset :].decode("ascii", "replace")
    table = parse_rows(path, text, None, None, "PCD ascii data")
    width = sum(header.counts)
    if table.shape[0] != header.num_points:
        raise CloudFormatError(
            f"{path}: PCD ascii data has {table.shape[0]} rows but POINTS is {header.num_points}"
        )
    if header.num_points and table.shape[1] != width:
        raise CloudFormatError(
            f"{path}: PCD ascii rows have {table.shape[1]} values but the fields need {width}"
        )
    first_column = np.cumsum((0, *header.counts[:-1]))
    return [table[:, first_column[i]] for i in range(len(header.fields))]


def _read_binary(
    path: Path, header: PcdHeader, data: bytes, wanted: list[int]
) -> dict[int, np.ndarray]:
    need = header.num_points * header.point_step
    have = len(data) - header.data_offset
    if have < need:
        raise CloudFormatError(
            f"{path}: PCD binary data is truncated: {have} bytes for {header.num_points} points "
            f"of {header.point_step} bytes ({need} needed)"
        )
    records = np.frombuffer(
        data, dtype=_record_dtype(header), count=header.num_points, offset=header.data_offset
    )
    return {i: _first_element(records[f"f{i}"]) for i in wanted}


def _read_compressed(
    path: Path, header: PcdHeader, data: bytes, wanted: list[int]
) -> dict[int, np.ndarray]:
    start = header.data_offset
    if len(data) - start < 8:
        raise CloudFormatError(f"{path}: PCD binary_compressed data lacks its 8-byte size header")
    compressed_size, raw_size = struct.unpack_from("<II", data, start)
    need = header.num_points * header.point_step
    if raw_size != need:
        raise CloudFormatError(
            f"{path}: PCD binary_compressed raw size {raw_size} does not match "
            f"{header.num_points} points of {header.point_step} bytes ({need})"
        )
    payload = data[start + 8 : start + 8 + compressed_size]
    if len(payload) < compressed_size:
        raise CloudFormatError(
            f"{path}: PCD binary_compressed data is truncated: {len(payload)} of "
            f"{compressed_size} compressed bytes present"
        )
    try:
        raw = lzf_decompress(payload, raw_size)
    except LzfError as err:
        raise CloudFormatError(f"{path}: corrupt PCD binary_compressed data: {err}") from err
    columns: dict[int, np.ndarray] = {}
    offset = 0
    for index, (dt, count) in enumerate(zip(header.dtypes, header.counts, strict=True)):
        if index in wanted:
            block = np.frombuffer(raw, dtype=dt, count=header.num_points * count, offset=offset)
            columns[index] = block.reshape(header.num_points, count)[:, 0]
        offset += header.num_points * dt.itemsize * count
    return columns


def read_pcd(path: Path, data: bytes) -> np.ndarray:
    """Parse the bytes of a PCD file into float32 (N, 4) x, y, z, intensity."""
    header = parse_header(path, data)
    x, y, z, intensity = _selected(path, header)
    wanted = [i for i in (x, y, z, intensity) if i is not None]
    if header.num_points == 0:
        return np.empty((0, 4), dtype=np.float32)
    if header.data == "ascii":
        columns = dict(enumerate(_read_ascii(path, header, data)))
    elif header.data == "binary":
        columns = _read_binary(path, header, data, wanted)
    else:
        columns = _read_compressed(path, header, data, wanted)
    return assemble(
        columns[x], columns[y], columns[z], None if intensity is None else columns[intensity]
    )


def pcd_bytes(points: np.ndarray, data: str = "binary") -> bytes:
    """Encode float32 (N, 4) points as a PCD file with fields x y z intensity."""
    if data not in PCD_FORMATS:
        raise CloudFormatError(f"unknown PCD data format {data!r}; use one of {PCD_FORMATS}")
    points = np.ascontiguousarray(points, dtype="<f4")
    count = points.shape[0]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        "FIELDS x y z intensity\n"
        "SIZE 4 4 4 4\n"
        "TYPE F F F F\n"
        "COUNT 1 1 1 1\n"
        f"WIDTH {count}\n"
        "HEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {count}\n"
        f"DATA {data}\n"
    ).encode("ascii")
    if data == "ascii":
        return header + format_rows(points, " ").encode("ascii")
    if data == "binary":
        return header + points.tobytes()
    raw = np.ascontiguousarray(points.T).tobytes()
    compressed = lzf_compress(raw)
    return header + struct.pack("<II", len(compressed), len(raw)) + compressed
