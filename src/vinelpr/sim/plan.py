"""Planning a simulated dataset: runs, their trajectories and GPS, and the frames to keep.

Planning is cheap and deterministic: the worker processes rebuild the same
trajectories from the same seeds instead of receiving them.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

import numpy as np

from vinelpr.datasets.layouts.blt import session_name
from vinelpr.datasets.layouts.tempo_vine import run_name
from vinelpr.errors import ConfigError
from vinelpr.sim.config import CampaignConfig, SensorConfig, SimConfig
from vinelpr.sim.gps import SimulatedGps, simulate_gps
from vinelpr.sim.layout import Layout
from vinelpr.sim.seeding import rng_for
from vinelpr.sim.trajectory import Trajectory, build_trajectory

__all__ = [
    "FRAME_PERIOD_S",
    "RunPlan",
    "SensorFrames",
    "plan_runs",
    "run_trajectory",
    "sensor_mount",
]

FRAME_PERIOD_S = 0.1


@dataclass(frozen=True)
class SensorFrames:
    """The frames of one sensor kept for one run."""

    sensor: str
    frame_index: np.ndarray  # (S,) int64 index of the frame in the sensor's stream
    start_s: np.ndarray  # (S,) frame start, seconds from the run start
    timestamp_ns: np.ndarray  # (S,) int64 absolute frame start


@dataclass(frozen=True)
class RunPlan:
    """One run of one campaign on one site."""

    campaign: CampaignConfig
    site: str  # vineyard / pergola (TEMPO-VINE) or the BLT site name
    block: str  # "vineyard" or "pergola": the row block driven
    kind: str  # run1 / run2 / run3 / loop
    folder: str  # run folder (run1_05_v) or BLT session (2022-03-23-08-15-00)
    start_ns: int
    trajectory: Trajectory
    gps: SimulatedGps
    frames: tuple[SensorFrames, ...]

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.campaign.id, self.block, self.kind)


def sensor_mount(sensor: SensorConfig) -> np.ndarray:
    """Base -> sensor transform (4x4) of a mount: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = np.deg2rad(sensor.rpy_deg)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rot = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = sensor.xyz_m
    return out


def run_trajectory(
    cfg: SimConfig, layout: Layout, campaign: str, block: str, kind: str
) -> Trajectory:
    """The trajectory of one run (same seeds in every process)."""
    blocks = layout.blocks()
    if block not in blocks:
        raise ConfigError(f"the layout has no {block!r} block")
    rng = rng_for(cfg.seed, "trajectory", campaign, block, kind)
    return build_trajectory(kind, blocks[block], layout.ground, cfg.trajectory, rng, site=block)


def _start_time(cfg: SimConfig, campaign: CampaignConfig, index: int) -> _dt.datetime:
    day = _dt.date.fromisoformat(campaign.date)
    clock = _dt.time.fromisoformat(cfg.trajectory.start_time_utc)
    start = _dt.datetime.combine(day, clock, tzinfo=_dt.timezone.utc)
    return start + _dt.timedelta(seconds=index * cfg.trajectory.run_gap_s)


def _every_metre(xy: np.ndarray, spacing: float, limit: int | None) -> np.ndarray:
    """Indices of positions at least ``spacing`` from the previous kept one (first kept)."""
    keep = [0]
    last_x, last_y = float(xy[0, 0]), float(xy[0, 1])
    for i, (x, y) in enumerate(xy.tolist()):
        if limit is not None and len(keep) >= limit:
            break
        if math.hypot(x - last_x, y - last_y) >= spacing:
            keep.append(i)
            last_x, last_y = x, y
    return np.asarray(keep, dtype=np.int64)


def _keep_frames(
    cfg: SimConfig, traj: Trajectory, gps: SimulatedGps, start_ns: int
) -> tuple[SensorFrames, ...]:
    """Frames ``scan_spacing_m`` apart by GPS; other sensors take their nearest frame."""
    period = FRAME_PERIOD_S
    ref = cfg.sensors[0]
    n_ref = int(np.floor((traj.duration - ref.frame_phase_s - period) / period)) + 1
    if n_ref <= 0:
        raise ConfigError("a run is shorter than one frame")
    t_ref = ref.frame_phase_s + period * np.arange(n_ref)
    xy = np.stack([np.interp(t_ref, gps.time, gps.measured[:, k]) for k in range(2)], 1)
    keep = _every_metre(xy, cfg.trajectory.scan_spacing_m, cfg.trajectory.max_scans_per_run)
    out = []
    for sensor in cfg.sensors:
        n = int(np.floor((traj.duration - sensor.frame_phase_s - period) / period)) + 1
        index = np.clip(np.round((t_ref[keep] - sensor.frame_phase_s) / period), 0, n - 1)
        index = np.unique(index.astype(np.int64))
        start = sensor.frame_phase_s + period * index
        stamps = start_ns + np.round(start * 1e9).astype(np.int64)
        out.append(SensorFrames(sensor.name, index, start, stamps))
    return tuple(out)


def _runs_of(cfg: SimConfig, layout: Layout, campaign: CampaignConfig) -> list[tuple[str, str]]:
    """(block, kind) pairs of a campaign, vineyard first."""
    pairs = [("vineyard", kind) for kind in campaign.runs]
    if cfg.layout == "tempo_vine" and layout.pergola is not None:
        corridors = layout.pergola.corridor_x.size
        for kind in campaign.runs:
            if kind != "run3" or corridors >= cfg.trajectory.run3_rows:
                pairs.append(("pergola", kind))
    return pairs


def plan_runs(cfg: SimConfig, layout: Layout) -> list[RunPlan]:
    """Every run of every campaign, with its trajectory, GPS and kept frames."""
    plans = []
    for campaign in cfg.campaigns:
        for index, (block, kind) in enumerate(_runs_of(cfg, layout, campaign)):
            start = _start_time(cfg, campaign, index)
            start_ns = int(start.timestamp()) * 1_000_000_000
            traj = run_trajectory(cfg, layout, campaign.id, block, kind)
            gps = simulate_gps(traj, cfg.gps, rng_for(cfg.seed, "gps", campaign.id, block, kind))
            if cfg.layout == "blt":
                site, folder = cfg.site_name, session_name(start)
            else:
                site, folder = block, run_name(kind, campaign.id, block)
            plans.append(
                RunPlan(
                    campaign=campaign,
                    site=site,
                    block=block,
                    kind=kind,
                    folder=folder,
                    start_ns=start_ns,
                    trajectory=traj,
                    gps=gps,
                    frames=_keep_frames(cfg, traj, gps, start_ns),
                )
            )
    return plans
