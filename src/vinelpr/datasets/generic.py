"""Generic sequences: a folder of scans plus a pose file.

A sequence folder holds scans in any format ``vinelpr.io.read_cloud`` reads and one
of two pose files:

- KITTI poses (``poses.txt``; for the KITTI odometry layout also
  ``<sequences>/../poses/<name>.txt``): one row of 12 numbers (a 3x4 matrix, row
  major) per scan, matched to the scans in sorted order by index. The position is
  taken from the translation column: ``plane="xy"`` (default) uses ``(t_x, t_y)``,
  ``plane="xz"`` uses ``(t_x, t_z)`` — choose ``"xz"`` for KITTI's own camera
  poses, whose ground plane is x-z.
- A CSV (``poses.csv``) of ``timestamp,x,y[,z]`` (header optional): each scan gets
  the position at its timestamp, interpolated as for GPS (see ``vinelpr.datasets.gps``),
  and scans farther than ``max_gap`` from every pose are skipped and counted.

Scan times come from ``times.txt`` (seconds, one line per scan in sorted order)
when present; else, for CSV poses, from integer-nanosecond file names; else (KITTI
poses) the scans are assumed 0.1 s apart. CSV pose times are nanoseconds when the
header says so (``timestamp_ns``, ``[ns]``), seconds when it says ``[s]`` or ``sec``,
otherwise nanoseconds if all values are integers of magnitude >= 1e12, else seconds.

Positions are local metric coordinates: ``zone`` is "" and ``gps_status`` is -1.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from vinelpr.datasets.gps import DEFAULT_MAX_GAP_S, associate
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.report import SCAN_WITHOUT_POSE, LoadReport
from vinelpr.datasets.scanfiles import SCAN_EXTENSIONS, list_cloud_files
from vinelpr.errors import DatasetError
from vinelpr.utils import read_text_file

LAYOUT = "generic"
POSE_FILES: tuple[str, ...] = ("poses.txt", "poses.csv")
TIMES_FILE = "times.txt"
KITTI_SCAN_PERIOD_NS = 100_000_000
_PREFERRED_SCAN_DIRS = ("velodyne", "scans", "clouds", "pointclouds", "lidar")
_NS_HINT = re.compile(r"(^|[^a-z])(ns|nsec|nanosec\w*)([^a-z]|$)")
_S_HINT = re.compile(r"(^|[^a-z])(s|sec|secs|seconds?)([^a-z]|$)")


def find_pose_file(root: Path) -> Path | None:
    """The pose file of a sequence folder, or None."""
    for name in POSE_FILES:
        if (root / name).is_file():
            return root / name
    kitti = root.parent.parent / "poses" / f"{root.name}.txt"
    if root.parent.name == "sequences" and kitti.is_file():
        return kitti
    return None


def _has_clouds(folder: Path) -> bool:
    return any(
        p.suffix.lower() in SCAN_EXTENSIONS and p.is_file() and not p.name.startswith(".")
        for p in folder.iterdir()
    )


def find_scan_folder(root: Path) -> Path:
    """The scan folder of a sequence: ``root`` itself if it holds clouds, else its one
    subfolder with clouds (``velodyne``/``scans``/... preferred). Raises DatasetError."""
    candidates = [p for p in sorted(root.iterdir()) if p.is_dir() and not p.name.startswith(".")]
    with_clouds = [p for p in candidates if _has_clouds(p)]
    for name in _PREFERRED_SCAN_DIRS:
        for folder in with_clouds:
            if folder.name == name:
                return folder
    if len(with_clouds) == 1:
        return with_clouds[0]
    if not with_clouds and _has_clouds(root):
        return root
    if not with_clouds:
        raise DatasetError(
            f"no scan files ({', '.join(SCAN_EXTENSIONS)}) in {root} or its subfolders"
        )
    raise DatasetError(
        f"several scan folders in {root} ({[p.name for p in with_clouds]}); pass scans= to choose"
    )


def _numeric_rows(path: Path, lines: list[str]) -> np.ndarray:
    rows = [re.split(r"[,\s]+", line.strip()) for line in lines]
    widths = {len(row) for row in rows}
    if len(widths) != 1:
        raise DatasetError(
            f"pose file {path}: rows have different numbers of values {sorted(widths)}"
        )
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError as exc:
        raise DatasetError(f"pose file {path}: non-numeric value ({exc})") from exc


def _time_unit(header_name: str, values: np.ndarray) -> str:
    name = header_name.strip().lower()
    if _NS_HINT.search(name):
        return "ns"
    if _S_HINT.search(name):
        return "s"
    integral = np.all(values == np.round(values))
    return "ns" if integral and np.abs(values).max(initial=0.0) >= 1e12 else "s"


def read_pose_file(path: Path, plane: str = "xy") -> tuple[str, np.ndarray, np.ndarray | None]:
    """Read poses: returns (kind, xy (M, 2), timestamps_ns or None).

    ``kind`` is ``"kitti"`` (no timestamps) or ``"csv"``.
    """
    if plane not in ("xy", "xz"):
        raise DatasetError(f"plane must be 'xy' or 'xz', got {plane!r}")
    text = read_text_file(path, "pose file", DatasetError)
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise DatasetError(f"pose file {path} is empty")
    header: list[str] | None = None
    if re.search(r"[A-DF-Za-df-z_#]", lines[0]):  # letters other than an exponent's e
        header = [h.strip() for h in lines[0].split(",")]
        lines = lines[1:]
        if not lines:
            raise DatasetError(f"pose file {path} has a header but no poses")
    values = _numeric_rows(path, lines)
    if header is None and values.shape[1] == 12:
        column = 7 if plane == "xy" else 11
        return "kitti", values[:, [3, column]].copy(), None
    if header is not None:
        names = [h.lstrip("#").strip().lower() for h in header]
        if len(names) != values.shape[1]:
            raise DatasetError(
                f"pose file {path}: header has {len(names)} names, rows {values.shape[1]}"
            )
        plain = [re.sub(r"[\[(].*?[\])]|_ns$|_s$", "", n).strip() for n in names]
        try:
            t_col = next(i for i, n in enumerate(plain) if n in ("timestamp", "time", "t", "stamp"))
            x_col, y_col = plain.index("x"), plain.index("y" if plane == "xy" else "z")
        except (StopIteration, ValueError):
            raise DatasetError(
                f"pose file {path}: header {header} needs timestamp, x and {plane[1]} columns"
            ) from None
        unit_name = header[t_col]
    elif values.shape[1] in (3, 4):
        t_col, x_col, unit_name = 0, 1, ""
        y_col = 2 if plane == "xy" else 3
        if y_col >= values.shape[1]:
            raise DatasetError(f"pose file {path}: plane='xz' needs a z column")
    else:
        raise DatasetError(
            f"pose file {path}: expected 12 values per row (KITTI) or timestamp,x,y[,z]; "
            f"got {values.shape[1]}"
        )
    raw_t = values[:, t_col]
    scale = 1.0 if _time_unit(unit_name, raw_t) == "ns" else 1e9
    stamps = np.round(raw_t * scale).astype(np.int64)
    order = np.argsort(stamps, kind="stable")
    stamps, xy = stamps[order], values[order][:, [x_col, y_col]]
    if np.any(np.diff(stamps) <= 0):
        raise DatasetError(f"pose file {path}: repeated timestamps")
    return "csv", xy, stamps


def _read_times(path: Path, count: int) -> np.ndarray:
    text = read_text_file(path, "scan times", DatasetError)
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError as exc:
        raise DatasetError(f"cannot read scan times {path}: {exc}") from exc
    if len(values) != count:
        raise DatasetError(f"{path} has {len(values)} times for {count} scans")
    return np.round(values * 1e9).astype(np.int64)


def read_generic(
    root: str | os.PathLike[str],
    *,
    scans: str | os.PathLike[str] | None = None,
    poses: str | os.PathLike[str] | None = None,
    times: str | os.PathLike[str] | None = None,
    plane: str = "xy",
    sensor: str | None = None,
    max_gap: float = DEFAULT_MAX_GAP_S,
) -> tuple[Manifest, LoadReport]:
    """Read a generic sequence (see the module docstring) into a Manifest.

    ``scans``, ``poses`` and ``times`` default to what is found in ``root``
    (relative paths are taken relative to ``root``). ``sensor`` defaults to the
    scan folder's name (``lidar`` when the scans sit in ``root``).
    """
    root = Path(root).absolute()
    if not root.is_dir():
        raise DatasetError(f"sequence folder {root} does not exist")
    report = LoadReport(root=str(root), layout=LAYOUT)
    scan_dir = root / scans if scans is not None else find_scan_folder(root)
    if not scan_dir.is_dir():
        raise DatasetError(f"scan folder {scan_dir} does not exist")
    pose_file = root / poses if poses is not None else find_pose_file(root)
    if pose_file is None:
        raise DatasetError(f"no pose file in {root} (expected one of {POSE_FILES}); pass poses=")
    times_file = root / times if times is not None else root / TIMES_FILE
    if times is not None and not times_file.is_file():
        raise DatasetError(f"scan times file {times_file} does not exist")

    files = list_cloud_files(scan_dir, report)
    if not files:
        raise DatasetError(f"no scan files ({', '.join(SCAN_EXTENSIONS)}) in {scan_dir}")
    kind, pose_xy, pose_times = read_pose_file(pose_file, plane)
    stamps: np.ndarray | None = (
        _read_times(times_file, len(files)) if times_file.is_file() else None
    )

    if kind == "kitti":
        if len(pose_xy) != len(files):
            raise DatasetError(
                f"{pose_file} has {len(pose_xy)} poses for {len(files)} scans in {scan_dir}"
            )
        if stamps is None:
            stamps = np.arange(len(files), dtype=np.int64) * KITTI_SCAN_PERIOD_NS
        xy, keep = pose_xy, np.arange(len(files))
    else:
        if stamps is None:
            if not all(p.stem.isdigit() for p in files):
                raise DatasetError(
                    f"scans in {scan_dir} need times: add {TIMES_FILE} (seconds) or name them "
                    "<timestamp_ns>.<ext>"
                )
            stamps = np.array([int(p.stem) for p in files], dtype=np.int64)
        assert pose_times is not None
        match = associate(stamps, pose_times, pose_xy, np.full(len(pose_xy), -1), max_gap)
        missing = int(np.count_nonzero(~match.valid))
        report.skip(SCAN_WITHOUT_POSE, os.path.relpath(scan_dir, root), missing)
        keep = np.flatnonzero(match.valid)
        xy = match.xy
    if len(keep) == 0:
        raise DatasetError(f"no scan of {scan_dir} has a pose within {max_gap} s:\n{report}")
    paths = np.array([str(p) for p in files], dtype=np.str_)
    manifest = Manifest(
        dataset=LAYOUT,
        site="",
        campaign="",
        date="",
        stage="",
        run=root.name,
        sensor=sensor or ("lidar" if scan_dir == root else scan_dir.name),
        timestamp=stamps[keep],
        path=paths[keep],
        easting=xy[keep, 0],
        northing=xy[keep, 1],
        zone="",
        gps_status=-1,
    )
    return manifest, report
