"""PLY (Stanford polygon) files: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``.

The points are the ``vertex`` element, which needs x, y and z properties; the
intensity is the first property named in
:data:`vinelpr.io._fields.INTENSITY_ALIASES` (CloudCompare writes
``scalar_Intensity``), else 0. Other elements (faces, ...) are skipped. Elements
before the vertex element are skipped too: in ascii files by their line count,
in binary files when their properties have a fixed size (an error names the
element otherwise). List properties in the vertex element are not supported.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.errors import CloudFormatError
from vinelpr.io._fields import assemble, locate_fields
from vinelpr.io._text import parse_rows

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass(frozen=True)
class PlyElement:
    """One element of a PLY header: its name, count and properties."""

    name: str
    count: int
    properties: tuple[str, ...]
    types: tuple[str, ...]
    has_list: bool


def _parse_header(path: Path, data: bytes) -> tuple[str, list[PlyElement], int]:
    first = data[:4].rstrip(b"\r\n")
    if first != b"ply":
        raise CloudFormatError(f"{path}: not a PLY file (it must start with the line 'ply')")
    marker = data.find(b"end_header")
    if marker < 0:
        raise CloudFormatError(f"{path}: PLY header has no end_header line")
    newline = data.find(b"\n", marker)
    body_offset = len(data) if newline < 0 else newline + 1
    lines = data[:marker].decode("ascii", "replace").splitlines()[1:]

    fmt = None
    elements: list[dict] = []
    for number, raw in enumerate(lines, start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        keyword = words[0]
        if keyword == "format":
            if len(words) < 2 or words[1] not in _FORMATS:
                raise CloudFormatError(f"{path}: unsupported PLY format line {raw.strip()!r}")
            fmt = words[1]
        elif keyword == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise CloudFormatError(f"{path}: bad PLY element line {number}: {raw.strip()!r}")
            elements.append({"name": words[1], "count": int(words[2]), "props": [], "types": []})
            elements[-1]["list"] = False
        elif keyword == "property":
            if not elements:
                raise CloudFormatError(f"{path}: PLY property before any element (line {number})")
            if len(words) == 5 and words[1] == "list":
                elements[-1]["list"] = True
                elements[-1]["props"].append(words[4].lower())
                elements[-1]["types"].append("list")
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1]["props"].append(words[2].lower())
                elements[-1]["types"].append(_TYPES[words[1]])
            else:
                raise CloudFormatError(f"{path}: bad PLY property line {number}: {raw.strip()!r}")
        else:
            raise CloudFormatError(f"{path}: unknown PLY header line {number}: {raw.strip()!r}")
    if fmt is None:
        raise CloudFormatError(f"{path}: PLY header has no format line")
    parsed = [
        PlyElement(e["name"], e["count"], tuple(e["props"]), tuple(e["types"]), e["list"])
        for e in elements
    ]
    return fmt, parsed, body_offset


def _vertex_index(path: Path, elements: list[PlyElement]) -> int:
    for index, element in enumerate(elements):
        if element.name.lower() == "vertex":
            if element.has_list:
                raise CloudFormatError(
                    f"{path}: PLY vertex element has a list property; not supported"
                )
            return index
    raise CloudFormatError(f"{path}: PLY file has no vertex element")


def _read_ascii(path: Path, body: bytes, elements: list[PlyElement], index: int) -> np.ndarray:
    vertex = elements[index]
    skip = sum(e.count for e in elements[:index])
    chars = np.frombuffer(body, dtype=np.uint8)
    newline = np.flatnonzero(chars == ord("\n"))
    tail = chars.size - (int(newline[-1]) + 1 if newline.size else 0)
    num_lines = newline.size + (1 if tail > 0 else 0)
    if skip + vertex.count > num_lines:
        raise CloudFormatError(
            f"{path}: PLY ascii data is truncated: {num_lines} lines for {skip} lines of "
            f"earlier elements and {vertex.count} vertices"
        )
    start = int(newline[skip - 1]) + 1 if skip else 0
    last = skip + vertex.count - 1
    end = int(newline[last]) if last < newline.size else chars.size
    text = body[start:end].decode("ascii", "replace")
    table = parse_rows(path, text, None, None, "PLY vertex data")
    if table.shape[0] != vertex.count or table.shape[1] != len(vertex.properties):
        raise CloudFormatError(
            f"{path}: PLY vertex lines hold {table.shape[1]} values each, expected "
            f"{len(vertex.properties)} ({' '.join(vertex.properties)})"
        )
    return table


def _read_binary(
    path: Path, body: bytes, elements: list[PlyElement], index: int, order: str
) -> np.ndarray:
    offset = 0
    for element in elements[:index]:
        if element.has_list:
            raise CloudFormatError(
                f"{path}: binary PLY element {element.name!r} before the vertex element has "
                "list properties; cannot locate the vertices"
            )
        offset += element.count * sum(np.dtype(t).itemsize for t in element.types)
    vertex = elements[index]
    dtype = np.dtype(
        {
            "names": [f"p{i}" for i in range(len(vertex.types))],
            "formats": [order + t for t in vertex.types],
        }
    )
    need = offset + vertex.count * dtype.itemsize
    if len(body) < need:
        raise CloudFormatError(
            f"{path}: PLY binary data is truncated: {len(body)} bytes, {need} needed for "
            f"{vertex.count} vertices of {dtype.itemsize} bytes"
        )
    records = np.frombuffer(body, dtype=dtype, count=vertex.count, offset=offset)
    return records


def read_ply(path: Path, data: bytes) -> np.ndarray:
    """Parse the bytes of a PLY file into float32 (N, 4) x, y, z, intensity."""
    fmt, elements, body_offset = _parse_header(path, data)
    index = _vertex_index(path, elements)
    vertex = elements[index]
    (x, y, z), intensity = locate_fields(path, vertex.properties, "PLY vertex properties")
    if vertex.count == 0:
        return np.empty((0, 4), dtype=np.float32)
    body = data[body_offset:]
    if fmt == "ascii":
        table = _read_ascii(path, body, elements, index)
        columns = [table[:, i] if i is not None else None for i in (x, y, z, intensity)]
    else:
        records = _read_binary(path, body, elements, index, _FORMATS[fmt])
        columns = [records[f"p{i}"] if i is not None else None for i in (x, y, z, intensity)]
    return assemble(columns[0], columns[1], columns[2], columns[3])


def ply_bytes(points: np.ndarray) -> bytes:
    """Encode float32 (N, 4) points as a binary little-endian PLY file."""
    points = np.ascontiguousarray(points, dtype="<f4")
    header = (
        "ply\n"
        "format binary_little_endian 1.0\n"
        f"element vertex {points.shape[0]}\n"
        "property float x\n"
        "property float y\n"
        "property float z\n"
        "property float intensity\n"
        "end_header\n"
    ).encode("ascii")
    return header + points.tobytes()
