"""Typed configuration of the vineyard simulator.

Every section is a frozen pydantic model that forbids unknown keys, so a preset
can be dumped to ``world.json`` and read back into an identical configuration.
Lengths are metres, angles degrees, times seconds, dates ``YYYY-MM-DD``.

Frames: the simulator works in a local *site frame* (x across the rows, y along
the rows, z up; origin at the south-west corner of the trellis block). The site
frame is turned by ``heading_deg`` (clockwise from north, the row direction) and
shifted to ``origin_lat/origin_lon`` when GPS fixes are written.
"""

from __future__ import annotations

import datetime as _dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from vinelpr.sim.sensors import SENSOR_MODELS

__all__ = [
    "SENSOR_MODELS",
    "BlockConfig",
    "CampaignConfig",
    "GpsConfig",
    "GroundConfig",
    "LandmarkConfig",
    "PergolaConfig",
    "SensorConfig",
    "SimConfig",
    "TrajectoryConfig",
    "VariationConfig",
]

#: A name of :data:`vinelpr.sim.sensors.SENSOR_MODELS` (re-exported here); an unknown
#: one fails validation with the list of names.
SensorModelName = Literal[SENSOR_MODELS]  # type: ignore[valid-type]

RunKind = Literal["run1", "run2", "run3", "loop"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BlockConfig(_Model):
    """A trellis (vertical shoot positioned) block of parallel vine rows."""

    n_rows: int = Field(12, ge=2, description="vine rows; the robot drives the n_rows-1 corridors")
    row_length_m: tuple[float, float] = (99.0, 107.0)
    row_spacing_m: tuple[float, float] = (2.3, 2.6)
    post_spacing_m: tuple[float, float] = (5.0, 6.0)
    vine_spacing_m: float = Field(1.0, gt=0.2)
    missing_vine_fraction: float = Field(0.06, ge=0.0, lt=1.0)
    cordon_height_m: float = Field(0.85, gt=0.2)
    wire_heights_m: tuple[float, ...] = (1.2, 1.5, 1.8)
    wire_radius_m: float = Field(0.00125, gt=0.0)
    post_height_m: float = Field(1.95, gt=0.5)
    end_post_height_m: float = Field(2.2, gt=0.5)
    end_post_lean_probability: float = Field(0.4, ge=0.0, le=1.0)

    @field_validator("row_length_m", "row_spacing_m", "post_spacing_m")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not 0 < value[0] <= value[1]:
            raise ValueError(f"expected 0 < low <= high, got {value}")
        return value


class PergolaConfig(_Model):
    """An overhead (pergola / tendone) block east of the trellis block."""

    n_rows: int = Field(5, ge=2)
    row_length_m: float = Field(60.0, gt=5.0)
    row_spacing_m: float = Field(3.2, gt=1.0)
    gap_m: float = Field(14.0, gt=2.0, description="distance from the trellis block's east row")
    post_spacing_m: float = Field(4.5, gt=1.0)
    canopy_height_m: float = Field(2.1, gt=1.0)


class GroundConfig(_Model):
    """Ground height field: a plane, seeded undulations and a small roughness."""

    slope_along: float = Field(0.02, description="rise per metre along the rows")
    slope_across: float = Field(0.008, description="rise per metre across the rows")
    undulation_m: float = Field(0.25, ge=0.0)
    undulation_wavelength_m: float = Field(35.0, gt=1.0)
    roughness_m: float = Field(0.015, ge=0.0)
    cell_m: float = Field(1.0, gt=0.1, description="height-field mesh resolution")
    margin_m: float = Field(45.0, ge=0.0, description="ground beyond the site's outer objects")


class LandmarkConfig(_Model):
    """Permanent non-vine objects around the block (part of the layout)."""

    buildings: int = Field(2, ge=0)
    shed: bool = True
    trees: int = Field(5, ge=0)
    vehicle: bool = True
    fence: bool = True


class VariationConfig(_Model):
    """What differs between the runs of one campaign (a revisit never sees the same world).

    Wind moves the canopy: every run draws a lean of the shoot tips downwind (uniform
    in ``wind_lean_m``) and a per-leaf flutter (standard deviation uniform in
    ``wind_flutter_m``); both grow with the leaf's height in the canopy. People stand
    beside the vines in random corridors and other vehicles park in the headlands;
    they change from run to run (still during a run).
    """

    wind_lean_m: tuple[float, float] = (0.0, 0.08)
    wind_flutter_m: tuple[float, float] = (0.005, 0.03)
    people: int = Field(2, ge=0, description="people standing in the corridors per run")
    vehicles: int = Field(1, ge=0, description="vehicles parked in the headlands per run")

    @field_validator("wind_lean_m", "wind_flutter_m")
    @classmethod
    def _range(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not 0 <= value[0] <= value[1]:
            raise ValueError(f"expected 0 <= low <= high, got {value}")
        return value


class SensorConfig(_Model):
    """One LiDAR: its model and its mounting on the robot base (base -> sensor)."""

    name: str = Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
        description="sensor name used in the output layout: livox, velodyne, ouster",
    )
    model: SensorModelName
    xyz_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_phase_s: float = Field(0.0, ge=0.0, lt=0.1, description="start of frames after 0.1 s")


class TrajectoryConfig(_Model):
    """How the robot drives: speed, wander, turns, routes and scan keeping."""

    speed_mps: float = Field(1.0, gt=0.05)
    turn_speed_mps: float = Field(0.6, gt=0.05)
    speed_jitter: float = Field(0.05, ge=0.0, lt=0.5)
    lateral_wander_m: float = Field(0.07, ge=0.0)
    heading_wander_deg: float = Field(1.0, ge=0.0)
    turn_radius_m: float = Field(1.6, gt=0.1)
    row_exit_m: float = Field(3.0, ge=0.0, description="drive this far past a row end")
    run1_rows: int = Field(10, ge=1)
    run2_rows: int = Field(8, ge=1)
    run2_reversed: int = Field(4, ge=0, description="last rows of run2 driven against run1")
    run3_rows: int = Field(3, ge=1)
    pergola_rows: int = Field(4, ge=1)
    first_corridor: int = Field(0, ge=0)
    scan_spacing_m: float = Field(1.0, gt=0.0, description="keep a scan every N m (GPS)")
    max_scans_per_run: int | None = Field(None, ge=1)
    start_time_utc: str = "09:30:00"
    run_gap_s: float = Field(1800.0, ge=0.0, description="start of run k+1 after run k")

    @field_validator("start_time_utc")
    @classmethod
    def _time(cls, value: str) -> str:
        _dt.time.fromisoformat(value)
        return value

    @model_validator(mode="after")
    def _run2(self) -> TrajectoryConfig:
        if self.run2_reversed > self.run2_rows:
            raise ValueError("run2_reversed cannot exceed run2_rows")
        return self


class GpsConfig(_Model):
    """RTK-like receiver: fixed solutions with cm noise and occasional float segments."""

    rate_hz: float = Field(10.0, gt=0.0)
    sigma_fixed_m: float = Field(0.015, ge=0.0)
    sigma_vertical_ratio: float = Field(2.0, gt=0.0)
    float_sigma_m: float = Field(0.3, ge=0.0)
    float_tau_s: float = Field(8.0, gt=0.0, description="correlation time of the float error")
    float_per_hour: float = Field(6.0, ge=0.0, description="mean number of float segments")
    float_duration_s: tuple[float, float] = (8.0, 40.0)
    antenna_height_m: float = Field(1.4, ge=0.0)
    altitude_m: float = 250.0


class CampaignConfig(_Model):
    """A visit of the site on one date; the phenological stage follows from the date."""

    id: str = Field(description="two-digit TEMPO-VINE campaign index, e.g. '05'")
    date: str
    stage: Literal["early_growth", "flowering", "pre_harvest", "post_harvest"] | None = None
    runs: tuple[RunKind, ...] = ("run1", "run2")

    @field_validator("date")
    @classmethod
    def _date(cls, value: str) -> str:
        _dt.date.fromisoformat(value)
        return value

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        if not (len(value) == 2 and value.isdigit()):
            raise ValueError(f"campaign id must be two digits, got {value!r}")
        return value


class SimConfig(_Model):
    """Everything that determines a simulated dataset (with the seed)."""

    name: str = "custom"
    layout: Literal["tempo_vine", "blt"] = "tempo_vine"
    scan_format: Literal["npz", "csv"] = Field(
        "npz", description="compact .npz scans, or the export layouts' CSV text"
    )
    seed: int = Field(0, ge=0)
    site_name: str = Field("vineyard", description="BLT site folder; TEMPO-VINE uses vineyard")
    origin_lat: float = Field(45.372, ge=-80.0, le=84.0)
    origin_lon: float = Field(7.789, ge=-180.0, le=180.0)
    heading_deg: float = 14.0
    block: BlockConfig = BlockConfig()
    pergola: PergolaConfig | None = None
    ground: GroundConfig = GroundConfig()
    landmarks: LandmarkConfig = LandmarkConfig()
    headland_m: float = Field(30.0, ge=5.0)
    side_margin_m: float = Field(8.0, ge=3.0)
    foliage_reseed_fraction: float = Field(0.35, ge=0.0, le=1.0)
    variation: VariationConfig = VariationConfig()
    sensors: tuple[SensorConfig, ...]
    trajectory: TrajectoryConfig = TrajectoryConfig()
    gps: GpsConfig = GpsConfig()
    campaigns: tuple[CampaignConfig, ...]

    @field_validator("layout", mode="before")
    @classmethod
    def _registry_spelling(cls, value: object) -> object:
        return "tempo_vine" if value == "tempo-vine" else value  # world.json files of 0.1

    @model_validator(mode="after")
    def _consistent(self) -> SimConfig:
        names = [s.name for s in self.sensors]
        if not names:
            raise ValueError("at least one sensor is needed")
        if len(set(names)) != len(names):
            raise ValueError(f"sensor names must be unique, got {names}")
        if self.layout == "blt" and len(names) != 1:
            raise ValueError(f"the BLT layout holds one LiDAR (lidar_3d), got sensors {names}")
        ids = [c.id for c in self.campaigns]
        if not ids:
            raise ValueError("at least one campaign is needed")
        if len(set(ids)) != len(ids):
            raise ValueError(f"campaign ids must be unique, got {ids}")
        corridors = self.block.n_rows - 1
        t = self.trajectory
        used = {kind for c in self.campaigns for kind in c.runs}
        need = {"run1": t.run1_rows, "run2": t.run2_rows, "run3": t.run3_rows, "loop": t.run1_rows}
        for label in sorted(used):
            rows = need[label]
            if t.first_corridor + rows > corridors:
                field = "run1" if label == "loop" else label
                raise ValueError(
                    f"trajectory.{field}_rows={rows} from corridor {t.first_corridor} needs "
                    f"more than the block's {corridors} corridors"
                )
        for campaign in self.campaigns:
            if self.layout == "blt" and set(campaign.runs) != {"loop"}:
                raise ValueError(f"campaign {campaign.id}: the BLT layout only has 'loop' runs")
            if self.layout == "tempo_vine" and "loop" in campaign.runs:
                raise ValueError(f"campaign {campaign.id}: 'loop' runs need layout 'blt'")
        if self.pergola is not None and t.pergola_rows > self.pergola.n_rows - 1:
            raise ValueError("trajectory.pergola_rows exceeds the pergola's corridors")
        return self
