"""CSV point clouds: one header row naming the columns, then one point per row.

Reading: column names are normalised (surrounding spaces and quotes, a leading
``#`` and a trailing unit such as ``[m]`` are removed; case is ignored), so
``" X"``, ``"Intensity "`` and ``"x [m]"`` all work. x, y and z are required;
the intensity is the first column named in
:data:`vinelpr.io._fields.INTENSITY_ALIASES` (``intensity``, ``scalar_intensity``,
``i``, ``reflectivity``, ``reflectance``, ``remission``), or 0 when none is
present. Other columns may appear in any order and may hold non-numbers; they are
not converted. The delimiter is a comma, or else a semicolon or a tab when the
header uses one, or else whitespace.

Writing: header ``x,y,z,intensity`` and each value in the shortest text that
reads back to the identical float32.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from vinelpr.errors import CloudFormatError
from vinelpr.io._fields import assemble, locate_fields
from vinelpr.io._text import format_rows, parse_rows

HEADER = "x,y,z,intensity"
_UNIT_SUFFIX = re.compile(r"\s*(\[[^\]]*\]|\([^)]*\))\s*$")


def normalise_name(name: str) -> str:
    """Normalise one header name: strip spaces, quotes, a leading '#', a unit; lower case."""
    name = name.strip().strip("\"'").strip().lstrip("#")
    name = _UNIT_SUFFIX.sub("", name)
    return name.strip().lower()


def _split_header(path: Path, data: bytes) -> tuple[str, bytes]:
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    end = data.find(b"\n")
    header_bytes, body = (data, b"") if end < 0 else (data[:end], data[end + 1 :])
    try:
        header = header_bytes.decode("utf-8").strip()
    except UnicodeDecodeError as err:
        raise CloudFormatError(f"{path}: the header row is not UTF-8 text") from err
    if not header:
        raise CloudFormatError(f"{path}: the first line is empty; expected a header row")
    return header, body


def _delimiter(header: str) -> str | None:
    for candidate in (",", ";", "\t"):
        if candidate in header:
            return candidate
    return None


def _check_field_counts(path: Path, body: bytes, delimiter: str, num_columns: int) -> None:
    """Raise when a non-blank data line has a different number of fields than the header."""
    chars = np.frombuffer(body, dtype=np.uint8)
    newline = np.flatnonzero(chars == ord("\n"))
    ends = np.concatenate([newline, [chars.size]])
    delimiters = np.flatnonzero(chars == ord(delimiter))
    fields = np.diff(np.searchsorted(delimiters, ends), prepend=0) + 1
    starts = np.concatenate([[0], newline + 1])
    for line in np.flatnonzero(fields != num_columns):
        if body[starts[line] : ends[line]].strip():  # blank lines are allowed
            raise CloudFormatError(
                f"{path}: line {line + 2} has {int(fields[line])} fields but the header has "
                f"{num_columns}"
            )


def read_csv(path: Path, data: bytes) -> np.ndarray:
    """Parse the bytes of a CSV cloud into float32 (N, 4) x, y, z, intensity."""
    header, body = _split_header(path, data)
    delimiter = _delimiter(header)
    names = [normalise_name(name) for name in header.split(delimiter)]
    try:
        float(names[0])
    except ValueError:
        pass
    else:
        raise CloudFormatError(
            f"{path}: no header row (the first line holds numbers: {header[:60]!r}); "
            "expected column names such as x,y,z,intensity"
        )
    xyz, intensity = locate_fields(path, names, "columns")
    wanted = (*xyz, intensity) if intensity is not None else tuple(xyz)
    if delimiter is None:
        table = parse_rows(path, body.decode("utf-8", "replace"), None, None, "data rows")
        if table.size and table.shape[1] != len(names):
            raise CloudFormatError(
                f"{path}: the data rows have {table.shape[1]} fields but the header has "
                f"{len(names)}"
            )
        table = table[:, list(wanted)] if table.size else table
    else:
        _check_field_counts(path, body, delimiter, len(names))
        text = body.decode("utf-8", "replace")
        table = parse_rows(path, text, delimiter, wanted, "data rows")
    if table.shape[0] == 0:
        return np.empty((0, 4), dtype=np.float32)
    return assemble(
        table[:, 0], table[:, 1], table[:, 2], table[:, 3] if intensity is not None else None
    )


def csv_text(points: np.ndarray) -> str:
    """Return the CSV text of float32 (N, 4) points, header included."""
    return HEADER + "\n" + format_rows(points, ",")
