"""``FrameRenderer``: renders the frames of one simulator configuration.

It caches the layout, one campaign's world, the ray-casting scene of one run and the
trajectories, and writes chunks of frames (:class:`FrameJob`) for the pipeline
(:mod:`vinelpr.sim.pipeline`); the previews render single frames with it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from vinelpr.errors import ConfigError
from vinelpr.sim.config import SimConfig
from vinelpr.sim.layout import Layout, build_layout
from vinelpr.sim.output import write_scan_file
from vinelpr.sim.plan import run_trajectory, sensor_mount
from vinelpr.sim.scan import ScanPoints, SceneCaster, render_scan
from vinelpr.sim.seeding import rng_for
from vinelpr.sim.sensors import sensor_model
from vinelpr.sim.trajectory import Trajectory
from vinelpr.sim.variation import apply_run_variation
from vinelpr.sim.world import World, build_world

__all__ = ["ChunkStats", "FrameJob", "FrameRenderer"]


@dataclass(frozen=True)
class FrameJob:
    """A chunk of frames of one sensor in one run."""

    campaign: str
    block: str
    kind: str
    site: str
    folder: str
    sensor: str
    frame_index: tuple[int, ...]
    start_s: tuple[float, ...]
    timestamp_ns: tuple[int, ...]


@dataclass
class ChunkStats:
    """Scans and points written by a chunk, and the CPU seconds of its three phases."""

    scans: int = 0
    points: int = 0
    world_cpu_s: float = 0.0  # building the campaign's world and the run's ray-casting scene
    render_cpu_s: float = 0.0
    write_cpu_s: float = 0.0

    def add(self, other: ChunkStats) -> None:
        self.scans += other.scans
        self.points += other.points
        self.world_cpu_s += other.world_cpu_s
        self.render_cpu_s += other.render_cpu_s
        self.write_cpu_s += other.write_cpu_s


class FrameRenderer:
    """Renders frames of one configuration; caches the layout, one campaign world, the
    ray-casting scene of one run and the trajectories."""

    def __init__(self, cfg: SimConfig, root: Path | None = None, backend: str = "embree") -> None:
        self.cfg = cfg
        self.root = root
        self.backend = backend
        self.layout: Layout = build_layout(cfg)
        self._world_id: str | None = None
        self._world: World | None = None
        self._scene_id: tuple[str, str, str] | None = None
        self._scene: SceneCaster | None = None
        self._trajectories: dict[tuple[str, str, str], Trajectory] = {}
        self._sensors = {s.name: s for s in cfg.sensors}
        self._campaigns = {c.id: c for c in cfg.campaigns}

    def world(self, campaign: str) -> World:
        """The world of a campaign's date, before any run's variation (the last one is kept)."""
        if self._world_id != campaign or self._world is None:
            self._world = None  # free the previous world before building the next
            self._world = build_world(self.cfg, self.layout, self._campaigns[campaign])
            self._world_id = campaign
        return self._world

    def scene(self, campaign: str, block: str = "vineyard", kind: str = "run1") -> SceneCaster:
        """The ray caster of one run's world: the campaign's world with the run's wind,
        people and vehicles (the last one is kept)."""
        key = (campaign, block, kind)
        if self._scene_id != key or self._scene is None:
            self._scene = None
            rng = rng_for(self.cfg.seed, "variation", campaign, block, kind)
            world = apply_run_variation(self.world(campaign), self.layout, self.cfg.variation, rng)
            self._scene = SceneCaster(world, self.backend)
            self._scene_id = key
        return self._scene

    def trajectory(self, campaign: str, block: str, kind: str) -> Trajectory:
        key = (campaign, block, kind)
        if key not in self._trajectories:
            self._trajectories[key] = run_trajectory(self.cfg, self.layout, campaign, block, kind)
        return self._trajectories[key]

    def render_frame(
        self, campaign: str, block: str, kind: str, sensor: str, frame_index: int, start_s: float
    ) -> ScanPoints:
        """One frame of ``sensor`` in a run, starting ``start_s`` after the run start."""
        mount = self._sensors[sensor]
        model = sensor_model(mount.model)
        rng = rng_for(self.cfg.seed, "noise", campaign, block, kind, sensor, int(frame_index))
        return render_scan(
            self.scene(campaign, block, kind),
            model,
            model.pattern(int(frame_index)),
            sensor_mount(mount),
            self.trajectory(campaign, block, kind),
            float(start_s),
            rng,
        )

    def render(self, job: FrameJob) -> ChunkStats:
        """Render and write a chunk; returns what was written and the CPU time spent."""
        if self.root is None:
            raise ConfigError("this renderer has no output folder")
        t0 = time.process_time()
        self.scene(job.campaign, job.block, job.kind)
        self.trajectory(job.campaign, job.block, job.kind)
        stats = ChunkStats(scans=len(job.frame_index), world_cpu_s=time.process_time() - t0)
        for index, start, stamp in zip(job.frame_index, job.start_s, job.timestamp_ns, strict=True):
            t0 = time.process_time()
            scan = self.render_frame(job.campaign, job.block, job.kind, job.sensor, index, start)
            t1 = time.process_time()
            write_scan_file(
                self.cfg, self.root, job.site, job.folder, job.sensor, stamp, scan.points
            )
            stats.points += len(scan)
            stats.render_cpu_s += t1 - t0
            stats.write_cpu_s += time.process_time() - t1
        return stats
