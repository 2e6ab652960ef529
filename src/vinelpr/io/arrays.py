"""Loading ``.npy`` / ``.npz`` data without trusting its headers.

``np.load`` allocates what an ``.npy`` header promises before reading a byte (a
40-byte file can ask for terabytes) and inflates ``.npz`` members whatever their
size (a 2 MB deflate bomb becomes gigabytes). Here every size is checked before
anything is allocated or decompressed:

- an ``.npy`` header's shape and dtype must account for exactly the bytes that
  follow it (no object dtype: nothing is unpickled);
- an ``.npz`` member's size declared in the zip directory must equal what its own
  ``.npy`` header promises, and stay below ``max_bytes`` (all members together
  too); decompression stops at the declared size and the zip CRC is checked.

Every problem raises the caller's error class (a :class:`~vinelpr.errors.VinelprError`)
naming the file.
"""

from __future__ import annotations

import io
import math
import os
import zipfile
import zlib
from pathlib import Path
from typing import IO

import numpy as np

from vinelpr.errors import CloudFormatError

__all__ = ["MAX_ARRAY_BYTES", "load_npz", "npy_from_bytes"]

#: Largest array (and sum of an archive's arrays) read by default: 1 GiB.
MAX_ARRAY_BYTES = 1 << 30
#: Largest ``.npy`` header accepted (numpy's own default limit).
_MAX_HEADER = 10_000
_COMPRESSIONS = (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED)


def _header(handle: IO[bytes], shown: str, error: type[Exception]) -> tuple[np.dtype, tuple, bool]:
    """Read an ``.npy`` header: (dtype, shape, fortran order)."""
    from numpy.lib import format as npy_format

    try:
        version = npy_format.read_magic(handle)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(
                handle, max_header_size=_MAX_HEADER
            )
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy_format.read_array_header_2_0(
                handle, max_header_size=_MAX_HEADER
            )
        else:
            raise ValueError(f"unsupported .npy format version {version}")
    except (ValueError, EOFError, SyntaxError, TypeError) as exc:
        raise error(f"{shown}: not a loadable .npy array: {exc}") from None
    if dtype.hasobject:
        raise error(f"{shown}: not a loadable .npy array (no pickles): it holds Python objects")
    return dtype, tuple(int(n) for n in shape), bool(fortran)


def _nbytes(dtype: np.dtype, shape: tuple) -> int:
    return math.prod(shape) * dtype.itemsize


def _too_big(shown: str, size: int, max_bytes: int, error: type[Exception]) -> Exception:
    return error(
        f"{shown}: would need {size / 2**20:.1f} MiB, over the {max_bytes / 2**20:.0f} MiB "
        "limit (a corrupt or hostile file?)"
    )


def _array(data: bytes | memoryview, dtype: np.dtype, shape: tuple, fortran: bool) -> np.ndarray:
    flat = np.frombuffer(data, dtype=dtype, count=math.prod(shape)).copy()
    return flat.reshape(shape, order="F" if fortran else "C")


def npy_from_bytes(
    data: bytes,
    source: str | os.PathLike[str],
    *,
    max_bytes: int = MAX_ARRAY_BYTES,
    error: type[Exception] = CloudFormatError,
) -> np.ndarray:
    """The array of an ``.npy`` file's bytes; its header must match the bytes present."""
    shown = str(source)
    handle = io.BytesIO(data)
    dtype, shape, fortran = _header(handle, shown, error)
    need = _nbytes(dtype, shape)
    have = len(data) - handle.tell()
    if need != have:
        raise error(
            f"{shown}: header promises shape {shape} of {dtype} ({need} bytes) but {have} bytes "
            "follow it (truncated or corrupt)"
        )
    if need > max_bytes:
        raise _too_big(shown, need, max_bytes, error)
    return _array(memoryview(data)[handle.tell() :], dtype, shape, fortran)


def _member(
    archive: zipfile.ZipFile,
    info: zipfile.ZipInfo,
    shown: str,
    error: type[Exception],
) -> np.ndarray:
    where = f"{shown}: cannot load array {info.filename[: -len('.npy')]!r}"
    with archive.open(info) as handle:
        dtype, shape, fortran = _header(handle, where, error)
        offset = handle.tell()
        need = _nbytes(dtype, shape)
        if offset + need != info.file_size:
            raise error(
                f"{where}: the archive declares {info.file_size} bytes but its header promises "
                f"{offset + need} (shape {shape} of {dtype}): corrupt or forged"
            )
        data = handle.read(need)
        handle.read(1)  # reach the end so that the CRC is checked
    if len(data) != need:
        raise error(f"{where}: truncated ({len(data)} of {need} bytes)")
    return _array(data, dtype, shape, fortran)


def load_npz(
    source: str | os.PathLike[str] | bytes,
    *,
    name: str | os.PathLike[str] | None = None,
    max_bytes: int = MAX_ARRAY_BYTES,
    compressed: bool = True,
    error: type[Exception] = CloudFormatError,
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` archive (a path, or its bytes with ``name`` for messages),
    every size checked before it is decompressed (see the module docstring).

    ``compressed=False`` accepts stored members only (archives vinelpr writes itself
    with ``np.savez``), so nothing is inflated beyond the archive's own size.
    """
    allowed = _COMPRESSIONS if compressed else (zipfile.ZIP_STORED,)
    shown = str(name if name is not None else source)
    if isinstance(source, (bytes, bytearray, memoryview)):
        opened: IO[bytes] | Path = io.BytesIO(bytes(source))
    else:
        opened = Path(source)
    try:
        with zipfile.ZipFile(opened) as archive:
            infos = archive.infolist()
            total = 0
            for info in infos:
                if not info.filename.endswith(".npy") or info.is_dir():
                    raise error(f"{shown}: member {info.filename!r} is not an .npy array")
                if info.compress_type not in allowed:
                    raise error(
                        f"{shown}: member {info.filename!r} uses zip compression "
                        f"{info.compress_type}; only "
                        + ("stored or deflated" if compressed else "stored (uncompressed)")
                        + " members are read"
                    )
                total += info.file_size
                if info.file_size > max_bytes or total > max_bytes:
                    raise _too_big(f"{shown}: member {info.filename!r}", total, max_bytes, error)
            return {
                info.filename[: -len(".npy")]: _member(archive, info, shown, error)
                for info in infos
            }
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
        if isinstance(exc, error):
            raise
        raise error(
            f"{shown}: not a loadable .npz archive (truncated or corrupt?): {exc}"
        ) from None
