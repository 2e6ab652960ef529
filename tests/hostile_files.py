"""Builders of hostile files for the tests: zip archives written byte by byte, deflate
bombs that cost nothing to make, lock files of other processes."""

from __future__ import annotations

import io
import json
import socket
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Member:
    """One zip member as it is stored: its name, method, CRC, declared size and bytes."""

    name: str
    data: bytes  # the stored (possibly compressed) bytes
    size: int  # the uncompressed size declared in the headers
    crc: int
    method: int = 0  # 0 stored, 8 deflated

    @classmethod
    def stored(cls, name: str, data: bytes) -> Member:
        return cls(name, data, len(data), zlib.crc32(data))


def zip_bytes(members: list[Member]) -> bytes:
    """A zip archive of ``members`` exactly as given (no check of sizes or CRCs)."""
    out = io.BytesIO()
    central = []
    for m in members:
        offset = out.tell()
        name = m.name.encode()
        fields = (20, 0, m.method, 0, 0x21, m.crc, len(m.data), m.size, len(name), 0)
        out.write(b"PK\x03\x04" + struct.pack("<HHHHHLLLHH", *fields) + name + m.data)
        central.append(
            b"PK\x01\x02"
            + struct.pack("<HHHHHHLLLHHHHHLL", 20, *fields[:-1], 0, 0, 0, 0, 0, offset)
            + name
        )
    start = out.tell()
    directory = b"".join(central)
    out.write(directory)
    end = struct.pack("<HHHHLLH", 0, 0, len(members), len(members), len(directory), start, 0)
    out.write(b"PK\x05\x06" + end)
    return out.getvalue()


def npy_header(shape: tuple[int, ...], descr: str = "<f4") -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {"descr": descr, "fortran_order": False, "shape": shape}
    )
    return buffer.getvalue()


def deflated_zeros(prefix: bytes, size: int) -> bytes:
    """A raw deflate stream of ``prefix`` then zeros up to ``size`` bytes (a multiple of
    1 MiB). After a full flush the compressor forgets everything, so each further
    megabyte of zeros compresses to the same bytes: the stream is built by repetition."""
    chunk = 1 << 20
    assert size % chunk == 0 and len(prefix) < chunk
    packer = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = packer.compress(prefix + bytes(chunk - len(prefix))) + packer.flush(zlib.Z_FULL_FLUSH)
    block = packer.compress(bytes(chunk)) + packer.flush(zlib.Z_FULL_FLUSH)
    return first + block * (size // chunk - 1) + packer.flush()


def bomb_member(name: str, size: int, declared: int | None = None) -> Member:
    """An ``.npy`` member of zeros inflating to ``size`` bytes (header included); its zip
    headers declare ``declared`` bytes (default: the truth)."""
    head = npy_header(((size - 128) // 16, 4))
    assert len(head) == 128
    return Member(name, deflated_zeros(head, size), declared or size, 0, method=8)


def live_process() -> subprocess.Popen:
    """A process that stays alive until killed (it holds locks in the tests)."""
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])


def dead_pid() -> int:
    """The pid of a process that has exited."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def write_lock(path: Path, pid: int, command: str = "vinelpr train") -> Path:
    """A lock file as another vinelpr process would have written it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    owner = {"pid": pid, "host": socket.gethostname(), "started": "2025-06-25T10:00:00"}
    path.write_text(json.dumps({**owner, "command": command}))
    return path
