"""Simulator speed per sensor against the numpy oracle, points per scan, and the whole pipeline.

1. Sensors. The ``tempo-vine`` preset geometry (12 rows of 99-107 m, a pergola
   block, landmarks) on one campaign per stage of the paper: 02 early growth,
   05 flowering, 08 pre-harvest. For each sensor (VLP-16, Mid-360, OS1-16 on
   their default mounts), frames from poses spread along run1 inside the rows;
   the same poses for every stage. Speed is CPU time per scan of the whole
   render (rays, Embree casts, porous layers, detection, noise; no file
   writing), measured with ``time.process_time``: it counts only this process's
   time, so it is the figure of one quiet core even when other jobs share the
   machine. Scans/s/core = 1 / that time.
   Oracle: the same ``render_scan`` with the brute-force numpy caster, on every
   N-th ray of a frame of the pre-harvest world (the full frame would take
   minutes), extrapolated to the full frame by rays; its points are compared with
   Embree's on the same rays.
2. Points per scan per sensor and stage (mean and spread over the frames).
3. Pipeline. ``simulate`` on part of the demo preset (render + write, Livox and
   Velodyne) with 1 and with 2 worker processes, once writing the compact ``.npz``
   scans (the default) and once the TEMPO-VINE CSV text: scans/s, CPU per scan for
   rendering and writing, bytes per scan and per point, and the npz / csv ratios of
   bytes and time measured in the same run.
4. Realism (``--realism DIR``): the realism figures of a simulated (or real) dataset in
   the TEMPO-VINE layout, as ``vinelpr simulate --report`` prints them: returns per
   frame, points within and beyond 10 m, mean range, and the place aliasing (Scan
   Context R@1 of run2 against run1 + run3, share of negatives closer than the median
   positive). They are reported, never tuned to.

    python benchmarks/bench_sim.py [--scans 20] [--oracle-step 256] [--pipeline-scans 40]
    python benchmarks/bench_sim.py --realism runs/demo/data --skip-sensors --skip-pipeline
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from vinelpr.sim import get_preset, simulate
from vinelpr.sim.plan import FRAME_PERIOD_S, sensor_mount
from vinelpr.sim.presets import with_selection
from vinelpr.sim.renderer import FrameRenderer
from vinelpr.sim.scan import ScanPoints, SceneCaster, render_scan
from vinelpr.sim.sensors import Pattern, sensor_model
from vinelpr.sim.trajectory import Trajectory

STAGES = {"02": "early growth", "05": "flowering", "08": "pre-harvest"}
SENSORS = {"velodyne": "VLP-16", "livox": "Mid-360", "ouster": "OS1-16"}
DENSEST = "08"


@dataclass
class SensorRun:
    """Measurements of one sensor on one stage."""

    cpu_ms: list[float]
    wall_ms: list[float]
    points: list[int]
    rays: int


def _poses(trajectory: Trajectory, n: int) -> np.ndarray:
    """``n`` frame start times spread along the run, all inside a row."""
    inside = trajectory.time[trajectory.segment >= 0]
    return inside[np.linspace(0, inside.size - 1, n + 2).astype(int)[1:-1]]


def _render(
    scene: SceneCaster,
    renderer: FrameRenderer,
    sensor: str,
    trajectory: Trajectory,
    start: float,
    pattern: Pattern | None = None,
) -> ScanPoints:
    mount = next(s for s in renderer.cfg.sensors if s.name == sensor)
    model = sensor_model(mount.model)
    frame = round(start / FRAME_PERIOD_S)
    return render_scan(
        scene,
        model,
        model.pattern(frame) if pattern is None else pattern,
        sensor_mount(mount),
        trajectory,
        start,
        np.random.default_rng(frame),
    )


def _every(pattern: Pattern, step: int) -> Pattern:
    """Every ``step``-th ray of a frame (still in firing order)."""
    sl = slice(None, None, step)
    return Pattern(
        pattern.azimuth[sl],
        pattern.elevation[sl],
        pattern.time[sl],
        pattern.ring[sl],
        pattern.origin_offset_m,
        unit=pattern.directions()[sl],
    )


def bench_sensors(n_scans: int, oracle_step: int) -> None:
    cfg = with_selection(get_preset("tempo-vine"), campaigns=list(STAGES), sensors=list(SENSORS))
    renderer = FrameRenderer(cfg)
    trajectory = renderer.trajectory(DENSEST, "vineyard", "run1")
    starts = _poses(trajectory, n_scans)
    runs: dict[tuple[str, str], SensorRun] = {}
    print(f"tempo-vine geometry, {n_scans} frames per sensor and stage, poses inside the rows")
    for campaign, stage in STAGES.items():
        t0, c0 = time.perf_counter(), time.process_time()
        scene = renderer.scene(campaign)  # world + Embree scene, reused by every frame
        faces = scene.n_faces
        print(
            f"  {campaign} {stage}: world and Embree scene ({faces:,} triangles) built in "
            f"{time.perf_counter() - t0:.1f} s ({time.process_time() - c0:.1f} s CPU, all threads)"
        )
        for sensor in SENSORS:
            _render(scene, renderer, sensor, trajectory, float(starts[0]))  # warm caches
            run = SensorRun([], [], [], 0)
            for start in starts:
                t0, c0 = time.perf_counter(), time.process_time()
                scan = _render(scene, renderer, sensor, trajectory, float(start))
                run.cpu_ms.append(1e3 * (time.process_time() - c0))
                run.wall_ms.append(1e3 * (time.perf_counter() - t0))
                run.points.append(len(scan))
                run.rays = scan.n_rays
            runs[(sensor, campaign)] = run

    # the oracle on the densest world, every oracle_step-th ray of one frame per sensor
    scene = SceneCaster(renderer.scene(DENSEST).world, backend="numpy")
    oracle: dict[str, tuple[float, str]] = {}
    for sensor in SENSORS:
        mount = next(s for s in cfg.sensors if s.name == sensor)
        start = float(starts[len(starts) // 2])
        subset = _every(
            sensor_model(mount.model).pattern(round(start / FRAME_PERIOD_S)), oracle_step
        )
        c0 = time.process_time()
        slow = _render(scene, renderer, sensor, trajectory, start, subset)
        per_ray = (time.process_time() - c0) / subset.size
        fast = _render(renderer.scene(DENSEST), renderer, sensor, trajectory, start, subset)
        if len(fast) == len(slow):
            diff = float(np.abs(fast.points[:, :3] - slow.points[:, :3]).max()) if len(fast) else 0
            agree = f"same {len(fast)} points, max diff {diff:.1e} m"
        else:
            agree = f"{len(slow)} vs {len(fast)} points"
        oracle[sensor] = (
            1e3 * per_ray * runs[(sensor, DENSEST)].rays,
            f"{subset.size} rays, {agree}",
        )

    print()
    print("Render speed per scan, CPU time of one core (median over the frames; no file writing)")
    head = " | ".join(f"{STAGES[c]:>12}" for c in STAGES)
    print(
        f"| sensor  |  rays | {head} | scans/s/core (pre-harvest) | numpy oracle "
        "| oracle / embree |"
    )
    print("|---|---:|" + "---:|" * len(STAGES) + "---:|---:|---:|")
    for sensor, label in SENSORS.items():
        cells = " | ".join(f"{statistics.median(runs[(sensor, c)].cpu_ms):9.1f} ms" for c in STAGES)
        ms = statistics.median(runs[(sensor, DENSEST)].cpu_ms)
        slow_ms, _ = oracle[sensor]
        print(
            f"| {label:7} | {runs[(sensor, DENSEST)].rays:5d} | {cells} | {1e3 / ms:26.1f} | "
            f"{slow_ms / 1e3:10.1f} s | {slow_ms / ms:14.0f}x |"
        )
    print(
        "oracle: the numpy brute-force caster in the same render_scan on every "
        f"{oracle_step}-th ray of one pre-harvest frame, extrapolated to the full frame by rays;"
    )
    for sensor, label in SENSORS.items():
        print(f"  {label}: {oracle[sensor][1]} (oracle vs Embree on the same rays)")
    rate = 1e3 / statistics.median(runs[("velodyne", DENSEST)].cpu_ms)
    verdict = "met" if rate >= 50 else "NOT met"
    print(f"target >= 50 scans/s/core for the VLP-16: {verdict} ({rate:.1f} on pre-harvest)")
    wall = {s: statistics.median(runs[(s, DENSEST)].wall_ms) for s in SENSORS}
    print(
        "wall time per pre-harvest scan on this machine now: "
        + ", ".join(f"{SENSORS[s]} {wall[s]:.1f} ms" for s in SENSORS)
        + f" (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )

    print()
    print("Points per scan (mean +- std over the frames)")
    print("| sensor  | " + " | ".join(f"{STAGES[c]:>16}" for c in STAGES) + " |")
    print("|---|" + "---:|" * len(STAGES))
    for sensor, label in SENSORS.items():
        cells = " | ".join(
            f"{np.mean(runs[(sensor, c)].points):8,.0f} +- {np.std(runs[(sensor, c)].points):5,.0f}"
            for c in STAGES
        )
        print(f"| {label:7} | {cells} |")


def _scan_bytes(root: Path, scan_format: str) -> int:
    return sum(p.stat().st_size for p in root.rglob(f"*.{scan_format}") if p.is_file())


def bench_pipeline(scans: int) -> None:
    cfg = with_selection(get_preset("demo"), campaigns=["08"])
    trajectory = cfg.trajectory.model_copy(update={"max_scans_per_run": scans})
    cfg = cfg.model_copy(update={"trajectory": trajectory})
    print()
    print(
        "Pipeline: simulate() on the demo preset, campaign 08 (render + write, Livox and "
        "Velodyne),\nthe compact npz scans (default) against the TEMPO-VINE CSV text, same scans"
    )
    print(
        f"{'format':>6} {'workers':>7} {'scans':>6} {'wall s':>7} {'scans/s':>8} "
        f"{'render ms':>9} {'write ms':>8} {'bytes/scan':>11} {'bytes/point':>11}"
    )
    measured: dict[tuple[str, int], tuple[float, int, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            for scan_format in ("csv", "npz"):
                out = Path(tmp) / f"{scan_format}-w{workers}"
                config = cfg.model_copy(update={"scan_format": scan_format})
                result = simulate(config, out=out, workers=workers, progress=False)
                t, n = result.timings, result.n_scans
                size = _scan_bytes(out, scan_format)
                measured[(scan_format, workers)] = (result.render_s, size, t["write_cpu_s"] / n)
                print(
                    f"{scan_format:>6} {workers:>7} {n:>6} {result.render_s:>7.1f} "
                    f"{result.scans_per_second:>8.1f} {1e3 * t['render_cpu_s'] / n:>9.1f} "
                    f"{1e3 * t['write_cpu_s'] / n:>8.1f} {size / n:>11,.0f} "
                    f"{size / result.n_points:>11.2f}"
                )
    csv_wall, csv_bytes, csv_write = measured[("csv", 2)]
    npz_wall, npz_bytes, npz_write = measured[("npz", 2)]
    print(
        f"  npz / csv at 2 workers: {npz_bytes / csv_bytes:.3f}x the bytes, "
        f"{npz_wall / csv_wall:.2f}x the wall time, {npz_write / csv_write:.2f}x the write CPU"
    )
    speed_up = measured[("npz", 1)][0] / npz_wall
    print(f"  speed-up with 2 workers (npz): {speed_up:.2f}x (on {os.cpu_count()} cores)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=20, help="frames per sensor and stage")
    parser.add_argument("--oracle-step", type=int, default=256, help="oracle casts every N-th ray")
    parser.add_argument("--pipeline-scans", type=int, default=40, help="scans per run and sensor")
    parser.add_argument("--skip-pipeline", action="store_true")
    parser.add_argument("--skip-sensors", action="store_true")
    parser.add_argument(
        "--realism", metavar="DIR", default=None, help="dataset to print the realism figures of"
    )
    args = parser.parse_args()
    if not args.skip_sensors:
        bench_sensors(args.scans, args.oracle_step)
    if not args.skip_pipeline:
        bench_pipeline(args.pipeline_scans)
    if args.realism is not None:
        from vinelpr.experiments.realism import write_realism

        print(f"\nrealism figures of {args.realism} (also written to its realism.json)")
        print(write_realism(args.realism))


if __name__ == "__main__":
    main()
