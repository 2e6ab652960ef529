"""``simulate``: plan the runs, render every kept frame (optionally in worker processes), write.

Frames are rendered in chunks. A chunk names its campaign, run, sensor and frame
indices; the process that renders it rebuilds the layout, the campaign's world
and the run's trajectory from the seeds, and draws the frame's noise from the
stream ``noise/<campaign>/<block>/<run>/<sensor>/<frame>``. The files therefore do
not depend on how many workers there are or in which order chunks finish.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

from vinelpr.datasets.layouts import get_layout
from vinelpr.errors import ConfigError
from vinelpr.sim.config import SimConfig
from vinelpr.sim.gps import SiteFrame
from vinelpr.sim.layout import build_layout
from vinelpr.sim.output import (
    WORLD_FILE,
    WORLD_FORMAT,
    layout_root,
    write_campaign_table,
    write_extrinsics,
    write_run_gps,
    write_world_json,
)
from vinelpr.sim.plan import RunPlan, plan_runs
from vinelpr.sim.presets import get_preset, with_selection
from vinelpr.sim.preview import write_preview
from vinelpr.sim.renderer import ChunkStats, FrameJob, FrameRenderer

__all__ = ["SimResult", "simulate"]

_CHUNK = 12


@dataclass(frozen=True)
class SimResult:
    """What :func:`simulate` wrote, and how long it took."""

    root: Path
    preset: str
    layout: str
    seed: int
    n_scans: int
    n_points: int
    scans: dict[str, int]  # "<campaign>/<site>/<run folder>/<sensor>" -> scans
    runs: tuple[Path, ...]
    files: dict[str, Path]
    elapsed_s: float
    render_s: float
    workers: int
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def scans_per_second(self) -> float:
        return self.n_scans / self.render_s if self.render_s > 0 else float("inf")

    def __str__(self) -> str:
        sensors: dict[str, int] = {}
        for key, n in self.scans.items():
            name = key.rsplit("/", 1)[-1]
            sensors[name] = sensors.get(name, 0) + n
        per_sensor = ", ".join(f"{k} {v}" for k, v in sorted(sensors.items()))
        lines = [
            f"simulated {self.preset!r} ({self.layout} layout, seed {self.seed}) into {self.root}",
            f"  {len(self.runs)} runs, {self.n_scans} scans ({per_sensor}), "
            f"{self.n_points / max(self.n_scans, 1):.0f} points per scan",
            f"  {self.elapsed_s:.1f} s in all, {self.scans_per_second:.1f} scans/s "
            f"with {self.workers} worker(s)",
        ]
        if "render_cpu_s" in self.timings and self.n_scans:
            t, n = self.timings, self.n_scans
            lines.append(
                f"  CPU: {t['world_cpu_s']:.1f} s building worlds, "
                f"{t['render_cpu_s']:.1f} s rendering ({1e3 * t['render_cpu_s'] / n:.1f} ms/scan), "
                f"{t['write_cpu_s']:.1f} s writing ({1e3 * t['write_cpu_s'] / n:.1f} ms/scan)"
            )
        lines += [f"  {name}: {path}" for name, path in self.files.items()]
        return "\n".join(lines)


_WORKER: FrameRenderer | None = None


def _init_worker(config_json: str, root: str) -> None:
    global _WORKER
    _WORKER = FrameRenderer(SimConfig.model_validate_json(config_json), Path(root))


def _run_job(job: FrameJob) -> ChunkStats:
    if _WORKER is None:  # pragma: no cover - set by the pool initializer
        raise RuntimeError("worker not initialised")
    return _WORKER.render(job)


def frame_jobs(plans: Iterable[RunPlan], chunk: int = _CHUNK) -> list[FrameJob]:
    """Chunks of frames, campaign by campaign (so each worker builds each world once)."""
    jobs = []
    for plan in plans:
        for frames in plan.frames:
            for lo in range(0, frames.frame_index.size, chunk):
                sl = slice(lo, lo + chunk)
                jobs.append(
                    FrameJob(
                        campaign=plan.campaign.id,
                        block=plan.block,
                        kind=plan.kind,
                        site=plan.site,
                        folder=plan.folder,
                        sensor=frames.sensor,
                        frame_index=tuple(int(i) for i in frames.frame_index[sl]),
                        start_s=tuple(float(s) for s in frames.start_s[sl]),
                        timestamp_ns=tuple(int(s) for s in frames.timestamp_ns[sl]),
                    )
                )
    return jobs


def _execute(
    cfg: SimConfig, root: Path, jobs: list[FrameJob], workers: int, progress: bool
) -> ChunkStats:
    """Render and write every job, in this process or in ``workers`` processes."""
    from tqdm import tqdm

    total = sum(len(j.frame_index) for j in jobs)
    stats = ChunkStats()
    with contextlib.ExitStack() as stack:
        bar = stack.enter_context(
            tqdm(total=total, unit="scan", disable=not progress, desc="simulate")
        )
        results: Iterator[ChunkStats]
        if workers == 1:
            renderer = FrameRenderer(cfg, root)
            results = (renderer.render(job) for job in jobs)
        else:
            pool = stack.enter_context(
                ProcessPoolExecutor(
                    max_workers=workers,
                    mp_context=get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(cfg.model_dump_json(), os.fspath(root)),
                )
            )
            results = pool.map(_run_job, jobs)
        for chunk in results:
            stats.add(chunk)
            bar.update(chunk.scans)
    return stats


def _prepare_output(cfg: SimConfig, root: Path) -> None:
    """Create ``root``; replace an earlier simulation there, refuse any other content."""
    if root.exists() and not root.is_dir():
        raise ConfigError(f"output {root} exists and is not a folder")
    root.mkdir(parents=True, exist_ok=True)
    entries = list(root.iterdir())
    if not entries:
        return
    world = root / WORLD_FILE
    ours = False
    if world.is_file():
        try:
            ours = json.loads(world.read_text(encoding="utf-8")).get("format") == WORLD_FORMAT
        except (OSError, ValueError):
            ours = False
    if not ours:
        raise ConfigError(f"output folder {root} is not empty and holds no earlier simulation")
    for layout in (get_layout("tempo_vine"), get_layout("blt")):  # the layouts it writes
        if layout.base(root).is_dir():
            shutil.rmtree(layout.base(root))
    for name in (WORLD_FILE, "campaigns.yaml", "calibration.yaml", "preview.png"):
        (root / name).unlink(missing_ok=True)


def simulate(
    config: SimConfig | None = None,
    *,
    preset: str = "tiny",
    seed: int | None = None,
    out: str | os.PathLike[str] | None = None,
    campaigns: Iterable[str] | None = None,
    sensors: Iterable[str] | None = None,
    workers: int = 1,
    preview: bool = False,
    progress: bool = True,
    scan_format: str | None = None,
) -> SimResult:
    """Simulate a dataset into ``out`` and return what was written.

    ``config`` (or else the named ``preset``) fixes the world; ``seed`` overrides its
    root seed; ``campaigns`` / ``sensors`` restrict it (e.g. ``["05"]``, ``["livox"]``).
    The TEMPO-VINE (or, for layout ``blt``, the BLT) export layout is written with
    ``campaigns.yaml``, ``calibration.yaml`` and ``world.json``; ``preview`` adds
    ``preview.png``; ``scan_format`` (``npz`` or ``csv``) overrides the configuration's
    scan files. ``workers`` > 1 renders in that many processes (same files);
    they are started with ``spawn``, so a script that calls this with workers > 1
    needs the usual ``if __name__ == "__main__":`` guard.
    """
    t_start = time.perf_counter()
    if out is None:
        raise ConfigError("simulate needs an output folder (out=...)")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    cfg = config if config is not None else get_preset(preset)
    cfg = with_selection(
        cfg,
        seed=seed,
        campaigns=None if campaigns is None else list(campaigns),
        sensors=None if sensors is None else list(sensors),
        scan_format=scan_format,
    )
    root = Path(out)
    _prepare_output(cfg, root)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    layout = build_layout(cfg)
    plans = plan_runs(cfg, layout)
    folders = [(p.site, p.folder) for p in plans]
    if len(set(folders)) != len(folders):
        raise ConfigError("two runs of the configuration would share one output folder")
    frame = SiteFrame.from_latlon(cfg.origin_lat, cfg.origin_lon, cfg.heading_deg)
    timings["plan_s"] = time.perf_counter() - t0

    counts = {
        f"{p.campaign.id}/{p.site}/{p.folder}/{f.sensor}": int(f.frame_index.size)
        for p in plans
        for f in p.frames
    }
    # written first, so that an interrupted simulation can be rerun into ``out``
    files: dict[str, Path] = {"world": write_world_json(cfg, root, layout, plans, frame, counts)}
    t0 = time.perf_counter()
    for plan in plans:
        write_run_gps(cfg, root, plan, frame)
    files["campaigns"] = write_campaign_table(cfg, root, plans)
    files["calibration"] = write_extrinsics(cfg, root)
    timings["gps_s"] = time.perf_counter() - t0

    jobs = frame_jobs(plans)
    workers = max(1, min(workers, len(jobs)))
    t0 = time.perf_counter()
    stats = _execute(cfg, root, jobs, workers, progress)
    n_scans, n_points = stats.scans, stats.points
    render_s = time.perf_counter() - t0
    timings["render_s"] = render_s
    # CPU seconds summed over the workers
    timings["world_cpu_s"] = stats.world_cpu_s
    timings["render_cpu_s"] = stats.render_cpu_s
    timings["write_cpu_s"] = stats.write_cpu_s

    if preview:
        t0 = time.perf_counter()
        files["preview"] = write_preview(cfg, root, layout, plans)
        timings["preview_s"] = time.perf_counter() - t0
    base = layout_root(cfg, root)
    runs = tuple(dict.fromkeys(base / p.site / p.folder for p in plans))
    return SimResult(
        root=root,
        preset=cfg.name,
        layout=cfg.layout,
        seed=cfg.seed,
        n_scans=n_scans,
        n_points=n_points,
        scans=counts,
        runs=runs,
        files=files,
        elapsed_s=time.perf_counter() - t_start,
        render_s=render_s,
        workers=workers,
        timings=timings,
    )
