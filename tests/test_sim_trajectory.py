"""Routes, trajectories, scan keeping and the RTK-like GPS of the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.sim.config import (
    BlockConfig,
    CampaignConfig,
    GpsConfig,
    GroundConfig,
    LandmarkConfig,
    SimConfig,
    TrajectoryConfig,
)
from vinelpr.sim.gps import RTK_FIXED, RTK_FLOAT, simulate_gps
from vinelpr.sim.layout import build_layout
from vinelpr.sim.plan import plan_runs
from vinelpr.sim.presets import DEFAULT_MOUNTS, default_campaigns
from vinelpr.sim.seeding import rng_for
from vinelpr.sim.trajectory import BASE_HEIGHT_M, Trajectory, build_trajectory, route_legs


def _config(campaigns: tuple[CampaignConfig, ...] | None = None, **trajectory: object) -> SimConfig:
    options = {"run1_rows": 8, "run2_rows": 8, "run2_reversed": 4, "run3_rows": 3}
    options.update(trajectory)
    return SimConfig(
        block=BlockConfig(n_rows=9, row_length_m=(20.0, 22.0)),
        ground=GroundConfig(margin_m=5.0),
        landmarks=LandmarkConfig(buildings=0, trees=0, shed=False, vehicle=False, fence=False),
        headland_m=10.0,
        sensors=(DEFAULT_MOUNTS["livox"], DEFAULT_MOUNTS["velodyne"]),
        trajectory=TrajectoryConfig(**options),  # type: ignore[arg-type]
        campaigns=campaigns or (CampaignConfig(id="05", date="2025-06-25"),),
    )


def _directions(traj: Trajectory) -> dict[int, int]:
    """Direction (+1 north, -1 south) in which each corridor was driven."""
    out = {}
    vy = np.gradient(traj.xyz[:, 1], traj.time)
    for corridor in np.unique(traj.segment[traj.segment >= 0]):
        out[int(corridor)] = int(np.sign(vy[traj.segment == corridor].mean()))
    return out


def test_run2_drives_its_last_four_rows_against_run1() -> None:
    legs1, closed1 = route_legs("run1", TrajectoryConfig(), 11, "vineyard")
    legs2, closed2 = route_legs("run2", TrajectoryConfig(), 11, "vineyard")
    assert [leg.corridor for leg in legs1] == list(range(10)) and not closed1
    assert sorted(leg.corridor for leg in legs2) == list(range(8)) and not closed2
    run1 = {leg.corridor: leg.direction for leg in legs1}
    run2 = {leg.corridor: leg.direction for leg in legs2}
    assert [run2[c] == run1[c] for c in range(8)] == [True] * 4 + [False] * 4
    # and the driven trajectories agree with the routes
    cfg = _config()
    layout = build_layout(cfg)
    t1 = build_trajectory("run1", layout.trellis, layout.ground, cfg.trajectory, rng_for(0, "a"))
    t2 = build_trajectory("run2", layout.trellis, layout.ground, cfg.trajectory, rng_for(0, "b"))
    d1, d2 = _directions(t1), _directions(t2)
    assert sorted(d1) == sorted(d2) == list(range(8))
    assert [d2[c] == d1[c] for c in range(8)] == [True] * 4 + [False] * 4


def test_run3_is_a_closed_three_row_loop_and_starts_in_campaign_05() -> None:
    cfg = _config()
    layout = build_layout(cfg)
    traj = build_trajectory("run3", layout.trellis, layout.ground, cfg.trajectory, rng_for(0, "c"))
    assert traj.closed and sorted(_directions(traj)) == [0, 1, 2]
    assert np.linalg.norm(traj.xyz[-1, :2] - traj.xyz[0, :2]) < 0.3
    table = default_campaigns()
    assert [c.id for c in table if "run3" in c.runs] == ["05", "06", "07", "08", "09", "10"]
    both = tuple(c for c in table if c.id in ("04", "05"))
    plans = plan_runs(_config(both, max_scans_per_run=2), layout)
    assert sorted(p.folder for p in plans) == [
        "run1_04_v",
        "run1_05_v",
        "run2_04_v",
        "run2_05_v",
        "run3_05_v",
    ]


def test_robot_drives_about_one_metre_per_second_on_the_ground() -> None:
    cfg = _config()
    layout = build_layout(cfg)
    traj = build_trajectory("run1", layout.trellis, layout.ground, cfg.trajectory, rng_for(0, "d"))
    speed = np.linalg.norm(np.gradient(traj.xyz[:, :2], traj.time, axis=0), axis=1)
    in_row = traj.segment >= 0
    assert np.median(speed[in_row]) == pytest.approx(1.0, abs=0.1)
    assert np.median(speed[~in_row]) < np.median(speed[in_row])
    cx = layout.trellis.corridor_x
    lateral = traj.xyz[in_row, 0] - cx[traj.segment[in_row]]
    assert 0.01 < lateral.std() < 0.2
    ground = layout.ground.height(traj.xyz[:, 0], traj.xyz[:, 1])
    assert np.abs(traj.xyz[:, 2] - ground - BASE_HEIGHT_M).max() < 0.05
    assert np.abs(np.degrees(traj.rpy[:, :2])).max() < 8.0


def test_scans_are_kept_about_every_metre_of_gps_travel() -> None:
    cfg = _config(run1_rows=2)
    layout = build_layout(cfg)
    plan = next(p for p in plan_runs(cfg, layout) if p.kind == "run1")
    travelled = np.interp(plan.frames[0].start_s, plan.gps.time, plan.gps.travelled())
    steps = np.diff(travelled)
    assert np.median(steps) == pytest.approx(1.0, abs=0.1)
    assert plan.frames[0].frame_index.size == pytest.approx(plan.trajectory.length, rel=0.1)
    # the second sensor takes its own frame nearest each kept frame (not synchronised)
    lag = plan.frames[1].start_s[:20] - plan.frames[0].start_s[:20]
    assert np.all(np.abs(lag) <= 0.05 + 1e-9) and np.any(lag != 0)
    assert np.all(np.diff(plan.frames[0].timestamp_ns) > 0)


def _straight(duration: float = 900.0) -> Trajectory:
    t = np.arange(0.0, duration, 0.02)
    xyz = np.stack([np.zeros_like(t), t, np.zeros_like(t)], 1)
    rpy = np.zeros((t.size, 3))
    rpy[:, 2] = np.pi / 2
    return Trajectory(t, xyz, rpy, t.copy(), np.zeros(t.size, dtype=np.int64), (), False)


def test_gps_noise_statistics_and_float_segments() -> None:
    cfg = GpsConfig(float_per_hour=40.0, float_duration_s=(20.0, 40.0), antenna_height_m=0.0)
    gps = simulate_gps(_straight(), cfg, rng_for(7, "gps"))
    assert set(np.unique(gps.status).tolist()) == {RTK_FIXED, RTK_FLOAT}
    fixed = gps.status == RTK_FIXED
    err = gps.error
    assert np.abs(err[fixed, :2].mean(0)).max() < 0.002
    assert err[fixed, 0].std() == pytest.approx(cfg.sigma_fixed_m, rel=0.1)
    assert err[fixed, 1].std() == pytest.approx(cfg.sigma_fixed_m, rel=0.1)
    assert err[fixed, 2].std() == pytest.approx(2 * cfg.sigma_fixed_m, rel=0.1)
    floating = ~fixed
    assert 0.05 < floating.mean() < 0.6
    rms = np.sqrt((err[floating, :2] ** 2).mean())
    assert rms == pytest.approx(cfg.float_sigma_m, rel=0.45)
    assert np.all(gps.sigma_h[floating] > gps.sigma_h[fixed].max())
    assert np.diff(gps.time).max() == pytest.approx(0.1)
    quiet = simulate_gps(
        _straight(300.0), cfg.model_copy(update={"float_per_hour": 0.0}), rng_for(7, "q")
    )
    assert np.all(quiet.status == RTK_FIXED)
