"""Dataset layouts: one registry of the folder layouts vinelpr reads and writes.

Everything that needs to know where a dataset keeps its files asks the registry:
``load_dataset``, ``DataConfig.layout`` and the CLI's ``--layout`` choices, the
simulator's writer, ``vinelpr fuse``, ``vinelpr localize`` and the bag importer.

A new layout is one module with a :class:`~vinelpr.datasets.layouts.base.Layout`
subclass plus one line in :data:`LAYOUTS`.
"""

from __future__ import annotations

import os
from pathlib import Path

from vinelpr.datasets.layouts.base import GpsFixes, GpsLayout, Layout, RunFolder, RunId
from vinelpr.datasets.layouts.blt import BltLayout
from vinelpr.datasets.layouts.generic import GenericLayout
from vinelpr.datasets.layouts.tempo_vine import TempoVineLayout
from vinelpr.errors import DatasetError

__all__ = [
    "LAYOUTS",
    "LAYOUT_NAMES",
    "GpsFixes",
    "GpsLayout",
    "Layout",
    "RunFolder",
    "RunId",
    "detect",
    "get_layout",
    "layout_of",
]

#: The registry, in detection order: name -> layout.
LAYOUTS: dict[str, Layout] = {
    layout.name: layout for layout in (TempoVineLayout(), BltLayout(), GenericLayout())
}
#: Registered names (the one spelling used by configs, the CLI and the Manifest).
LAYOUT_NAMES: tuple[str, ...] = tuple(LAYOUTS)
#: Older spellings still read from saved configurations.
_ALIASES = {"tempo-vine": "tempo_vine"}


def get_layout(name: str) -> Layout:
    """The layout registered as ``name``; raises DatasetError listing the known ones."""
    key = _ALIASES.get(name, name)
    if key not in LAYOUTS:
        raise DatasetError(f"unknown layout {name!r}; expected one of {LAYOUT_NAMES}")
    return LAYOUTS[key]


def canonical_name(name: str) -> str:
    """``name`` in its one spelling (``tempo-vine`` -> ``tempo_vine``); raises when unknown."""
    if name == "auto":
        return name
    return get_layout(name).name


def detect(root: str | os.PathLike[str]) -> Layout:
    """The layout of the dataset folder ``root``; raises DatasetError if none fits."""
    path = Path(root)
    for layout in LAYOUTS.values():
        if layout.detect(path):
            return layout
    expected = "; ".join(f"{layout.signature} ({layout.title})" for layout in LAYOUTS.values())
    raise DatasetError(f"unknown dataset layout in {path}: expected {expected}")


def layout_of(root: str | os.PathLike[str], name: str = "auto") -> Layout:
    """``get_layout(name)``, or the detected layout of ``root`` for ``"auto"``."""
    return detect(root) if name == "auto" else get_layout(name)
