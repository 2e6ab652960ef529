"""Facts about the running system and the process-wide malloc setting."""

from __future__ import annotations

import platform
import subprocess
import sys
import textwrap

import pytest

from vinelpr import system

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

#: A process that allocates, touches and frees three 20 MB blocks ten times and prints the
#: page faults of the last five rounds (after ``keep_freed_memory`` when asked).
_ROUNDS = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    from vinelpr.system import keep_freed_memory
    kept = keep_freed_memory() if sys.argv[1] == "kept" else None
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for r in range(10):
        if r == 5:
            start = faults()
        blocks = [np.ones(5 << 20, dtype=np.float32) for _ in range(3)]
        del blocks
    print(kept, faults() - start)
    """
)


def _rounds(mode: str) -> tuple[str, int]:
    out = subprocess.run(
        [sys.executable, "-c", _ROUNDS, mode], check=True, capture_output=True, text=True
    ).stdout.split()
    return out[0], int(out[1])


@pytest.mark.skipif(not GLIBC, reason="glibc's malloc only")
def test_kept_memory_is_reused_without_page_faults() -> None:
    """After keep_freed_memory, blocks freed and allocated again come back from the heap:
    about 15,000 pages touched per round, next to no page faults."""
    kept, faults = _rounds("kept")
    assert kept == "True"
    assert faults < 500, faults


def test_the_environments_malloc_tunables_win(monkeypatch: pytest.MonkeyPatch) -> None:
    """With glibc's own MALLOC_*_ variables set, nothing is changed."""
    monkeypatch.setattr(system._Allocator, "kept", None)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert system.keep_freed_memory() is False
    assert system.keep_freed_memory() is False  # decided once


def test_other_c_libraries_are_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(system._Allocator, "kept", None)
    monkeypatch.setattr(system.platform, "libc_ver", lambda: ("musl", "1.2"))
    assert system.keep_freed_memory() is False


def test_system_info_names_versions_and_devices() -> None:
    info = system.system_info()
    assert info["vinelpr"] and info["torch"] and info["cpu cores"].isdigit()
    assert info["default device"] in ("cpu", "cuda")
