"""Listing and writing timestamped scan files in a folder (shared by the layouts)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from vinelpr.datasets.report import NON_INTEGER_SCAN, SCAN_IS_FOLDER, UNSUPPORTED_FILE, LoadReport
from vinelpr.errors import DatasetError
from vinelpr.io.clouds import READ_EXTENSIONS, write_cloud

#: File extensions vinelpr.io.read_cloud reads.
SCAN_EXTENSIONS: tuple[str, ...] = READ_EXTENSIONS
_INTEGER = re.compile(r"^\d+$")
#: Scan formats the layout writers produce: CSV text (the export format of TEMPO-VINE
#: and BLT) or a compact deflated .npz (see :func:`vinelpr.io.write_cloud`).
SCAN_FORMATS: tuple[str, ...] = ("csv", "npz")


def write_scan_as(folder: Path, timestamp_ns: int, points: np.ndarray, scan_format: str) -> Path:
    """Write ``<folder>/<timestamp_ns>.<csv|npz>`` atomically; returns its path."""
    if scan_format not in SCAN_FORMATS:
        raise DatasetError(f"unknown scan format {scan_format!r}; use one of {SCAN_FORMATS}")
    path = Path(folder) / f"{int(timestamp_ns)}.{scan_format}"
    return write_cloud(path, points, compact=scan_format == "npz")


def _visible_files(
    folder: Path, report: LoadReport | None = None, root: Path | None = None
) -> list[os.DirEntry[str]]:
    """Visible files of ``folder``; folders named like scans (``123.csv/``) are counted in
    ``report`` rather than passed over in silence."""
    files = []
    with os.scandir(folder) as entries:
        for entry in entries:
            if entry.name.startswith("."):
                continue
            if entry.is_file():
                files.append(entry)
            elif report is not None and os.path.splitext(entry.name)[1].lower() in SCAN_EXTENSIONS:
                shown = os.path.relpath(entry.path, root) if root is not None else entry.path
                report.skip(SCAN_IS_FOLDER, shown)
    return files


def list_timestamped_scans(
    folder: Path, report: LoadReport, root: Path | None = None
) -> tuple[np.ndarray, list[str]]:
    """Scans named ``<integer ns>.<ext>`` in ``folder``, sorted by timestamp.

    Hidden files (e.g. partial atomic writes) are ignored; other files are skipped
    and counted in ``report`` (non-integer names, unsupported extensions).
    """
    stamps: list[int] = []
    paths: list[str] = []
    for entry in _visible_files(folder, report, root):
        stem, ext = os.path.splitext(entry.name)
        shown = os.path.relpath(entry.path, root) if root is not None else entry.path
        if ext.lower() not in SCAN_EXTENSIONS:
            report.skip(UNSUPPORTED_FILE, shown)
        elif not _INTEGER.match(stem):
            report.skip(NON_INTEGER_SCAN, shown)
        else:
            stamps.append(int(stem))
            paths.append(os.path.abspath(entry.path))
    timestamps = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(timestamps, kind="stable")
    return timestamps[order], [paths[i] for i in order]


def list_cloud_files(folder: Path, report: LoadReport | None = None) -> list[Path]:
    """Readable cloud files in ``folder`` in sequence order (folders named like scans are
    counted in ``report``).

    Names whose stems are all integers sort numerically, otherwise by name.
    """
    files = [
        Path(e.path)
        for e in _visible_files(folder, report)
        if os.path.splitext(e.name)[1].lower() in SCAN_EXTENSIONS
    ]
    if files and all(_INTEGER.match(p.stem) for p in files):
        return sorted(files, key=lambda p: (int(p.stem), p.name))
    return sorted(files, key=lambda p: p.name)
