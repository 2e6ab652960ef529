"""Named simulator configurations: ``tiny``, ``demo``, ``tempo-vine`` and ``blt``.

- ``tiny``: CI-sized (4 rows of about 30 m, two campaigns, a scan every 16 m:
  66 scans, a few seconds).
- ``demo``: the TEMPO-VINE geometry at a smaller count: 6 rows of 80-84 m, 2.3-2.6 m
  apart, 30 m headlands with the landmarks beyond them; one campaign per phenological
  stage of the paper (early growth, flowering, pre-harvest); run1 drives 5 corridors,
  run2 4 (the last 2 against run1), run3 3 as a loop; a scan every 3 m (about
  1,100 scans per sensor).
- ``tempo-vine``: full scale: 12 rows of 99-107 m, a pergola block, the ten
  campaigns of the default table, runs 1/2/3 as in TEMPO-VINE.
- ``blt``: a BLT-like dataset: 5 rows of about 50 m, closed loops, one Ouster
  OS1-16 about 1 m above the base, sessions across months.
"""

from __future__ import annotations

from collections.abc import Iterable

from vinelpr.errors import ConfigError
from vinelpr.sim.config import (
    BlockConfig,
    CampaignConfig,
    GroundConfig,
    LandmarkConfig,
    PergolaConfig,
    SensorConfig,
    SimConfig,
    TrajectoryConfig,
)
from vinelpr.sim.phenology import DEFAULT_CAMPAIGNS

__all__ = ["DEFAULT_MOUNTS", "PRESETS", "default_campaigns", "get_preset", "with_selection"]

#: Default mounting of each sensor on the robot base (x forward, y left, z up).
DEFAULT_MOUNTS: dict[str, SensorConfig] = {
    "livox": SensorConfig(name="livox", model="mid360", xyz_m=(0.30, 0.0, 0.70)),
    "velodyne": SensorConfig(
        name="velodyne",
        model="vlp16",
        xyz_m=(0.0, 0.02, 1.00),
        rpy_deg=(0.4, 1.5, 0.8),
        frame_phase_s=0.037,
    ),
    "ouster": SensorConfig(
        name="ouster", model="os1_16", xyz_m=(-0.15, 0.0, 0.85), frame_phase_s=0.061
    ),
}


def default_campaigns(ids: Iterable[str] | None = None) -> tuple[CampaignConfig, ...]:
    """Campaigns of the default table (all, or those in ``ids``); run3 from campaign 05."""
    wanted = None if ids is None else set(ids)
    out = []
    for cid, date, stage, run3 in DEFAULT_CAMPAIGNS:
        if wanted is None or cid in wanted:
            runs = ("run1", "run2", "run3") if run3 else ("run1", "run2")
            out.append(CampaignConfig(id=cid, date=date, stage=stage, runs=runs))  # type: ignore[arg-type]
    return tuple(out)


def _tiny(seed: int) -> SimConfig:
    return SimConfig(
        name="tiny",
        seed=seed,
        block=BlockConfig(n_rows=4, row_length_m=(28.0, 32.0)),
        ground=GroundConfig(margin_m=15.0),
        landmarks=LandmarkConfig(buildings=1, trees=2),
        headland_m=20.0,
        sensors=(DEFAULT_MOUNTS["livox"], DEFAULT_MOUNTS["velodyne"]),
        trajectory=TrajectoryConfig(
            run1_rows=3, run2_rows=2, run2_reversed=2, run3_rows=3, scan_spacing_m=16.0
        ),
        campaigns=default_campaigns(["03", "08"]),
    )


def _demo(seed: int) -> SimConfig:
    return SimConfig(
        name="demo",
        seed=seed,
        block=BlockConfig(n_rows=6, row_length_m=(80.0, 84.0)),
        ground=GroundConfig(margin_m=30.0),
        headland_m=30.0,
        sensors=(DEFAULT_MOUNTS["livox"], DEFAULT_MOUNTS["velodyne"]),
        trajectory=TrajectoryConfig(
            run1_rows=5, run2_rows=4, run2_reversed=2, run3_rows=3, scan_spacing_m=3.0
        ),
        campaigns=default_campaigns(["02", "05", "08"]),
    )


def _tempo_vine(seed: int) -> SimConfig:
    return SimConfig(
        name="tempo-vine",
        seed=seed,
        block=BlockConfig(n_rows=12),
        pergola=PergolaConfig(),
        sensors=(DEFAULT_MOUNTS["livox"], DEFAULT_MOUNTS["velodyne"]),
        trajectory=TrajectoryConfig(),
        campaigns=default_campaigns(),
    )


def _blt(seed: int) -> SimConfig:
    sessions = (
        ("01", "2022-03-23"),
        ("02", "2022-05-11"),
        ("03", "2022-06-22"),
        ("04", "2022-07-27"),
        ("05", "2022-09-07"),
    )
    return SimConfig(
        name="blt",
        layout="blt",
        seed=seed,
        site_name="ktima_gerovassiliou",
        origin_lat=40.4603,
        origin_lon=22.9286,
        heading_deg=-62.0,
        block=BlockConfig(n_rows=5, row_length_m=(48.0, 53.0), row_spacing_m=(2.2, 2.5)),
        ground=GroundConfig(slope_along=0.01, margin_m=30.0),
        landmarks=LandmarkConfig(buildings=2, trees=4, fence=False),
        sensors=(SensorConfig(name="ouster", model="os1_16", xyz_m=(0.0, 0.0, 1.0)),),
        trajectory=TrajectoryConfig(run1_rows=4, start_time_utc="08:15:00"),
        campaigns=tuple(CampaignConfig(id=i, date=d, runs=("loop",)) for i, d in sessions),
    )


PRESETS = {"tiny": _tiny, "demo": _demo, "tempo-vine": _tempo_vine, "blt": _blt}


def get_preset(name: str, seed: int = 0) -> SimConfig:
    """The configuration of preset ``name`` with root ``seed``."""
    try:
        factory = PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown simulator preset {name!r}; choose one of {sorted(PRESETS)}"
        ) from None
    return factory(seed)


def with_selection(
    cfg: SimConfig,
    *,
    seed: int | None = None,
    campaigns: Iterable[str] | None = None,
    sensors: Iterable[str] | None = None,
    scan_format: str | None = None,
) -> SimConfig:
    """``cfg`` with another seed or scan format, or restricted to some campaigns / sensors.

    Campaigns are the preset's own or, for the TEMPO-VINE layout, any of the default
    table; sensors are the preset's own or any of :data:`DEFAULT_MOUNTS`.
    """
    update: dict[str, object] = {}
    if seed is not None:
        update["seed"] = int(seed)
    if scan_format is not None:
        update["scan_format"] = scan_format
    if campaigns is not None:
        wanted = [f"{int(c):02d}" if str(c).isdigit() else str(c) for c in campaigns]
        known = {c.id: c for c in cfg.campaigns}
        if cfg.layout == "tempo_vine":  # any campaign of the default table may be picked
            known = {**{c.id: c for c in default_campaigns()}, **known}
        missing = [c for c in wanted if c not in known]
        if missing:
            raise ConfigError(
                f"campaigns {missing} are not in preset {cfg.name!r} (has {sorted(known)})"
            )
        if not wanted:
            raise ConfigError("no campaign selected")
        update["campaigns"] = tuple(known[c] for c in dict.fromkeys(wanted))
    if sensors is not None:
        own = {s.name: s for s in cfg.sensors}
        chosen = []
        for name in dict.fromkeys(sensors):
            if name in own:
                chosen.append(own[name])
            elif name in DEFAULT_MOUNTS:
                chosen.append(DEFAULT_MOUNTS[name])
            else:
                raise ConfigError(f"unknown sensor {name!r}; choose from {sorted(DEFAULT_MOUNTS)}")
        if not chosen:
            raise ConfigError("no sensor selected")
        update["sensors"] = tuple(chosen)
    if not update:
        return cfg
    data = cfg.model_dump()
    data.update(update)
    try:
        return SimConfig.model_validate(data)
    except ValueError as exc:
        raise ConfigError(f"invalid simulator selection: {exc}") from exc
