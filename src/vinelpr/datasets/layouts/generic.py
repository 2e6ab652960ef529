"""Generic sequences: folders of scans plus a pose file, as SLAM and odometry tools leave them.

A *sequence* folder holds scans in any format ``vinelpr.io.read_cloud`` reads and a
pose file. The dataset root is one sequence, or a folder whose subfolders (or whose
``sequences/`` subfolders, as in KITTI odometry) are sequences; each sequence is one
run, ``RunId("", "", <folder name>)``.

Pose files, first found wins (``poses=`` names another):

- ``poses.txt``, ``optimized_poses.txt`` or KITTI's ``<sequences>/../poses/<name>.txt``:
  one row of 12 numbers (a 3x4 matrix, row major) per scan, matched to the scans in
  sorted order by index (FAST-LIO / LIO-SAM keyframe folders, KITTI). The position is
  the translation: ``plane="xy"`` (default) uses ``(t_x, t_y)``, ``plane="xz"`` uses
  ``(t_x, t_z)`` — choose ``"xz"`` for KITTI's own camera poses, whose ground is x-z.
- ``poses.csv``: ``timestamp,x,y[,z]`` (header optional). Each scan gets the position
  at its timestamp, interpolated as for GPS (see ``vinelpr.datasets.gps``); scans
  farther than ``max_gap`` from every pose are skipped and counted.

Scan folders: ``Scans/``, ``scans/``, ``velodyne/``, ``clouds/``, ``pointclouds/``,
``keyframes/``, ``lidar/`` or a folder named after a sensor (``livox``, ``velodyne``,
``ouster``, ``fused``); else the one subfolder with clouds, else the sequence folder
itself (``scans=`` names another). Several sensor-named folders make a multi-sensor
sequence (e.g. ``livox/`` + ``velodyne/``, which ``vinelpr fuse`` can fuse). The sensor
is named after the data: a sensor-named folder gives that name, any other folder
``lidar`` (``sensor=`` overrides).

Scan times come from ``times.txt`` (seconds, one line per scan in sorted order) when
present; else from integer-nanosecond file names; else (KITTI poses only) the scans
are assumed 0.1 s apart. CSV pose times are nanoseconds when the header says so
(``timestamp_ns``, ``[ns]``), seconds when it says ``[s]`` or ``sec``, otherwise
nanoseconds if all values are integers of magnitude >= 1e12, else seconds.

Positions are local metric coordinates (metres): ``zone`` is "" and ``gps_status`` -1.
Each sequence has its own frame (SLAM starts every run at its own origin), so positions
of different sequences are never compared, unless ``shared_frame=True`` says their
poses share one frame (aligned to one map, or GNSS-referenced): then ``site`` is the
dataset folder's name for all of them, and cross-sequence training and evaluation work.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from vinelpr.datasets.gps import DEFAULT_MAX_GAP_S, associate
from vinelpr.datasets.layouts.base import GpsFixes, Layout, RunFolder, RunId, subfolders
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.report import SCAN_WITHOUT_POSE, LoadReport
from vinelpr.datasets.scanfiles import SCAN_EXTENSIONS, list_cloud_files
from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text, read_text_file

__all__ = [
    "POSE_FILES",
    "SENSOR_FOLDER_NAMES",
    "GenericLayout",
    "find_pose_file",
    "find_scan_folders",
    "read_pose_file",
    "write_poses_csv",
]

#: Pose files a sequence folder may hold, in the order they are looked for.
POSE_FILES: tuple[str, ...] = ("poses.txt", "optimized_poses.txt", "poses.csv")
TIMES_FILE = "times.txt"
KITTI_SCAN_PERIOD_NS = 100_000_000
#: Folder names that hold the scans of one unnamed LiDAR (their sensor is ``lidar``).
SCAN_FOLDER_NAMES: tuple[str, ...] = (
    "scans",
    "clouds",
    "pointclouds",
    "keyframes",
    "lidar",
)
#: Folder names that are sensor names (their sensor keeps the name).
SENSOR_FOLDER_NAMES: tuple[str, ...] = ("livox", "velodyne", "ouster", "fused")
GENERIC_SENSOR = "lidar"
_NS_HINT = re.compile(r"(^|[^a-z])(ns|nsec|nanosec\w*)([^a-z]|$)")
_S_HINT = re.compile(r"(^|[^a-z])(s|sec|secs|seconds?)([^a-z]|$)")


def find_pose_file(root: Path) -> Path | None:
    """The pose file of a sequence folder (see the module docstring), or None."""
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


def sensor_of_folder(folder: Path, sequence: Path) -> str:
    """The sensor a scan folder holds: its name when it is a sensor name, else ``lidar``."""
    name = folder.name.lower()
    return name if folder != sequence and name in SENSOR_FOLDER_NAMES else GENERIC_SENSOR


def find_scan_folders(root: Path) -> dict[str, Path]:
    """Sensor -> scan folder of a sequence (see the module docstring). Raises DatasetError
    when there is none, or several that nothing tells apart."""
    with_clouds = [p for p in subfolders(root) if _has_clouds(p)]
    named = [p for p in with_clouds if p.name.lower() in SENSOR_FOLDER_NAMES]
    plain = [p for p in with_clouds if p.name.lower() in SCAN_FOLDER_NAMES]
    if named and not plain:
        return {sensor_of_folder(p, root): p for p in named}
    if len(plain) == 1 and not named:
        return {GENERIC_SENSOR: plain[0]}
    if len(with_clouds) == 1:
        return {sensor_of_folder(with_clouds[0], root): with_clouds[0]}
    if not with_clouds and _has_clouds(root):
        return {GENERIC_SENSOR: root}
    if not with_clouds:
        raise DatasetError(
            f"no scan files ({', '.join(SCAN_EXTENSIONS)}) in {root} or its subfolders"
        )
    raise DatasetError(
        f"several scan folders in {root} ({[p.name for p in with_clouds]}); "
        "pass scans= (--scans) to choose"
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


def write_poses_csv(
    path: str | os.PathLike[str], timestamps_ns: np.ndarray, xy: np.ndarray
) -> Path:
    """Write a ``poses.csv`` (``timestamp_ns,x,y``, metres) atomically."""
    stamps = np.asarray(timestamps_ns)
    xy = np.asarray(xy, dtype=np.float64)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise DatasetError("pose timestamps must be a 1-D array of integer nanoseconds")
    if xy.shape != (stamps.size, 2) or not np.all(np.isfinite(xy)):
        raise DatasetError("poses must be finite (N, 2) positions, one per timestamp")
    lines = ["timestamp_ns,x,y"]
    lines += [
        f"{t:d},{x:.4f},{y:.4f}" for t, (x, y) in zip(stamps.tolist(), xy.tolist(), strict=True)
    ]
    return atomic_write_text(Path(path), "\n".join(lines) + "\n")


def _read_times(path: Path) -> np.ndarray:
    text = read_text_file(path, "scan times", DatasetError)
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError as exc:
        raise DatasetError(f"cannot read scan times {path}: {exc}") from exc
    return np.round(values * 1e9).astype(np.int64)


def _integer_stamps(files: list[Path]) -> np.ndarray | None:
    if not all(p.stem.isdigit() for p in files):
        return None
    return np.array([int(p.stem) for p in files], dtype=np.int64)


class GenericLayout(Layout):
    """One or more sequence folders, each with scan folders and a pose file."""

    name: ClassVar[str] = "generic"
    title: ClassVar[str] = "generic sequence"
    signature: ClassVar[str] = (
        f"a sequence folder with scans and {', '.join(POSE_FILES)} or KITTI poses/NN.txt "
        "(or a folder of such sequences)"
    )
    read_options: ClassVar[tuple[str, ...]] = (
        "scans",
        "poses",
        "times",
        "plane",
        "sensor",
        "max_gap",
        "shared_frame",
    )

    def sequences(self, root: Path) -> list[Path]:
        """The sequence folders of ``root``: itself, its subfolders or ``sequences/*``."""
        if find_pose_file(root) is not None:
            return [root]
        for parent in (root, root / "sequences"):
            if parent.is_dir():
                found = [p for p in subfolders(parent) if find_pose_file(p) is not None]
                if found:
                    return found
        return []

    def find(self, root: Path) -> Path | None:
        return root if self.sequences(root) else None

    def base(self, root: str | os.PathLike[str]) -> Path:
        return Path(root)

    def parse_run(self, site: str, folder_name: str) -> RunId | None:
        return RunId("", "", folder_name)

    def run_folder(self, root: str | os.PathLike[str], run: RunId) -> Path:
        path = Path(root)
        if path.name == run.run and find_pose_file(path) is not None:
            return path
        for sequence in self.sequences(path):
            if sequence.name == run.run:
                return sequence
        return path / run.run

    def scan_folder(self, root: str | os.PathLike[str], run: RunId, sensor: str) -> Path:
        folder = self.run_folder(root, run)
        if folder.is_dir():
            try:
                existing = find_scan_folders(folder)
            except DatasetError:
                existing = {}
            if sensor in existing:
                return existing[sensor]
        return folder / sensor

    def gps_file(self, root: str | os.PathLike[str], run: RunId) -> Path:
        folder = self.run_folder(root, run)
        return find_pose_file(folder) or folder / "poses.csv"

    def run_metadata(self, root: str | os.PathLike[str], run: RunId) -> list[Path]:
        folder = self.run_folder(root, run)
        files = [find_pose_file(folder), folder / TIMES_FILE]
        return [f for f in files if f is not None and f.is_file() and f.parent == folder]

    def runs(
        self, root: str | os.PathLike[str], report: LoadReport | None = None
    ) -> list[RunFolder]:
        path = Path(root)
        found = []
        for sequence in self.sequences(path):
            try:
                sensors = find_scan_folders(sequence)
            except DatasetError as exc:
                if report is not None:
                    report.note(str(exc))
                continue
            found.append(
                RunFolder(
                    RunId("", "", sequence.name),
                    sequence,
                    sequence.name,
                    sensors,
                    find_pose_file(sequence),
                )
            )
        return found

    def write_gps(self, root: str | os.PathLike[str], run: RunId, fixes: GpsFixes) -> Path:
        raise DatasetError(
            "a generic sequence stores local poses, not GPS fixes: write them with "
            "write_poses_csv (timestamp_ns,x,y in metres)"
        )

    def run_scans(
        self, run: RunFolder, sensor: str, *, zone: str | None = None, max_gap: float
    ) -> tuple[np.ndarray, list[str], np.ndarray]:
        """The scans of ``sensor`` that have a pose (a sequence's positions come from its
        poses, so scans without one are left out)."""
        manifest, _ = self.read(run.folder, max_gap=max_gap)
        scans = manifest.where(sensor=sensor)
        return scans.timestamp, [str(p) for p in scans.path], scans.positions()

    def read(
        self,
        root: str | os.PathLike[str],
        *,
        scans: str | os.PathLike[str] | None = None,
        poses: str | os.PathLike[str] | None = None,
        times: str | os.PathLike[str] | None = None,
        plane: str = "xy",
        sensor: str | None = None,
        max_gap: float = DEFAULT_MAX_GAP_S,
        shared_frame: bool = False,
        **unknown: Any,
    ) -> tuple[Manifest, LoadReport]:
        """Read one sequence, or every sequence of a folder of them, into a Manifest.

        ``scans``, ``poses`` and ``times`` default to what is found in each sequence
        (relative paths are taken relative to the sequence); given, they make ``root``
        one sequence. ``sensor`` names the scans of a one-sensor sequence.
        ``shared_frame`` declares that the sequences' poses share one frame.
        """
        if unknown:
            raise DatasetError(f"options {sorted(unknown)} do not apply to layout 'generic'")
        path = Path(root).absolute()
        if not path.is_dir():
            raise DatasetError(f"sequence folder {path} does not exist")
        report = LoadReport(root=str(path), layout=self.name)
        explicit = scans is not None or poses is not None
        sequences = [path] if explicit else self.sequences(path)
        if not sequences:
            raise DatasetError(
                f"no pose file in {path} (expected one of {POSE_FILES}, or subfolders with "
                "one); pass poses= (--poses)"
            )
        parts = [
            self._read_sequence(seq, report, scans, poses, times, plane, sensor, max_gap)
            for seq in sequences
        ]
        manifest = Manifest.concat([p for part in parts for p in part])
        if shared_frame:
            manifest = manifest.replace(site=np.full(len(manifest), path.name))
        if len(manifest) == 0:
            raise DatasetError(f"no scan of {path} has a pose within {max_gap} s:\n{report}")
        return manifest, report

    def _read_sequence(
        self,
        root: Path,
        report: LoadReport,
        scans: str | os.PathLike[str] | None,
        poses: str | os.PathLike[str] | None,
        times: str | os.PathLike[str] | None,
        plane: str,
        sensor: str | None,
        max_gap: float,
    ) -> list[Manifest]:
        if scans is not None:
            folder = root / scans
            if not folder.is_dir():
                raise DatasetError(f"scan folder {folder} does not exist")
            folders = {sensor or sensor_of_folder(folder, root): folder}
        else:
            folders = find_scan_folders(root)
            if sensor is not None:
                if len(folders) > 1:
                    raise DatasetError(
                        f"{root} holds several sensors ({', '.join(folders)}); sensor= names "
                        "the scans of a one-sensor sequence"
                    )
                folders = {sensor: next(iter(folders.values()))}
        pose_file = root / poses if poses is not None else find_pose_file(root)
        if pose_file is None or not pose_file.is_file():
            raise DatasetError(
                f"no pose file {pose_file or ''} in {root} (expected one of {POSE_FILES}); "
                "pass poses= (--poses)"
            )
        times_file = root / times if times is not None else root / TIMES_FILE
        if times is not None and not times_file.is_file():
            raise DatasetError(f"scan times file {times_file} does not exist")
        kind, pose_xy, pose_times = read_pose_file(pose_file, plane)
        listed = {name: list_cloud_files(folder, report) for name, folder in folders.items()}
        for name, files in listed.items():
            if not files:
                raise DatasetError(
                    f"no scan files ({', '.join(SCAN_EXTENSIONS)}) in {folders[name]}"
                )
        scan_times = _read_times(times_file) if times_file.is_file() else None
        if kind == "kitti":
            # the poses belong to the folder with as many scans; their times to its scans
            indexed = [n for n, files in listed.items() if len(files) == len(pose_xy)]
            if not indexed:
                first = next(iter(listed))
                raise DatasetError(
                    f"{pose_file} has {len(pose_xy)} poses for {len(listed[first])} scans "
                    f"in {folders[first]}"
                )
            own = listed[indexed[0]]
            if scan_times is not None:
                if len(scan_times) != len(own):
                    raise DatasetError(
                        f"{times_file} has {len(scan_times)} times for {len(own)} scans"
                    )
                pose_times = scan_times
            else:
                pose_times = np.arange(len(own), dtype=np.int64) * KITTI_SCAN_PERIOD_NS
        parts = []
        for name, files in listed.items():
            if kind == "kitti" and len(files) == len(pose_xy):
                stamps, xy, keep = pose_times, pose_xy, np.arange(len(files))
            else:
                if scan_times is not None and len(scan_times) == len(files):
                    stamps = scan_times
                elif scan_times is not None and len(folders) == 1:
                    raise DatasetError(
                        f"{times_file} has {len(scan_times)} times for {len(files)} scans"
                    )
                else:
                    stamps = _integer_stamps(files)
                if stamps is None:
                    raise DatasetError(
                        f"scans in {folders[name]} need times: add {TIMES_FILE} (seconds) or "
                        "name them <timestamp_ns>.<ext>"
                    )
                assert pose_times is not None
                match = associate(stamps, pose_times, pose_xy, np.full(len(pose_xy), -1), max_gap)
                missing = int(np.count_nonzero(~match.valid))
                report.skip(SCAN_WITHOUT_POSE, os.path.relpath(folders[name], root), missing)
                keep = np.flatnonzero(match.valid)
                xy = match.xy
            paths = np.array([str(p) for p in files], dtype=np.str_)
            parts.append(
                Manifest(
                    dataset=self.name,
                    site="",
                    campaign="",
                    date="",
                    stage="",
                    run=root.name,
                    sensor=name,
                    timestamp=stamps[keep],
                    path=paths[keep],
                    easting=xy[keep, 0],
                    northing=xy[keep, 1],
                    zone="",
                    gps_status=-1,
                )
            )
        return parts
