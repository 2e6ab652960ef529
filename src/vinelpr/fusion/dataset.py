"""Fuse a whole dataset into a ``fused`` pseudo-sensor that every model can use.

For every run with Livox and Velodyne scans, each Livox scan is paired with the
Velodyne scan nearest in time (within the tolerance), the pair is fused, and the
result is written where the dataset's layout keeps the scans of a sensor named
``fused`` (``<run>/pointcloud/fused/<livox timestamp>.npz`` in TEMPO-VINE,
``<sequence>/fused/`` in a generic sequence), with the arrays ``points`` (K, 3)
float32 in the Livox frame and ``source`` (K,) uint8. The dataset loader then lists
``sensor == "fused"`` like any real sensor. Every layout whose runs hold several
sensors can be fused.

Existing fused files newer than both inputs are kept, so an interrupted run
resumes where it stopped. Statistics (points per source, per range band and per
phenological stage, and the pairing counts) go to ``fusion_stats.json``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from vinelpr.config import FusionConfig
from vinelpr.datasets.calibration import read_calibration_yaml
from vinelpr.datasets.layouts import Layout, RunId, layout_of
from vinelpr.datasets.layouts.base import ROOT_METADATA
from vinelpr.datasets.loader import load_dataset
from vinelpr.errors import CalibrationError, DatasetError, VinelprError
from vinelpr.fusion.early import fuse_pair, point_range
from vinelpr.fusion.pairing import pair_by_timestamp
from vinelpr.io import read_cloud
from vinelpr.io.arrays import load_npz
from vinelpr.locking import lock_folder
from vinelpr.utils import atomic_path, atomic_write_text
from vinelpr.viz.clouds import plot_fused_cloud

__all__ = ["FUSED_SENSOR", "FuseReport", "fuse_dataset", "relative_extrinsic"]

FUSED_SENSOR = "fused"
STATS_FILE = "fusion_stats.json"
RANGE_BAND_EDGES = (0.0, 5.0, 10.0, 20.0, 40.0, math.inf)
_RUN_KEY = ("site", "campaign", "run")


@dataclass(frozen=True)
class _PairTask:
    livox: str
    velodyne: str
    target: str
    stage: str


@dataclass
class FuseReport:
    """What :func:`fuse_dataset` did, with the statistics it wrote."""

    output_root: Path
    pairs: int = 0
    written: int = 0
    reused: int = 0
    unpaired_livox: int = 0
    unused_velodyne: int = 0
    runs_without_partner: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)

    def __str__(self) -> str:
        lines = [
            f"fused {self.pairs} scan pairs into {self.output_root} "
            f"({self.written} written, {self.reused} up to date)",
            f"unpaired Livox scans (no Velodyne scan within the tolerance): {self.unpaired_livox}",
            f"Velodyne scans not used: {self.unused_velodyne}",
        ]
        if self.runs_without_partner:
            lines.append("runs skipped (a sensor missing): " + ", ".join(self.runs_without_partner))
        for stage, entry in sorted(self.stats.get("per_stage", {}).items()):
            lines.append(
                f"  {stage or '(no stage)'}: {entry['scans']} scans, mean points "
                f"{entry['mean_points']:.0f} (Livox {entry['mean_livox']:.0f}, "
                f"Velodyne {entry['mean_velodyne']:.0f})"
            )
        return "\n".join(lines)


def relative_extrinsic(extrinsics: dict[str, np.ndarray]) -> np.ndarray:
    """``T_livox_velodyne`` from the ``T_common_<sensor>`` matrices of a calibration."""
    if "velodyne" not in extrinsics:
        raise CalibrationError("calibration has no T_common_velodyne: cannot fuse")
    common_livox = extrinsics.get("livox", np.eye(4))
    return np.linalg.inv(common_livox) @ extrinsics["velodyne"]


def _fuse_one(task: _PairTask, extrinsic: np.ndarray, config: FusionConfig) -> dict:
    """Fuse one pair, write it atomically and return its statistics."""
    fused = fuse_pair(read_cloud(task.livox), read_cloud(task.velodyne), extrinsic, config)
    target = Path(task.target)
    with atomic_path(target) as tmp:
        np.savez(tmp, points=fused.points, source=fused.source)
    return _cloud_stats(fused.points, fused.source, config.range_mode, task.stage)


def _cloud_stats(points: np.ndarray, source: np.ndarray, range_mode: str, stage: str) -> dict:
    ranges = point_range(points, range_mode)
    band = np.digitize(ranges, RANGE_BAND_EDGES[1:-1])
    per_band = np.bincount(
        band * 2 + source.astype(np.int64), minlength=2 * (len(RANGE_BAND_EDGES) - 1)
    )
    return {
        "stage": stage,
        "points": int(points.shape[0]),
        "livox": int((source == 0).sum()),
        "velodyne": int((source == 1).sum()),
        "per_band": per_band.reshape(-1, 2).tolist(),
    }


def _read_existing_stats(task: _PairTask, range_mode: str) -> dict | None:
    target = Path(task.target)
    try:
        if target.stat().st_mtime_ns < max(
            os.stat(task.livox).st_mtime_ns, os.stat(task.velodyne).st_mtime_ns
        ):
            return None
        data = load_npz(target, error=DatasetError)
        return _cloud_stats(data["points"], data["source"], range_mode, task.stage)
    except (OSError, KeyError, VinelprError):  # unreadable or truncated: fused again
        return None


def _summarise(per_scan: list[dict]) -> dict:
    band_names = [
        f"[{lo:g}, {hi:g})" if math.isfinite(hi) else f">= {lo:g}"
        for lo, hi in itertools.pairwise(RANGE_BAND_EDGES)
    ]
    summary: dict = {"range_bands_m": band_names, "per_stage": {}}
    stages = sorted({entry["stage"] for entry in per_scan})
    for stage in stages:
        entries = [e for e in per_scan if e["stage"] == stage]
        bands = np.sum([e["per_band"] for e in entries], axis=0)
        summary["per_stage"][stage] = {
            "scans": len(entries),
            "mean_points": float(np.mean([e["points"] for e in entries])),
            "mean_livox": float(np.mean([e["livox"] for e in entries])),
            "mean_velodyne": float(np.mean([e["velodyne"] for e in entries])),
            "points_per_band": {
                name: {"livox": int(b[0]), "velodyne": int(b[1])}
                for name, b in zip(band_names, bands, strict=True)
            },
        }
    if per_scan:
        summary["total_points"] = int(sum(e["points"] for e in per_scan))
        summary["total_livox"] = int(sum(e["livox"] for e in per_scan))
        summary["total_velodyne"] = int(sum(e["velodyne"] for e in per_scan))
    return summary


def _copy_metadata(layout: Layout, root: Path, out: Path, runs: Iterable[RunId]) -> None:
    """Make ``out`` a loadable dataset: campaign table, calibration and each run's GPS
    (or pose) files, at the places the layout keeps them."""
    for name in ROOT_METADATA:
        if (root / name).is_file():
            shutil.copy2(root / name, out / name)
    for run in runs:
        for source in layout.run_metadata(root, run):
            target = out / source.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def _write_pictures(tasks: list[_PairTask], out_root: Path, config: FusionConfig) -> None:
    first_per_stage: dict[str, _PairTask] = {}
    for task in tasks:
        first_per_stage.setdefault(task.stage, task)
    for stage, task in first_per_stage.items():
        data = load_npz(task.target, error=DatasetError)
        points, source = data["points"], data["source"]
        plot_fused_cloud(
            points,
            source,
            out_root / f"fusion_{stage or 'all'}.png",
            split_ranges=(config.split_range,),
            title=f"fused scan, {stage or 'no stage'}",
        )


def fuse_dataset(
    root: str | Path,
    out: str | Path | None = None,
    config: FusionConfig | None = None,
    *,
    workers: int = 1,
    force: bool = False,
    progress: bool = True,
    pictures: bool = False,
    echo: Callable[[str], None] | None = None,
) -> FuseReport:
    """Fuse every Livox/Velodyne scan pair of a dataset (any layout with several sensors).

    ``out`` defaults to ``root`` (the fused pseudo-sensor is added beside the real
    sensors); another folder receives a mirror of the layout with only the fused
    scans plus the GPS, campaign and calibration files, so it loads on its own.
    With ``pictures``, a picture of the first fused scan of each stage is saved as
    ``fusion_<stage>.png`` in the output root. The output root is locked meanwhile;
    ``force`` (re-fuse every pair) also breaks a stale lock left by a dead process.
    """
    root = Path(root).resolve()
    if not root.is_dir():
        raise DatasetError(f"dataset root {root} does not exist or is not a folder")
    out_root = Path(out).resolve() if out is not None else root
    with lock_folder(out_root, "fused dataset", force=force):
        return _fuse(
            root, out_root, config or FusionConfig(), workers, force, progress, pictures, echo
        )


def _fuse(
    root: Path,
    out_root: Path,
    config: FusionConfig,
    workers: int,
    force: bool,
    progress: bool,
    pictures: bool,
    echo: Callable[[str], None] | None,
) -> FuseReport:
    layout = layout_of(root)
    if not layout.multi_sensor:
        raise DatasetError(f"{root}: a {layout.title} holds one sensor per run; nothing to fuse")
    manifest = load_dataset(root, layout=layout.name, warn=False)
    manifest = manifest.where(sensor=["livox", "velodyne"])
    if len(manifest) == 0:
        raise DatasetError(f"{root}: no Livox or Velodyne scans to fuse")
    extrinsic = relative_extrinsic(read_calibration_yaml(root))
    report = FuseReport(output_root=out_root)
    tasks: list[_PairTask] = []
    fused_runs: list[RunId] = []
    for key, rows in manifest.groups(_RUN_KEY):
        run = manifest.select(rows)
        run_id = RunId.of(key)
        livox, velodyne = run.where(sensor="livox"), run.where(sensor="velodyne")
        if len(livox) == 0 or len(velodyne) == 0:
            report.runs_without_partner.append(run_id.label)
            continue
        pairing = pair_by_timestamp(livox.timestamp, velodyne.timestamp, config.pair_tolerance_s)
        report.unpaired_livox += int(pairing.unpaired_reference.shape[0])
        report.unused_velodyne += int(pairing.unused_partner.shape[0])
        # the fused folder sits in ``out_root`` where the layout keeps it in ``root``
        target = out_root / layout.scan_folder(root, run_id, FUSED_SENSOR).relative_to(root)
        if len(pairing.reference):
            fused_runs.append(run_id)
        for i, j in zip(pairing.reference, pairing.partner, strict=True):
            tasks.append(
                _PairTask(
                    livox=str(livox.path[i]),
                    velodyne=str(velodyne.path[j]),
                    target=str(target / f"{int(livox.timestamp[i])}.npz"),
                    stage=str(livox.stage[i]),
                )
            )
    report.pairs = len(tasks)
    if not tasks:
        raise DatasetError(
            f"{root}: no Livox scan has a Velodyne partner within "
            f"{config.pair_tolerance_s * 1e3:.0f} ms"
        )
    options = config.model_dump()
    per_scan: list[dict] = []
    pending: list[_PairTask] = []
    for task in tasks:
        existing = None if force else _read_existing_stats(task, config.range_mode)
        if existing is None:
            pending.append(task)
        else:
            per_scan.append(existing)
    report.reused = len(per_scan)
    bar = tqdm(total=len(pending), desc="fuse", unit="pair", disable=not progress)
    if workers > 1 and len(pending) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = pool.map(
                _fuse_one,
                pending,
                [extrinsic] * len(pending),
                [config] * len(pending),
                chunksize=16,
            )
            for stats in futures:
                per_scan.append(stats)
                bar.update()
    else:
        for task in pending:
            per_scan.append(_fuse_one(task, extrinsic, config))
            bar.update()
    bar.close()
    report.written = len(pending)
    if out_root.resolve() != root.resolve():
        _copy_metadata(layout, root, out_root, fused_runs)
    report.stats = _summarise(per_scan)
    report.stats["pairing"] = {
        "pairs": report.pairs,
        "unpaired_livox": report.unpaired_livox,
        "unused_velodyne": report.unused_velodyne,
        "tolerance_s": config.pair_tolerance_s,
    }
    report.stats["config"] = options
    atomic_write_text(out_root / STATS_FILE, json.dumps(report.stats, indent=2) + "\n")
    if pictures:
        _write_pictures(tasks, out_root, config)
    if echo is not None:
        echo(str(report))
    return report
