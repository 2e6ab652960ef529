"""``load_dataset``: detect a folder's layout and read it into a Manifest."""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Any, Literal, overload

from vinelpr.datasets import blt, generic, tempo_vine
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.report import LoadReport
from vinelpr.errors import DatasetError

LAYOUTS: tuple[str, ...] = ("tempo_vine", "blt", "generic", "manifest")


def detect_layout(root: str | os.PathLike[str]) -> str:
    """Name the layout of ``root`` (one of :data:`LAYOUTS`); raises DatasetError if none fits.

    ``tempo_vine``: a ``vmd/`` folder (or ``root`` is one); ``blt``: a ``blt/``
    folder (or ``root`` is one); ``generic``: a sequence folder with a pose file;
    ``manifest``: a manifest CSV file written by ``Manifest.to_csv``.
    """
    path = Path(root)
    if not path.exists():
        raise DatasetError(f"dataset root {path} does not exist")
    if path.is_file():
        if path.suffix.lower() == ".csv":
            return "manifest"
        raise DatasetError(f"{path} is a file; expected a dataset folder or a manifest .csv")
    if not any(p for p in path.iterdir() if not p.name.startswith(".")):
        raise DatasetError(f"dataset folder {path} is empty")
    if tempo_vine.find_vmd(path) is not None:
        return "tempo_vine"
    if blt.find_blt(path) is not None:
        return "blt"
    if generic.find_pose_file(path) is not None:
        return "generic"
    raise DatasetError(
        f"unknown dataset layout in {path}: expected vmd/ (TEMPO-VINE export), blt/ (BLT export) "
        f"or a sequence folder with scans and {' or '.join(generic.POSE_FILES)}"
    )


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

    ``layout`` is ``"auto"`` or one of :data:`LAYOUTS` (``-`` may replace ``_``,
    as in ``"tempo-vine"``). ``options`` go to the
    layout's reader: ``max_gap``/``zone`` (TEMPO-VINE, BLT), ``status_convention``
    (BLT), ``scans``/``poses``/``times``/``plane``/``sensor``/``max_gap`` (generic).
    With ``return_report=True`` the result is ``(manifest, report)``. When
    ``warn`` is True, everything skipped is also emitted as a DatasetWarning.
    Raises DatasetError for a missing root, an empty folder, an unknown layout or
    a dataset with no usable scan.
    """
    layout = layout.replace("-", "_")  # "tempo-vine" (CLI/config spelling) == "tempo_vine"
    if layout == "auto":
        layout = detect_layout(root)
    elif layout not in LAYOUTS:
        raise DatasetError(f"unknown layout {layout!r}; expected 'auto' or one of {LAYOUTS}")
    elif not Path(root).exists():
        raise DatasetError(f"dataset root {root} does not exist")
    if layout == "manifest":
        if options:
            raise DatasetError(f"options {sorted(options)} do not apply to a manifest CSV")
        manifest, report = Manifest.from_csv(root), LoadReport(root=str(root), layout=layout)
    else:
        reader = {
            "tempo_vine": tempo_vine.read_tempo_vine,
            "blt": blt.read_blt,
            "generic": generic.read_generic,
        }[layout]
        accepted = [
            name
            for name, parameter in inspect.signature(reader).parameters.items()
            if parameter.kind is inspect.Parameter.KEYWORD_ONLY
        ]
        unknown = sorted(set(options) - set(accepted))
        if unknown:
            raise DatasetError(
                f"options {unknown} do not apply to layout {layout!r}; use {accepted}"
            )
        manifest, report = reader(root, **options)
    if warn:
        report.warn(stacklevel=3)
    return (manifest, report) if return_report else manifest
