"""Small helpers shared by several modules: atomic file writes, checked text reads,
output checks and thread control."""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

from vinelpr.errors import OutputError, VinelprError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The temporary file lives in the same directory, so the final ``os.replace`` is
    atomic: readers see either the old file or the complete new one, never a
    partial write. On an exception the temporary file is removed and ``path`` is
    left untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates the file private (0600); give it the usual umask-based mode.
        os.chmod(tmp, 0o666 & ~_current_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_all(handle: BinaryIO, data: bytes) -> None:
    """Write every byte of ``data`` to an open file (one place for every atomic write)."""
    handle.write(data)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    A failed write (a full disk) leaves ``path`` as it was and raises ``OSError`` naming
    ``path``.
    """
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as handle:
                _write_all(handle, data)
                handle.flush()
                os.fsync(handle.fileno())
    except OSError as exc:
        if exc.filename is None or ".tmp" in str(exc.filename):
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    return Path(path)


def read_text_file(
    path: str | os.PathLike[str],
    what: str,
    error: type[Exception] = VinelprError,
    encoding: str = "utf-8",
) -> str:
    """The text of ``path``; a missing or unreadable file and bytes that are not
    ``encoding`` text raise ``error`` naming ``what`` the file is and the file."""
    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise error(f"cannot read {what} {file}: {exc.strerror or exc}") from None
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise error(
            f"{what} {file} is not {encoding.upper().replace('-SIG', '')} text (byte "
            f"0x{data[exc.start]:02x} on line {line}); save it as UTF-8"
        ) from None


def check_writable(path: str | os.PathLike[str], what: str = "output") -> Path:
    """Make sure ``path`` can be written before any long work starts.

    Its folder is created when missing; a file (not a folder) named ``path`` may be
    replaced. Raises :class:`OutputError` for a path that is a folder, a folder that
    cannot be created (a file in the way) or one that cannot be written to.
    """
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{what} {target} is a folder; give a file name")
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(
            f"cannot write {what} {target}: {exc.strerror or exc}"
            + (f" ({exc.filename})" if exc.filename else "")
            + "; choose another output path"
        ) from None
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def set_num_threads(num_threads: int | None) -> int:
    """Set the intra-op thread count of torch (when imported) and return it.

    ``None`` or a value below 1 keeps torch's current setting.
    """
    import torch

    if num_threads is not None and num_threads >= 1:
        torch.set_num_threads(int(num_threads))
    return torch.get_num_threads()


def best_of_ms(function: Callable[[], object], repeats: int = 3, warmup: bool = True) -> float:
    """The fastest of ``repeats`` timed calls of ``function`` (after one untimed warm-up
    call unless ``warmup`` is False), in milliseconds."""
    if warmup:
        function()
    samples = []
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        function()
        samples.append((time.perf_counter() - start) * 1e3)
    return min(samples)


def file_stamp(path: str | os.PathLike[str]) -> str:
    """``name:size:mtime_ns`` of a file: changes whenever the file is rewritten."""
    file = Path(path)
    stat = file.stat()
    return f"{file.name}:{stat.st_size}:{stat.st_mtime_ns}"
