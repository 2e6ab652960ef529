"""``load_dataset``: detect a folder's layout and read it into a Manifest."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal, overload

from vinelpr.datasets.layouts import LAYOUT_NAMES, detect, get_layout
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.report import LoadReport
from vinelpr.errors import DatasetError

#: A manifest CSV file written by ``Manifest.to_csv`` also loads (``layout="manifest"``).
MANIFEST = "manifest"
LAYOUTS: tuple[str, ...] = (*LAYOUT_NAMES, MANIFEST)


def detect_layout(root: str | os.PathLike[str]) -> str:
    """Name the layout of ``root`` (one of :data:`LAYOUTS`); raises DatasetError if none fits.

    ``tempo_vine``: a ``vmd/`` folder (or ``root`` is one); ``blt``: a ``blt/``
    folder (or ``root`` is one); ``generic``: a sequence folder with a pose file (or a
    folder of them); ``manifest``: a manifest CSV file written by ``Manifest.to_csv``.
    """
    path = Path(root)
    if not path.exists():
        raise DatasetError(f"dataset root {path} does not exist")
    if path.is_file():
        if path.suffix.lower() == ".csv":
            return MANIFEST
        raise DatasetError(f"{path} is a file; expected a dataset folder or a manifest .csv")
    if not any(p for p in path.iterdir() if not p.name.startswith(".")):
        raise DatasetError(f"dataset folder {path} is empty")
    return detect(path).name


@overload
def load_dataset(
    root: str | os.PathLike[str],
    layout: str = ...,
    *,
    return_report: Literal[False] = ...,
    warn: bool = ...,
    **options: Any,
) -> Manifest: ...
@overload
def load_dataset(
    root: str | os.PathLike[str],
    layout: str = ...,
    *,
    return_report: Literal[True],
    warn: bool = ...,
    **options: Any,
) -> tuple[Manifest, LoadReport]: ...
def load_dataset(
    root: str | os.PathLike[str],
    layout: str = "auto",
    *,
    return_report: bool = False,
    warn: bool = True,
    **options: Any,
) -> Manifest | tuple[Manifest, LoadReport]:
    """Read a dataset folder (or a manifest CSV) into a Manifest.

    ``layout`` is ``"auto"`` or one of :data:`LAYOUTS`. ``options`` go to the layout's
    reader (its ``read_options``): ``max_gap``/``zone``/``allow_mixed_zones``/
    ``max_speed`` (TEMPO-VINE, BLT), ``status_convention`` (BLT),
    ``scans``/``poses``/``times``/``plane``/``sensor``/``max_gap`` (generic).
    With ``return_report=True`` the result is ``(manifest, report)``. When
    ``warn`` is True, everything skipped is also emitted as a DatasetWarning.
    Raises DatasetError for a missing root, an empty folder, an unknown layout or
    a dataset with no usable scan.
    """
    if layout == "auto":
        layout = detect_layout(root)
    if layout == MANIFEST:
        if options:
            raise DatasetError(f"options {sorted(options)} do not apply to a manifest CSV")
        manifest, report = Manifest.from_csv(root), LoadReport(root=str(root), layout=layout)
    else:
        reader = get_layout(layout)
        layout = reader.name
        if not Path(root).exists():
            raise DatasetError(f"dataset root {root} does not exist")
        unknown = sorted(set(options) - set(reader.read_options))
        if unknown:
            accepted = list(reader.read_options)
            raise DatasetError(
                f"options {unknown} do not apply to layout {layout!r}; use {accepted}"
            )
        manifest, report = reader.read(root, **options)
    if warn:
        report.warn(stacklevel=3)
    return (manifest, report) if return_report else manifest
