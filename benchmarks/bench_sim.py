"""Simulator speed: Embree vs the numpy oracle caster, and scans/s of the whole pipeline.

1. Ray casting. The world of one demo campaign (pre-harvest, the densest canopy)
   and a VLP-16 frame from a pose inside a row. Embree casts the full frame
   against the full scene. For the ratio, both casters take the same subset of the
   rays against the same scene cropped to a few metres around the sensor (the
   brute-force oracle cannot take the full scene in reasonable time).
2. Pipeline. ``simulate`` on part of the demo preset (render + write, Livox and
   Velodyne) with 1 and with 2 worker processes; scans/s and the speed-up.

    python benchmarks/bench_sim.py [--scans 40] [--repeats 5] [--crop 6] [--ray-step 16]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from vinelpr.sim import get_preset, simulate
from vinelpr.sim.meshing import Mesh
from vinelpr.sim.pipeline import FrameRenderer
from vinelpr.sim.plan import sensor_mount
from vinelpr.sim.presets import with_selection
from vinelpr.sim.raycast import EmbreeCaster, NumpyCaster
from vinelpr.sim.sensors import sensor_model
from vinelpr.sim.trajectory import pose_matrices


def _median_time(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_casting(repeats: int, crop_m: float, ray_step: int) -> None:
    cfg = with_selection(get_preset("demo"), campaigns=["08"])
    renderer = FrameRenderer(cfg)
    scene = renderer.scene("08")
    traj = renderer.trajectory("08", "vineyard", "run1")
    t0 = float(traj.time[np.flatnonzero(traj.segment >= 0)[len(traj.time) // 4]])
    mount = sensor_mount(next(s for s in cfg.sensors if s.name == "velodyne"))
    pattern = sensor_model("vlp16").pattern(0)
    xyz, rpy = traj.pose(np.array([t0]))
    R = pose_matrices(rpy)[0] @ mount[:3, :3]
    origin = xyz[0] + pose_matrices(rpy)[0] @ mount[:3, 3]
    dirs = pattern.directions() @ R.T
    origins = np.broadcast_to(origin, dirs.shape)
    n_faces = scene.solid.n_faces
    scene.solid.intersect(origins[:1], dirs[:1], 1.0)  # the BVH is built on the first query
    full = _median_time(lambda: scene.solid.intersect(origins, dirs, 130.0), repeats)
    print(
        f"embree, full scene ({n_faces:,} triangles), {pattern.size:,} rays: "
        f"{full * 1e3:.1f} ms/scan"
    )

    meshes = [s.mesh for s in scene.world.solid]
    cropped = []
    for mesh in meshes:
        tri = mesh.triangles()
        near = np.linalg.norm(tri.mean(1) - origin, axis=1) < crop_m
        if near.any():
            cropped.append(Mesh(tri[near].reshape(-1, 3), np.arange(3 * near.sum()).reshape(-1, 3)))
    o, d = origins[::ray_step], dirs[::ray_step]
    fast, slow = EmbreeCaster(cropped), NumpyCaster(cropped)
    t_fast = _median_time(lambda: fast.intersect(o, d, crop_m), repeats)
    t_slow = _median_time(lambda: slow.intersect(o, d, crop_m), max(1, repeats // 2))
    a, b = fast.intersect(o, d, crop_m), slow.intersect(o, d, crop_m)
    both = a.hit & b.hit
    agree = float(np.abs(a.distance[both] - b.distance[both]).max()) if both.any() else 0.0
    per_ray = (t_slow / o.shape[0]) / (t_fast / o.shape[0])
    print(
        f"cropped scene ({fast.n_faces:,} triangles within {crop_m:g} m), {o.shape[0]:,} rays: "
        f"embree {t_fast * 1e3:.2f} ms, numpy {t_slow * 1e3:.0f} ms -> numpy/embree = "
        f"{per_ray:.0f}x (max distance difference {agree:.1e} m)"
    )
    estimate = t_slow / o.shape[0] * pattern.size * (n_faces / max(fast.n_faces, 1))
    print(f"numpy caster on a full scan would take about {estimate:.0f} s ({estimate / full:.0f}x)")


def bench_pipeline(scans: int) -> None:
    cfg = with_selection(get_preset("demo"), campaigns=["08"])
    trajectory = cfg.trajectory.model_copy(update={"max_scans_per_run": scans})
    cfg = cfg.model_copy(update={"trajectory": trajectory})
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            result = simulate(cfg, out=Path(tmp) / f"w{workers}", workers=workers, progress=False)
            rates[workers] = result.scans_per_second
            print(
                f"pipeline, {workers} worker(s): {result.n_scans} scans in {result.render_s:.1f} s "
                f"= {result.scans_per_second:.1f} scans/s ({result.n_points / result.n_scans:,.0f} "
                "points per scan, render + CSV write)"
            )
    print(f"speed-up with 2 workers: {rates[2] / rates[1]:.2f}x (on {os.cpu_count()} cores)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=40, help="scans per run and sensor")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--crop", type=float, default=6.0, help="crop radius (m) for the ratio")
    parser.add_argument("--ray-step", type=int, default=16, help="use every N-th ray for the ratio")
    args = parser.parse_args()
    bench_casting(args.repeats, args.crop, args.ray_step)
    bench_pipeline(args.scans)


if __name__ == "__main__":
    main()
