"""Read and write point clouds by file extension.

Every reader returns float32 (N, 4) x, y, z, intensity (0 where the file has no
intensity). Rows holding NaN or infinity are dropped and counted (a warning, or
the :class:`ReadReport` of :func:`read_cloud_with_report`); with ``strict=True``
they raise instead. Formats:

========== ============================================= ======
extension  content                                       write
========== ============================================= ======
``.csv``   header row + rows (see :mod:`.csv_cloud`)     yes
``.bin``   KITTI: float32 x, y, z, intensity records     yes
``.pcd``   PCL ascii / binary / binary_compressed        yes
``.ply``   ascii / binary little or big endian           yes
``.npy``   (N, >=3) numeric array, or fields x, y, z     yes
``.npz``   key ``points``, or its only array             yes
========== ============================================= ======

``write_cloud(path.npz, points, compact=True)`` writes the compact form the
simulator uses: a deflated record array (x, y, z float32 rounded to 2^-10 m, under a
millimetre; intensity uint8), about 8 bytes a point against 35 for CSV text. Every
reader of ``.npz`` reads it.

For arrays with more than four columns the fourth column is the intensity and
the others are ignored.
"""

from __future__ import annotations

import io
import os
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.errors import CloudFormatError
from vinelpr.io._fields import INTENSITY_ALIASES, assemble
from vinelpr.io.arrays import load_npz, npy_from_bytes
from vinelpr.io.csv_cloud import csv_text, read_csv
from vinelpr.io.pcd import PCD_FORMATS, pcd_bytes, read_pcd
from vinelpr.io.ply import ply_bytes, read_ply
from vinelpr.utils import atomic_write_bytes

READ_EXTENSIONS = (".csv", ".bin", ".pcd", ".ply", ".npy", ".npz")
WRITE_EXTENSIONS = (".csv", ".bin", ".pcd", ".ply", ".npy", ".npz")
KITTI_RECORD = 16  # bytes per point in a .bin file
#: Coordinate step of compact .npz clouds (a power of two, so rounding zeroes mantissa bits).
COMPACT_RESOLUTION_M = 2.0**-10
COMPACT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "u1")])


class NonFinitePointsWarning(UserWarning):
    """Some rows of a point-cloud file held NaN or infinity and were dropped."""


@dataclass(frozen=True)
class ReadReport:
    """What :func:`read_cloud_with_report` found in a file."""

    num_read: int
    """Rows (points) present in the file."""
    num_dropped_nonfinite: int
    """Rows dropped because a coordinate or the intensity was NaN or infinite."""

    @property
    def num_points(self) -> int:
        """Points returned."""
        return self.num_read - self.num_dropped_nonfinite


def _read_bin(path: Path, data: bytes) -> np.ndarray:
    if len(data) % KITTI_RECORD:
        raise CloudFormatError(
            f"{path}: .bin size {len(data)} bytes is not a multiple of {KITTI_RECORD} "
            "(float32 x, y, z, intensity): the file is truncated or not a KITTI scan"
        )
    return np.frombuffer(data, dtype="<f4").reshape(-1, 4).astype(np.float32)


def _from_array(path: Path, array: np.ndarray, what: str) -> np.ndarray:
    """Turn a loaded numpy array (plain or with named fields) into (N, 4) points."""
    if array.dtype.names:
        names = {name.lower(): name for name in array.dtype.names}
        missing = [axis for axis in "xyz" if axis not in names]
        if missing or array.ndim != 1:
            raise CloudFormatError(
                f"{path}: {what} is a record array; it must be 1-D with fields x, y, z "
                f"(found fields {array.dtype.names}, shape {array.shape})"
            )
        intensity = next((names[n] for n in INTENSITY_ALIASES if n in names), None)
        return assemble(
            array[names["x"]],
            array[names["y"]],
            array[names["z"]],
            None if intensity is None else array[intensity],
        )
    if array.ndim != 2 or array.shape[1] < 3:
        raise CloudFormatError(
            f"{path}: {what} has shape {array.shape}; expected (N, 3) or more columns"
        )
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise CloudFormatError(f"{path}: {what} has non-numeric dtype {array.dtype}")
    if np.iscomplexobj(array):
        raise CloudFormatError(f"{path}: {what} is complex-valued")
    return assemble(
        array[:, 0], array[:, 1], array[:, 2], array[:, 3] if array.shape[1] > 3 else None
    )


def _read_npy(path: Path, data: bytes) -> np.ndarray:
    return _from_array(path, npy_from_bytes(data, path), "the array")


def _read_npz(path: Path, data: bytes) -> np.ndarray:
    if data.startswith(b"\x93NUMPY"):
        raise CloudFormatError(f"{path}: not an .npz archive (it holds a single .npy array)")
    arrays = load_npz(data, name=path)
    keys = list(arrays)
    if "points" in keys:
        key = "points"
    elif len(keys) == 1:
        key = keys[0]
    else:
        raise CloudFormatError(
            f"{path}: .npz holds {keys or 'no arrays'}; expected a 'points' array "
            "or exactly one array"
        )
    return _from_array(path, arrays[key], f"array {key!r}")


_READERS = {
    ".csv": read_csv,
    ".bin": _read_bin,
    ".pcd": read_pcd,
    ".ply": read_ply,
    ".npy": _read_npy,
    ".npz": _read_npz,
}


def _extension(path: Path, supported: tuple[str, ...], action: str) -> str:
    ext = path.suffix.lower()
    if ext not in supported:
        raise CloudFormatError(
            f"{path}: cannot {action} point clouds with extension {path.suffix or '(none)'!r}; "
            f"supported: {', '.join(supported)}"
        )
    return ext


def read_cloud_with_report(
    path: str | os.PathLike[str], strict: bool = False
) -> tuple[np.ndarray, ReadReport]:
    """Read a point cloud and report how many rows it held and how many were dropped.

    Returns float32 (N, 4) x, y, z, intensity. Rows with NaN or infinity are
    dropped; with ``strict=True`` they raise :class:`CloudFormatError` instead.
    Raises :class:`CloudFormatError` for a missing, empty, truncated or
    malformed file and for an unknown extension.
    """
    path = Path(path)
    ext = _extension(path, READ_EXTENSIONS, "read")
    try:
        data = path.read_bytes()
    except FileNotFoundError as err:
        raise CloudFormatError(f"{path}: no such file") from err
    except IsADirectoryError as err:
        raise CloudFormatError(f"{path}: is a directory, not a point-cloud file") from err
    except OSError as err:
        raise CloudFormatError(f"{path}: cannot read: {err.strerror or err}") from err
    if not data:
        raise CloudFormatError(f"{path}: empty file (0 bytes)")
    points = _READERS[ext](path, data)
    finite = np.isfinite(points).all(axis=1)
    dropped = int(points.shape[0] - np.count_nonzero(finite))
    if dropped:
        if strict:
            first = int(np.flatnonzero(~finite)[0])
            raise CloudFormatError(
                f"{path}: {dropped} of {points.shape[0]} points hold NaN or infinity "
                f"(first at point {first})"
            )
        points = points[finite]
    return np.ascontiguousarray(points), ReadReport(len(finite), dropped)


def read_cloud(path: str | os.PathLike[str], strict: bool = False) -> np.ndarray:
    """Read a point cloud as float32 (N, 4) x, y, z, intensity, by extension.

    Rows with NaN or infinity are dropped with a :class:`NonFinitePointsWarning`
    (``strict=True``: :class:`CloudFormatError`). See :func:`read_cloud_with_report`.
    """
    points, report = read_cloud_with_report(path, strict=strict)
    if report.num_dropped_nonfinite:
        warnings.warn(
            f"{path}: dropped {report.num_dropped_nonfinite} of {report.num_read} points "
            "holding NaN or infinity",
            NonFinitePointsWarning,
            stacklevel=2,
        )
    return points


def as_points(points: np.ndarray) -> np.ndarray:
    """Validate an (N, >=3) array and return float32 (N, 4); intensity 0 when absent."""
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] < 3:
        raise CloudFormatError(f"points must have shape (N, 3) or (N, >=4), got {array.shape}")
    if not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise CloudFormatError(f"points must be real numbers, got dtype {array.dtype}")
    return assemble(
        array[:, 0], array[:, 1], array[:, 2], array[:, 3] if array.shape[1] > 3 else None
    )


def compact_records(points: np.ndarray) -> np.ndarray:
    """(N, 4) points as a compact record array: coordinates rounded to
    :data:`COMPACT_RESOLUTION_M`, intensity rounded and clipped to 0-255."""
    records = np.empty(points.shape[0], dtype=COMPACT_DTYPE)
    step = COMPACT_RESOLUTION_M
    for k, axis in enumerate("xyz"):
        records[axis] = np.round(points[:, k].astype(np.float64) / step) * step
    records["intensity"] = np.clip(np.round(points[:, 3]), 0, 255)
    return records


def cloud_bytes(
    ext: str, points: np.ndarray, pcd_format: str = "binary", compact: bool = False
) -> bytes:
    """Encode float32 (N, 4) points in the format of extension ``ext`` (e.g. ``".pcd"``);
    ``compact`` (``.npz`` only): the deflated record form of :func:`compact_records`."""
    if compact and ext != ".npz":
        raise CloudFormatError(f"compact clouds are written as .npz, not {ext!r}")
    if ext == ".csv":
        return csv_text(points).encode("ascii")
    if ext == ".bin":
        return np.ascontiguousarray(points, dtype="<f4").tobytes()
    if ext == ".pcd":
        return pcd_bytes(points, pcd_format)
    if ext == ".ply":
        return ply_bytes(points)
    buffer = io.BytesIO()
    if ext == ".npy":
        np.save(buffer, points, allow_pickle=False)
    elif ext == ".npz" and compact:
        # deflate level 1: 4x faster than numpy's default level and only 4 % larger here
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
            with archive.open("points.npy", "w") as member:
                np.lib.format.write_array(member, compact_records(points), allow_pickle=False)
    elif ext == ".npz":
        np.savez(buffer, points=points)
    else:
        raise CloudFormatError(f"cannot write point clouds with extension {ext!r}")
    return buffer.getvalue()


def write_cloud(
    path: str | os.PathLike[str],
    points: np.ndarray,
    pcd_format: str = "binary",
    compact: bool = False,
) -> Path:
    """Write points (N, 3) or (N, >=4) atomically, in the format of the extension.

    Columns are x, y, z, intensity (0 for (N, 3) input; columns after the fourth
    are not written). Values are stored as float32; CSV text reads back to the
    identical float32. ``pcd_format`` is ``"binary"`` (default), ``"ascii"`` or
    ``"binary_compressed"``; ``compact`` writes a ``.npz`` in the compact form (see
    the module docstring). Returns the path written.
    """
    path = Path(path)
    ext = _extension(path, WRITE_EXTENSIONS, "write")
    if pcd_format not in PCD_FORMATS:
        raise CloudFormatError(f"unknown pcd_format {pcd_format!r}; use one of {PCD_FORMATS}")
    return atomic_write_bytes(path, cloud_bytes(ext, as_points(points), pcd_format, compact))
