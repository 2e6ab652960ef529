"""SHA-256 files beside the files vinelpr saves (checkpoints, re-ranking heads, map bundles).

``write_checksum(path)`` writes ``<path>.sha256`` in the ``sha256sum`` format
(``<hex digest>  <file name>``); ``verify_checksum(path)`` recomputes the digest and
raises :class:`~vinelpr.errors.ChecksumError` when it differs, so a flipped byte is
refused instead of loaded. A file without its ``.sha256`` (copied alone, or written by
an older vinelpr) is read unchecked.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from vinelpr.errors import ChecksumError
from vinelpr.utils import atomic_write_text

__all__ = [
    "SUFFIX",
    "checksum_path",
    "sha256_bytes",
    "sha256_file",
    "verify_checksum",
    "write_checksum",
]

SUFFIX = ".sha256"
_CHUNK = 1 << 20


def checksum_path(path: str | os.PathLike[str]) -> Path:
    """Where the checksum of ``path`` lives: ``<path>.sha256``."""
    target = Path(path)
    return target.with_name(target.name + SUFFIX)


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def write_checksum(path: str | os.PathLike[str], digest: str | None = None) -> Path:
    """Write ``<path>.sha256`` (``digest`` of the file's bytes, computed when None)."""
    target = Path(path)
    value = digest if digest is not None else sha256_file(target)
    return atomic_write_text(checksum_path(target), f"{value}  {target.name}\n")


def verify_checksum(path: str | os.PathLike[str], what: str = "file") -> bool:
    """Check ``path`` against its ``.sha256``; False when there is none, True when it matches.

    Raises :class:`ChecksumError` for a mismatch or an unreadable checksum file.
    """
    target = Path(path)
    sidecar = checksum_path(target)
    if not sidecar.is_file():
        return False
    try:
        recorded = sidecar.read_text(encoding="ascii").split()[0].lower()
    except (OSError, UnicodeDecodeError, IndexError):
        raise ChecksumError(f"{sidecar}: not a readable SHA-256 file") from None
    if len(recorded) != 64 or any(c not in "0123456789abcdef" for c in recorded):
        raise ChecksumError(f"{sidecar}: not a SHA-256 digest")
    if sha256_file(target) != recorded:
        raise ChecksumError(
            f"{target}: {what} does not match its SHA-256 in {sidecar.name} (corrupt, or "
            f"changed after it was written); restore it from a copy, or delete {sidecar.name} "
            "if it was changed on purpose"
        )
    return True
