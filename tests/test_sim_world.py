"""The simulated world: permanent layout, seasonal canopy, partial re-seeding of foliage."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.errors import ConfigError
from vinelpr.sim.config import (
    BlockConfig,
    CampaignConfig,
    GroundConfig,
    LandmarkConfig,
    SimConfig,
    TrajectoryConfig,
)
from vinelpr.sim.layout import build_layout
from vinelpr.sim.phenology import DEFAULT_CAMPAIGNS, phenology_for_date, stage_for_date
from vinelpr.sim.presets import DEFAULT_MOUNTS
from vinelpr.sim.world import MATERIALS, World, build_world

PERMANENT = (
    "ground", "post", "end_post", "trunk", "cordon", "wire", "building", "roof", "shed",
    "vehicle", "tree_trunk", "tree_leaf", "fence",
)  # fmt: skip


def _config(seed: int = 0, campaigns: tuple[CampaignConfig, ...] | None = None) -> SimConfig:
    return SimConfig(
        seed=seed,
        block=BlockConfig(n_rows=3, row_length_m=(18.0, 20.0)),
        ground=GroundConfig(margin_m=5.0),
        landmarks=LandmarkConfig(buildings=1, trees=1),
        headland_m=12.0,
        sensors=(DEFAULT_MOUNTS["livox"],),
        trajectory=TrajectoryConfig(run1_rows=2, run2_rows=2, run2_reversed=2),
        campaigns=campaigns or (CampaignConfig(id="01", date="2025-02-15"),),
    )


def _surfaces(world: World, name: str) -> list[np.ndarray]:
    index = [m.name for m in MATERIALS].index(name)
    return [s.mesh.vertices for s in world.solid + world.porous if s.material == index]


def _leaf_stats(cfg: SimConfig, date: str) -> tuple[float, float, float]:
    layout = build_layout(cfg)
    world = build_world(cfg, layout, CampaignConfig(id="04", date=date))
    centres = world.canopy_leaves.mesh.triangles().mean(1)
    height = centres[:, 2] - layout.ground.height(centres[:, 0], centres[:, 1])
    rows = layout.trellis.row_x
    across = np.abs(centres[:, :1] - rows[None, :]).min(1)
    length = float((layout.trellis.row_y1 - layout.trellis.row_y0).sum())
    extent = float(np.percentile(height, 97) - np.percentile(height, 3))
    return centres.shape[0] / length, extent, float(np.percentile(across, 95))


def test_canopy_density_height_and_width_grow_with_the_date() -> None:
    cfg = _config()
    stats = [_leaf_stats(cfg, d) for d in ("2025-02-15", "2025-04-15", "2025-06-25", "2025-08-20")]
    density, extent, width = (np.array(s) for s in zip(*stats, strict=True))
    assert np.all(np.diff(density) > 0) and density[-1] > 5 * density[0]
    assert np.all(np.diff(extent) > 0)
    assert np.all(np.diff(width) > 0)
    for (_, ext, wid), date in zip(
        (stats[0], stats[-1]), ("2025-02-15", "2025-08-20"), strict=True
    ):
        p = phenology_for_date(date)
        assert ext == pytest.approx(p.canopy_top_m - p.canopy_bottom_m, rel=0.2)
        assert wid <= p.half_width_m + 0.05
    late = phenology_for_date("2025-08-20")
    assert (late.canopy_bottom_m, late.canopy_top_m, late.half_width_m) == pytest.approx(
        (0.70, 2.0, 0.35)
    )


def test_bunches_hang_only_between_fruit_set_and_harvest() -> None:
    cfg = _config()
    layout = build_layout(cfg)
    counts = {
        date: sum(
            v.shape[0]
            for v in _surfaces(
                build_world(cfg, layout, CampaignConfig(id="02", date=date)), "bunch"
            )
        )
        for date in ("2025-04-15", "2025-08-20", "2025-11-10")
    }
    assert counts["2025-08-20"] > 0
    assert counts["2025-04-15"] == 0 and counts["2025-11-10"] == 0


def test_permanent_structure_is_shared_and_foliage_changes_between_campaigns() -> None:
    cfg = _config()
    layout = build_layout(cfg)
    early = build_world(cfg, layout, CampaignConfig(id="02", date="2025-03-15"))
    late = build_world(cfg, layout, CampaignConfig(id="08", date="2025-08-20"))
    for name in PERMANENT:
        a, b = _surfaces(early, name), _surfaces(late, name)
        assert len(a) == len(b)
        for va, vb in zip(a, b, strict=True):
            np.testing.assert_array_equal(va, vb)
    assert not np.array_equal(_surfaces(early, "grass")[0], _surfaces(late, "grass")[0])
    assert early.canopy_leaves.count != late.canopy_leaves.count


def test_a_campaign_reseeds_only_part_of_the_foliage() -> None:
    cfg = _config()
    layout = build_layout(cfg)
    a = build_world(cfg, layout, CampaignConfig(id="05", date="2025-06-25")).canopy_leaves
    b = build_world(cfg, layout, CampaignConfig(id="06", date="2025-06-25")).canopy_leaves
    key_a = {tuple(r) for r in np.round(a.mesh.triangles().reshape(-1, 9), 6)}
    key_b = {tuple(r) for r in np.round(b.mesh.triangles().reshape(-1, 9), 6)}
    shared = len(key_a & key_b) / len(key_a)
    kept = 1.0 - cfg.foliage_reseed_fraction
    # the shared leaves are the permanent pool, thinned by each campaign's vigour modulation
    assert shared == pytest.approx(kept, abs=0.12)
    assert a.permanent.mean() == pytest.approx(kept, abs=0.05)
    assert 0.8 < a.count / b.count < 1.25


def test_layout_is_fixed_by_the_seed() -> None:
    one, again, other = build_layout(_config(3)), build_layout(_config(3)), build_layout(_config(4))
    np.testing.assert_array_equal(one.trellis.post_xy, again.trellis.post_xy)
    np.testing.assert_array_equal(one.trellis.vine_alive, again.trellis.vine_alive)
    np.testing.assert_array_equal(one.ground.roughness, again.ground.roughness)
    assert not np.array_equal(one.trellis.post_xy, other.trellis.post_xy)


def test_rows_posts_and_missing_vines_follow_the_block_config() -> None:
    cfg = _config(1).model_copy(
        update={
            "block": BlockConfig(n_rows=6, row_length_m=(99.0, 107.0), missing_vine_fraction=0.08)
        }
    )
    block = build_layout(cfg).trellis
    spacing = np.diff(block.row_x)
    assert np.all((spacing >= 2.3) & (spacing <= 2.6))
    length = block.row_y1 - block.row_y0
    assert np.all((length >= 99.0) & (length <= 107.0))
    for r in range(6):
        ys = np.sort(block.post_xy[block.post_row == r, 1])
        assert ys[0] == pytest.approx(block.row_y0[r]) and ys[-1] == pytest.approx(block.row_y1[r])
        assert np.all((np.diff(ys) >= 4.8) & (np.diff(ys) <= 6.2))
    ends = block.post_is_end
    assert ends.sum() == 12 and np.all(block.post_radius[ends] > block.post_radius[~ends].max())
    assert (~block.vine_alive).mean() == pytest.approx(0.08, abs=0.03)
    assert np.all(block.vine_vigour[~block.vine_alive] == 0)


def test_default_campaign_table_stages_follow_the_dates() -> None:
    for _, date, stage, _ in DEFAULT_CAMPAIGNS:
        assert stage_for_date(date) == stage
    with pytest.raises(ConfigError):
        phenology_for_date("2025-13-01")


def test_grass_changes_with_the_season() -> None:
    spring, summer = phenology_for_date("2025-04-15"), phenology_for_date("2025-08-20")
    assert spring.grass_height_m > summer.grass_height_m
    assert spring.grass_hit_probability > summer.grass_hit_probability
    cfg = _config()
    layout = build_layout(cfg)
    index = [m.name for m in MATERIALS].index("grass")
    for date, p in (("2025-04-15", spring), ("2025-08-20", summer)):
        world = build_world(cfg, layout, CampaignConfig(id="03", date=date))
        grass = next(s for s in world.porous if s.material == index)
        tops = grass.mesh.triangles().mean(1)
        above = tops[:, 2] - layout.ground.height(tops[:, 0], tops[:, 1])
        assert np.percentile(above, 90) <= 1.4 * p.grass_height_m
        assert grass.hit_probability.max() <= 0.95
