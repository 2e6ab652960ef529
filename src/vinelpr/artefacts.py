"""Artefacts: the files vinelpr saves whole and reads back checked (model checkpoints,
re-ranking heads, map bundles).

An :class:`Artefact` names one kind of file (its name in messages, format tag, version
and error type) and does what every kind repeats:

- :meth:`Artefact.write` writes the bytes atomically
  (:func:`vinelpr.utils.atomic_write_bytes`), then their ``<path>.sha256``
  (:mod:`vinelpr.checksum`); :meth:`Artefact.writing` does the same for a writer that
  needs a file name (a zip archive);
- :meth:`Artefact.source` refuses a missing file and one that no longer matches its
  ``.sha256`` (:class:`~vinelpr.errors.ChecksumError`); a file without one (copied alone,
  or written by an older vinelpr) is read unchecked;
- :meth:`Artefact.read` loads it with the kind's own reader (``torch.load(...,
  weights_only=True)`` for checkpoints and heads) and turns a truncated or corrupt file
  into the kind's error; :meth:`Artefact.check_format` refuses another format or version.

What a file holds stays with its kind: this module neither pickles nor parses anything.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vinelpr.checksum import sha256_bytes, verify_checksum, write_checksum
from vinelpr.errors import VinelprError
from vinelpr.utils import atomic_path, atomic_write_bytes

__all__ = ["UNREADABLE", "Artefact"]

#: What loading a truncated or corrupt ``torch.save`` file raises.
UNREADABLE: tuple[type[BaseException], ...] = (
    RuntimeError,
    EOFError,
    pickle.UnpicklingError,
    zipfile.BadZipFile,
    OSError,
)


@dataclass(frozen=True)
class Artefact:
    """One kind of saved file: ``name`` (as messages call it), the ``format`` tag and
    ``version`` its payload carries, and the ``error`` it raises (``label``: how "not a
    vinelpr ..." names it, ``name`` unless given)."""

    name: str
    format: str
    version: int
    error: type[VinelprError]
    label: str = ""

    # -- writing ---------------------------------------------------------------------------
    def write(self, path: str | os.PathLike[str], data: bytes) -> Path:
        """Write ``data`` to ``path`` atomically, then its ``.sha256``."""
        target = atomic_write_bytes(path, data)
        write_checksum(target, sha256_bytes(data))
        return target

    @contextlib.contextmanager
    def writing(self, path: str | os.PathLike[str]) -> Iterator[Path]:
        """Yield a temporary path to write the file to; on success it replaces ``path``
        atomically and its ``.sha256`` is written (on an exception ``path`` is untouched)."""
        target = Path(path)
        with atomic_path(target) as tmp:
            yield tmp
        write_checksum(target)

    # -- reading ---------------------------------------------------------------------------
    def source(self, path: str | os.PathLike[str]) -> Path:
        """``path``, checked to exist and to match its ``.sha256`` (when it has one)."""
        source = Path(path)
        if not source.is_file():
            raise self.error(f"{source}: {self.name} file not found")
        verify_checksum(source, self.name)
        return source

    def unreadable(self, source: Path, exc: BaseException) -> VinelprError:
        """The error for a file that cannot be loaded (truncated or corrupt)."""
        return self.error(f"{source}: not a readable {self.name} (truncated or corrupt?): {exc}")

    def check_format(self, payload: Any, source: Path) -> dict[str, Any]:
        """``payload`` when it is a dict with this kind's format tag and version."""
        if not isinstance(payload, dict) or payload.get("format") != self.format:
            raise self.error(f"{source}: not a vinelpr {self.label or self.name}")
        version = payload.get("format_version")
        if version != self.version:
            raise self.error(
                f"{source}: {self.name} format version {version!r}; this vinelpr reads "
                f"version {self.version}"
            )
        return payload

    def read(self, path: str | os.PathLike[str], load: Callable[[Path], Any]) -> dict[str, Any]:
        """The payload ``load`` reads from the checked file, of this format and version."""
        source = self.source(path)
        try:
            payload = load(source)
        except UNREADABLE as exc:
            raise self.unreadable(source, exc) from None
        return self.check_format(payload, source)
