"""Seasons seen by the VLP-16 from fixed poses inside the rows: the canopy closes in."""

from __future__ import annotations

import numpy as np

from vinelpr.sim import get_preset
from vinelpr.sim.plan import sensor_mount
from vinelpr.sim.presets import with_selection
from vinelpr.sim.renderer import FrameRenderer
from vinelpr.sim.scan import label_of, render_scan
from vinelpr.sim.sensors import sensor_model

STAGES = {"02": "early_growth", "05": "flowering", "08": "pre_harvest"}


def test_vlp16_range_falls_and_canopy_share_rises_from_early_growth_to_pre_harvest() -> None:
    cfg = with_selection(get_preset("tiny"), campaigns=list(STAGES))
    renderer = FrameRenderer(cfg)
    # one run's poses for every campaign: the permanent layout is the same, so the
    # three scans of a pose differ only by the season (noise streams fixed per pose)
    trajectory = renderer.trajectory("08", "vineyard", "run1")
    corridors = np.unique(trajectory.segment[trajectory.segment >= 0])
    assert corridors.size >= 2
    times = [float(np.median(trajectory.time[trajectory.segment == c])) for c in corridors]
    sensor = sensor_model("vlp16")
    mount = sensor_mount(next(s for s in cfg.sensors if s.model == "vlp16"))
    canopy = [label_of("leaf"), label_of("bunch")]
    mean_range, canopy_share = [], []
    for campaign, stage in STAGES.items():
        scene = renderer.scene(campaign)
        assert scene.world.phenology.stage == stage
        ranges, shares = [], []
        for k, t in enumerate(times):
            scan = render_scan(
                scene, sensor, sensor.pattern(k), mount, trajectory, t, np.random.default_rng(k)
            )
            ranges.append(np.hypot(scan.points[:, 0], scan.points[:, 1]).mean())
            shares.append(np.isin(scan.label, canopy).mean())
        mean_range.append(ranges)
        canopy_share.append(shares)
    r = np.array(mean_range)  # (stage, pose)
    c = np.array(canopy_share)
    # at every pose, each stage sees nearer and more canopy than the one before
    assert np.all(r[1:] < 0.85 * r[:-1]), r
    assert np.all(c[1:] > c[:-1] + 0.1), c
    # early growth: the thin canopy hides little; pre-harvest: most returns are canopy
    assert np.all(c[0] < 0.1) and np.all(c[-1] > 0.5)
