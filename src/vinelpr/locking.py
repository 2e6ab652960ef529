"""Exclusive locks on the folders and files vinelpr writes (runs, heads, maps, caches,
fused datasets), so that two processes never write the same output.

A lock is a small JSON file created with ``O_CREAT | O_EXCL`` (atomic on local and
network file systems) holding the owner's pid, host, start time and command line:
``<folder>/.vinelpr.lock`` for a folder, ``.<name>.lock`` beside a file. A second
writer finds it and stops with a :class:`~vinelpr.errors.LockError` naming the owner.
A lock left by a process that no longer runs (killed, machine rebooted) is *stale*: it
is reported, and broken only when asked (``force=True``, the ``--force`` option). A
lock held by a live process on this host is never broken. Locks are re-entrant within
one process, so a command that holds a run's lock may call code that takes it again.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from vinelpr.errors import LockError

__all__ = ["LOCK_NAME", "FileLock", "LockOwner", "held", "lock_file", "lock_folder"]

LOCK_NAME = ".vinelpr.lock"
#: A lock file younger than this with no readable owner is still being written.
_FRESH_S = 10.0
_POLL_S = 0.05
_held: dict[str, int] = {}  # lock path -> re-entry count in this process


@dataclass(frozen=True)
class LockOwner:
    """Who holds a lock."""

    pid: int
    host: str
    started: str
    command: str

    def alive(self) -> bool | None:
        """True / False for a process on this host; None when it runs elsewhere."""
        if self.host != socket.gethostname():
            return None
        if self.pid <= 0:
            return False
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def describe(self) -> str:
        """``pid 123 on host h since 2025-06-25T10:00:00 (vinelpr train ...)``."""
        return f"pid {self.pid} on host {self.host} since {self.started} ({self.command})"


def _me() -> dict[str, object]:
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": _dt.datetime.now().isoformat(timespec="seconds"),
        "command": " ".join(Path(sys.argv[0]).name.split() + sys.argv[1:])[:300],
    }


def _read_owner(path: Path) -> LockOwner | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        fields = (str(data[key]) for key in ("host", "started", "command"))
        return LockOwner(int(data["pid"]), *fields)
    except (OSError, ValueError, KeyError, TypeError):
        return None


class FileLock:
    """An exclusive lock held through the file ``path`` (a context manager)."""

    def __init__(
        self, path: str | os.PathLike[str], target: str, *, force: bool = False, wait_s: float = 0.0
    ) -> None:
        self.path = Path(path)
        self.target = target
        self.force = force
        self.wait_s = wait_s
        self._key = str(self.path.absolute())

    def _try_create(self) -> bool:
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            json.dump(_me(), handle)
        return True

    def _refuse_or_break(self) -> bool:
        """Decide about an existing lock: True when it was broken (retry), False to wait."""
        owner = _read_owner(self.path)
        if owner is None:
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return True  # released meanwhile
            if age < _FRESH_S:
                return False
            problem = f"{self.target} has an unreadable lock file {self.path}"
        else:
            alive = owner.alive()
            if alive:
                if self.wait_s > 0:
                    return False
                raise LockError(
                    f"{self.target} is in use by {owner.describe()}; wait for it to finish "
                    "(or choose another output)"
                )
            if alive is None:
                problem = (
                    f"{self.target} is locked by {owner.describe()}, another machine: whether it "
                    "still runs cannot be told from here"
                )
            else:
                problem = (
                    f"{self.target} has a stale lock {self.path}: {owner.describe()} no longer "
                    "runs (interrupted?)"
                )
        if not self.force:
            raise LockError(f"{problem}; check the folder, then pass --force to break the lock")
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        return True

    def acquire(self) -> FileLock:
        """Take the lock (see the module docstring); raises :class:`LockError`."""
        if _held.get(self._key):
            _held[self._key] += 1
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        deadline = time.monotonic() + self.wait_s
        while not self._try_create():
            if not self._refuse_or_break():
                if time.monotonic() >= deadline:
                    owner = _read_owner(self.path)
                    who = owner.describe() if owner else "another process"
                    raise LockError(f"{self.target} is in use by {who}; try again later")
                time.sleep(_POLL_S)
        _held[self._key] = 1
        return self

    def release(self) -> None:
        """Give the lock back (the file is removed when it is still this process's)."""
        count = _held.get(self._key, 0)
        if count > 1:
            _held[self._key] = count - 1
            return
        _held.pop(self._key, None)
        owner = _read_owner(self.path)
        if owner is not None and owner.pid == os.getpid() and owner.host == socket.gethostname():
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    def __enter__(self) -> FileLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def lock_folder(
    folder: str | os.PathLike[str],
    what: str = "folder",
    *,
    force: bool = False,
    wait_s: float = 0.0,
) -> FileLock:
    """The lock of a folder (``<folder>/.vinelpr.lock``; the folder is created on acquire)."""
    target = Path(folder)
    return FileLock(target / LOCK_NAME, f"{what} {target}", force=force, wait_s=wait_s)


def lock_file(
    path: str | os.PathLike[str], what: str = "file", *, force: bool = False, wait_s: float = 0.0
) -> FileLock:
    """The lock of a file (``.<name>.lock`` beside it)."""
    target = Path(path)
    return FileLock(
        target.with_name(f".{target.name}.lock"), f"{what} {target}", force=force, wait_s=wait_s
    )


@contextlib.contextmanager
def held(*locks: FileLock) -> Iterator[None]:
    """Hold several locks (taken in order, released in reverse)."""
    with contextlib.ExitStack() as stack:
        for lock in locks:
            stack.enter_context(lock)
        yield
