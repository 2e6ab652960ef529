"""Seasons: the campaign table and canopy / grass / bunch parameters as functions of the date.

The parameters are piecewise-linear in the day of the year between key dates, so
growth is continuous: two campaigns ten days apart differ a little, February and
August differ a lot. The values follow SIMULATOR.md (early growth 0.85-1.05 m,
half-width 0.12 m; flowering 0.75-1.75 m, 0.25 m; pre-harvest 0.70-2.0 m, 0.35 m,
dense, with grape bunches until the harvest).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from vinelpr.errors import ConfigError

__all__ = [
    "DEFAULT_CAMPAIGNS",
    "HARVEST_DOY",
    "STAGES",
    "Phenology",
    "phenology_for_date",
    "stage_for_date",
]

STAGES: tuple[str, ...] = ("early_growth", "flowering", "pre_harvest", "post_harvest")

#: Default campaign table (NN -> date, stage, run3 driven); the simulator's convention.
DEFAULT_CAMPAIGNS: tuple[tuple[str, str, str, bool], ...] = (
    ("01", "2025-02-15", "early_growth", False),
    ("02", "2025-03-15", "early_growth", False),
    ("03", "2025-04-15", "early_growth", False),
    ("04", "2025-06-05", "flowering", False),
    ("05", "2025-06-25", "flowering", True),
    ("06", "2025-07-05", "flowering", True),
    ("07", "2025-07-25", "pre_harvest", True),
    ("08", "2025-08-20", "pre_harvest", True),
    ("09", "2025-09-15", "pre_harvest", True),
    ("10", "2025-11-10", "post_harvest", True),
)

#: Day of year of the harvest: bunches are gone afterwards.
HARVEST_DOY = 268
_FRUIT_SET_DOY = 168
_FULL_BUNCH_DOY = 240

# day of year, canopy bottom, top, half-width, leaf area density (m2/m3), leaf area (m2),
# leaf reflectivity, grass height (m), grass hit probability
_KEYS = np.array(
    [
        [0.0, 0.85, 0.92, 0.07, 0.15, 0.0040, 0.40, 0.08, 0.40],
        [46.0, 0.85, 0.98, 0.10, 0.30, 0.0050, 0.42, 0.10, 0.45],
        [105.0, 0.85, 1.05, 0.12, 0.70, 0.0060, 0.45, 0.22, 0.75],
        [156.0, 0.78, 1.60, 0.23, 2.20, 0.0090, 0.47, 0.20, 0.70],
        [176.0, 0.75, 1.75, 0.25, 2.60, 0.0100, 0.47, 0.15, 0.60],
        [206.0, 0.72, 1.90, 0.32, 3.50, 0.0110, 0.46, 0.10, 0.50],
        [232.0, 0.70, 2.00, 0.35, 4.00, 0.0120, 0.45, 0.08, 0.45],
        [262.0, 0.70, 2.00, 0.35, 3.90, 0.0120, 0.43, 0.09, 0.45],
        [314.0, 0.72, 1.90, 0.30, 1.20, 0.0110, 0.33, 0.18, 0.70],
        [366.0, 0.85, 0.92, 0.07, 0.15, 0.0040, 0.40, 0.08, 0.40],
    ]
)


@dataclass(frozen=True)
class Phenology:
    """Canopy, grass and fruit parameters on one date."""

    date: str
    day_of_year: int
    stage: str
    canopy_bottom_m: float
    canopy_top_m: float
    half_width_m: float
    leaf_area_density: float
    leaf_area_m2: float
    leaf_reflectivity: float
    grass_height_m: float
    grass_hit_probability: float
    bunch_scale: float

    @property
    def leaves_per_m3(self) -> float:
        """Number of leaf triangles per cubic metre of canopy envelope."""
        return self.leaf_area_density / self.leaf_area_m2


def _parse(date: str | _dt.date) -> _dt.date:
    if isinstance(date, _dt.date):
        return date
    try:
        return _dt.date.fromisoformat(str(date))
    except ValueError as exc:
        raise ConfigError(f"date {date!r} is not YYYY-MM-DD") from exc


def stage_for_date(date: str | _dt.date) -> str:
    """Phenological stage of a date (northern hemisphere vineyard convention)."""
    day = _parse(date)
    if day.month <= 5:
        return "early_growth"
    if day < _dt.date(day.year, 7, 16):
        return "flowering"
    if day.timetuple().tm_yday <= HARVEST_DOY:
        return "pre_harvest"
    return "post_harvest"


def _bunch_scale(doy: float) -> float:
    if doy < _FRUIT_SET_DOY or doy > HARVEST_DOY:
        return 0.0
    return float(
        min(1.0, 0.15 + 0.85 * (doy - _FRUIT_SET_DOY) / (_FULL_BUNCH_DOY - _FRUIT_SET_DOY))
    )


def phenology_for_date(date: str | _dt.date, stage: str | None = None) -> Phenology:
    """Interpolate the seasonal parameters on ``date``; ``stage`` overrides the label only."""
    day = _parse(date)
    doy = day.timetuple().tm_yday
    values = [float(np.interp(doy, _KEYS[:, 0], _KEYS[:, k])) for k in range(1, _KEYS.shape[1])]
    z0, z1, hw, lad, leaf, refl, grass_h, grass_p = values
    if stage is not None and stage not in STAGES:
        raise ConfigError(f"stage {stage!r} is not one of {STAGES}")
    return Phenology(
        date=day.isoformat(),
        day_of_year=doy,
        stage=stage or stage_for_date(day),
        canopy_bottom_m=z0,
        canopy_top_m=z1,
        half_width_m=hw,
        leaf_area_density=lad,
        leaf_area_m2=leaf,
        leaf_reflectivity=refl,
        grass_height_m=grass_h,
        grass_hit_probability=grass_p,
        bunch_scale=_bunch_scale(doy),
    )
