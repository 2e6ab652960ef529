"""On-disk cache of preprocessed clouds, keyed by the preprocessing config and source file.

Entries are ``.npz`` files (no pickle) written atomically. Each stores, beside its
arrays, a small JSON header with the format version, the config hash and the
identity of the source file (path, size, modification time). An entry that cannot
be read, is truncated, fails its zip CRC, or belongs to another source is treated
as missing and rebuilt, so a crash mid-write or a stale file never poisons a run.
The cache is always safe to delete.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import BaseModel

from vinelpr.config import config_hash
from vinelpr.io.arrays import load_npz
from vinelpr.locking import LOCK_NAME, FileLock, lock_folder
from vinelpr.utils import atomic_path

__all__ = ["CacheInfo", "CacheStats", "CloudCache", "default_cache_dir"]

CACHE_FORMAT_VERSION = 1
_HEADER_KEY = "__header__"
_ENTRY_DIR = re.compile(r"^[a-z0-9_]+-[0-9a-f]{16}$")
_TAG = "CACHEDIR.TAG"
_STORE_WAIT_S = 60.0
_TAG_TEXT = "Signature: 8a477f597d28d172789f06886806bc55\n# vinelpr preprocessing cache\n"


def _cache_directories(root: Path) -> list[Path]:
    """The per-configuration folders under ``root`` (nothing else is ever touched)."""
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and _ENTRY_DIR.match(p.name))


def _writer_lock(directory: Path, force: bool, wait_s: float = _STORE_WAIT_S) -> FileLock:
    """The lock of one configuration's folder; a store waits for a live writer (stores take
    milliseconds) while ``clear`` refuses at once."""
    return lock_folder(directory, "cache folder", force=force, wait_s=wait_s)


def default_cache_dir() -> Path:
    """``$VINELPR_CACHE_DIR``, else ``$XDG_CACHE_HOME/vinelpr``, else ``~/.cache/vinelpr``."""
    if os.environ.get("VINELPR_CACHE_DIR"):
        return Path(os.environ["VINELPR_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vinelpr"


@dataclass
class CacheStats:
    """What one cache object did: hits, misses and rebuilt corrupt entries."""

    hits: int = 0
    misses: int = 0
    rebuilt: int = 0


@dataclass
class CacheInfo:
    """Contents of a cache folder: entries and bytes per config hash."""

    root: Path
    entries: dict[str, int] = field(default_factory=dict)
    sizes: dict[str, int] = field(default_factory=dict)

    @property
    def total_entries(self) -> int:
        """Entries over all configurations."""
        return sum(self.entries.values())

    @property
    def total_bytes(self) -> int:
        """Bytes over all configurations."""
        return sum(self.sizes.values())

    def format(self) -> str:
        """Human-readable table."""
        lines = [
            f"cache {self.root}: {self.total_entries} entries, {self.total_bytes / 1e6:.1f} MB"
        ]
        for key in sorted(self.entries):
            lines.append(
                f"  config {key}: {self.entries[key]} entries, {self.sizes[key] / 1e6:.1f} MB"
            )
        return "\n".join(lines)


class CloudCache:
    """Cache of arrays computed from a source file under one configuration.

    ``cache.get_or_compute(path, compute)`` returns the cached arrays for ``path``
    when a valid entry exists, else calls ``compute()`` (a dict of numpy arrays),
    stores the result atomically and returns it.
    """

    def __init__(
        self,
        root: str | Path,
        config: BaseModel | dict,
        namespace: str = "clouds",
        force: bool = False,
    ):
        self.root = Path(root)
        self.config_key = f"{namespace}-{config_hash(config)}"
        self.directory = self.root / self.config_key
        self.stats = CacheStats()
        self.force = force  # break a stale lock left by a dead writer

    @staticmethod
    def _source_identity(source: Path) -> dict[str, object]:
        stat = source.stat()
        return {"path": str(source.resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}

    def entry_path(self, source: str | Path) -> Path:
        """Where the entry of ``source`` lives (whether or not it exists)."""
        digest = hashlib.sha256(str(Path(source).resolve()).encode("utf-8")).hexdigest()[:32]
        return self.directory / digest[:2] / f"{digest}.npz"

    def load(self, source: str | Path) -> dict[str, np.ndarray] | None:
        """The cached arrays of ``source``, or None when missing, stale or corrupt."""
        source = Path(source)
        entry = self.entry_path(source)
        if not entry.is_file():
            return None
        try:
            arrays = load_npz(entry, compressed=False)
            header = json.loads(arrays.pop(_HEADER_KEY).tobytes().decode("utf-8"))
            if not isinstance(header, dict):
                raise ValueError("cache header is not an object")
        except (OSError, ValueError, KeyError, UnicodeDecodeError):  # VinelprError is a ValueError
            self.stats.rebuilt += 1
            return None
        expected = {
            "version": CACHE_FORMAT_VERSION,
            "config": self.config_key,
            "source": self._source_identity(source),
        }
        if any(header.get(key) != value for key, value in expected.items()):
            self.stats.rebuilt += 1
            return None
        return arrays

    def store(self, source: str | Path, arrays: dict[str, np.ndarray]) -> Path:
        """Write the entry of ``source`` atomically."""
        source = Path(source)
        header = {
            "version": CACHE_FORMAT_VERSION,
            "config": self.config_key,
            "source": self._source_identity(source),
        }
        if _HEADER_KEY in arrays:
            raise ValueError(f"array name {_HEADER_KEY!r} is reserved")
        payload = dict(arrays)
        payload[_HEADER_KEY] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
        entry = self.entry_path(source)
        tag = self.root / _TAG
        if not tag.exists():
            self.root.mkdir(parents=True, exist_ok=True)
            tag.write_text(_TAG_TEXT)
        with _writer_lock(self.directory, self.force), atomic_path(entry) as tmp:
            np.savez(tmp, **payload)
        return entry

    def get_or_compute(
        self, source: str | Path, compute: Callable[[], dict[str, np.ndarray]]
    ) -> dict[str, np.ndarray]:
        """Cached arrays of ``source``, computing and storing them when needed."""
        cached = self.load(source)
        if cached is not None:
            self.stats.hits += 1
            return cached
        self.stats.misses += 1
        arrays = compute()
        self.store(source, arrays)
        return arrays

    @staticmethod
    def info(root: str | Path) -> CacheInfo:
        """Entries and sizes per configuration under ``root``."""
        info = CacheInfo(root=Path(root))
        for directory in _cache_directories(Path(root)):
            files = list(directory.glob("*/*.npz"))
            info.entries[directory.name] = len(files)
            info.sizes[directory.name] = sum(f.stat().st_size for f in files)
        return info

    @staticmethod
    def clear(root: str | Path, force: bool = False) -> int:
        """Delete the cache entries under ``root``; return how many were removed.

        Only folders named like cache configurations are removed, so pointing this
        at the wrong folder cannot delete anything else. A folder another process is
        writing is not touched (:class:`~vinelpr.errors.LockError`); ``force`` breaks a
        stale lock.
        """
        removed = CloudCache.info(root).total_entries
        for directory in _cache_directories(Path(root)):
            with _writer_lock(directory, force, wait_s=0.0):
                for child in directory.iterdir():
                    if child.name != LOCK_NAME:
                        shutil.rmtree(child) if child.is_dir() else child.unlink()
            with contextlib.suppress(OSError):
                directory.rmdir()
        return removed
