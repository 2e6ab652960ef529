"""Facts about the running system: package versions, threads and compute devices."""

from __future__ import annotations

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
