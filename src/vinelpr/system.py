"""Facts about the running system (package versions, threads and compute devices) and
the process-wide setting of its memory allocator."""

from __future__ import annotations

import ctypes
import importlib
import os
import platform
from importlib.metadata import PackageNotFoundError, version

from vinelpr import __version__

OPTIONAL_PACKAGES = ("faiss-cpu", "embreex", "rosbags", "pyproj", "spconv", "matplotlib")


def _package_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def system_info() -> dict[str, str]:
    """Versions of vinelpr and its dependencies, torch threads and devices, as strings."""
    import numpy
    import torch

    info = {
        "vinelpr": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "scipy": _package_version("scipy"),
    }
    for name in OPTIONAL_PACKAGES:
        info[name] = _package_version(name)
    info["cpu cores"] = str(os.cpu_count())
    info["torch threads"] = str(torch.get_num_threads())
    info["torch interop threads"] = str(torch.get_num_interop_threads())
    if torch.cuda.is_available():
        names = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
        info["cuda"] = f"{torch.version.cuda} ({', '.join(names)})"
    else:
        info["cuda"] = "not available"
    mps = getattr(torch.backends, "mps", None)
    info["mps"] = "available" if mps is not None and mps.is_available() else "not available"
    info["default device"] = "cuda" if torch.cuda.is_available() else "cpu"
    return info


def module_available(name: str) -> bool:
    """True when ``import name`` works."""
    try:
        importlib.import_module(name)
    except ImportError:
        return False
    return True


#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Blocks up to this size come from the heap (glibc's largest mmap threshold on 64 bits).
MMAP_THRESHOLD_BYTES = 32 << 20
#: Free memory at the top of the heap kept for reuse before it goes back to the system.
TRIM_THRESHOLD_BYTES = 1 << 30
_MALLOC_VARIABLES = (
    "MALLOC_TRIM_THRESHOLD_",
    "MALLOC_MMAP_THRESHOLD_",
    "MALLOC_TOP_PAD_",
    "MALLOC_MMAP_MAX_",
)


class _Allocator:
    kept: bool | None = None  # None: not asked yet


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to keep the memory a training step frees for the next step
    (blocks up to :data:`MMAP_THRESHOLD_BYTES` from the heap, and up to
    :data:`TRIM_THRESHOLD_BYTES` of free heap kept) instead of handing it back to the
    system and faulting it in again. Its default adapts both thresholds and, on a
    full-size forward+backward of 10k voxels, took about 20,000 page faults per step
    (none after this call). Process-wide and for the rest of the process; the
    ``vinelpr`` command calls it at start. Does nothing, and returns False, on other C
    libraries or when the environment sets glibc's own ``MALLOC_*_`` tunables (they
    win); True once applied."""
    if _Allocator.kept is not None:
        return _Allocator.kept
    _Allocator.kept = False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    if any(name in os.environ for name in _MALLOC_VARIABLES):
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    applied = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    applied = mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1 and applied
    _Allocator.kept = applied
    return applied
