"""LiDAR sensor models: firing patterns with per-ray times, and range / noise parameters.

Sensor frame: x forward, y left, z up. Azimuth is measured clockwise from +x seen
from above (the spinning sensors turn that way, so azimuth grows with time), and
a ray's direction is ``(cos el cos az, -cos el sin az, sin el)``, as in the real
frames shipped with the tests.

- Velodyne VLP-16: 16 lasers at -15..+15 deg every 2 deg fired in the order
  -15, 1, -13, 3, ..., -1, 15, one laser every 2.304 us and one firing sequence
  every 55.296 us; the head turns at 600 rpm, so about 1808 sequences (28,928
  firings, 0.199 deg apart) per 0.1 s revolution.
- Ouster OS1-16 (gen 1): 16 beams over about 31.5 deg (the metadata elevations),
  1024 columns per revolution at 10 Hz, all beams of a column fired together, beam
  origins 12.163 mm off the axis.
- Livox Mid-360: a non-repetitive pattern: four laser lines on a spinning head,
  each sweeping the elevation range -7..+52 deg back and forth at a rate that is
  incommensurate with the spin and the frame rate. Consecutive frames differ and
  the coverage fills in over frames. About 200,000 points per second.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vinelpr.errors import ConfigError

__all__ = [
    "MID360_ELEVATION_DEG",
    "OS1_16_ELEVATIONS_DEG",
    "SENSOR_MODELS",
    "VLP16_FIRING_ORDER_DEG",
    "Pattern",
    "SensorModel",
    "sensor_model",
]

VLP16_FIRING_ORDER_DEG: tuple[float, ...] = (
    -15.0, 1.0, -13.0, 3.0, -11.0, 5.0, -9.0, 7.0, -7.0, 9.0, -5.0, 11.0, -3.0, 13.0, -1.0, 15.0
)  # fmt: skip
VLP16_LASER_PERIOD_S = 2.304e-6
VLP16_SEQUENCE_PERIOD_S = 55.296e-6

#: OS1-16 gen-1 beam elevations (metadata of a real unit), lowest first.
OS1_16_ELEVATIONS_DEG: tuple[float, ...] = (
    -16.75, -14.57, -12.43, -10.3, -8.22, -6.12, -4.04, -1.96,
    0.12, 2.19, 4.27, 6.34, 8.43, 10.52, 12.63, 14.8,
)  # fmt: skip
OS1_COLUMNS = 1024
OS1_BEAM_ORIGIN_M = 0.012163

MID360_ELEVATION_DEG: tuple[float, float] = (-7.0, 52.0)
_MID360_LINES = 4
_MID360_SPIN_HZ = 10.618034  # turns per second (not a multiple of the 10 Hz frame rate)
_MID360_SWEEP_HZ = 211.8034  # elevation sweeps per second per line (incommensurate too)


@dataclass(frozen=True)
class Pattern:
    """The rays of one frame in the sensor frame, in firing order."""

    azimuth: np.ndarray  # (N,) rad, clockwise from +x
    elevation: np.ndarray  # (N,) rad
    time: np.ndarray  # (N,) s from the frame start
    ring: np.ndarray  # (N,) laser / line index (by elevation for the spinning sensors)
    origin_offset_m: float = 0.0  # beam origin distance from the axis, along the azimuth
    #: precomputed unit directions (N, 3), read-only; computed from the angles when None
    unit: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def size(self) -> int:
        return int(self.azimuth.size)

    def directions(self) -> np.ndarray:
        """Unit ray directions (N, 3) (read-only when precomputed)."""
        if self.unit is not None:
            return self.unit
        ce = np.cos(self.elevation)
        return np.stack(
            [ce * np.cos(self.azimuth), -ce * np.sin(self.azimuth), np.sin(self.elevation)], 1
        )

    def origins(self) -> np.ndarray:
        """Beam origins (N, 3) in the sensor frame (zero unless the beams are off-axis)."""
        if self.origin_offset_m == 0.0:
            return np.zeros((self.size, 3))
        r = self.origin_offset_m
        return np.stack(
            [r * np.cos(self.azimuth), -r * np.sin(self.azimuth), np.zeros(self.size)], 1
        )


@dataclass(frozen=True)
class SensorModel:
    """Physical parameters of a LiDAR and its firing pattern (values from the data sheets).

    Range noise has two parts: a floor ``range_sigma_m`` (timing and calibration) and a
    signal-to-noise part that grows linearly with the distance relative to the
    detection range of the target, reaching ``range_sigma_edge_m`` at the detection
    limit; ``near_sigma_m`` adds the extra noise a sensor has at ``near_range_m`` (it
    falls as 1 / r). ``angular_sigma_deg`` is the 1-sigma error of the beam direction
    (a rotating head with an encoder repeats its angles; a prism scanner does not).
    """

    model: str
    range_at_10pct_m: float  # detection range for a 10 % diffuse target at normal incidence
    range_at_80pct_m: float
    min_range_m: float
    range_sigma_m: float  # range noise floor (1 sigma)
    range_sigma_edge_m: float  # range noise at the detection limit (1 sigma)
    dropout: float  # probability that a return is lost whatever the target
    beam_divergence_rad: float
    beam_aperture_m: float
    angular_sigma_deg: float = 0.0
    near_sigma_m: float = 0.0
    near_range_m: float = 0.2
    frame_period_s: float = 0.1

    @property
    def max_range_m(self) -> float:
        """Longest range any target can return from (a bright retro-reflector)."""
        return self.range_for_reflectivity(1.5) * 1.2

    @property
    def range_exponent(self) -> float:
        return float(np.log(self.range_at_80pct_m / self.range_at_10pct_m) / np.log(8.0))

    def range_for_reflectivity(self, reflectivity: np.ndarray | float) -> np.ndarray:
        """Detection range for an effective reflectivity (reflectivity x cos incidence)."""
        rho = np.maximum(np.asarray(reflectivity, dtype=np.float64), 1e-4)
        return self.range_at_10pct_m * (rho / 0.1) ** self.range_exponent

    def range_sigma(
        self, distance: np.ndarray | float, reflectivity: np.ndarray | float
    ) -> np.ndarray:
        """1-sigma range noise at ``distance`` on a target of effective ``reflectivity``."""
        r = np.maximum(np.asarray(distance, dtype=np.float64), 1e-3)
        snr_part = self.range_sigma_edge_m * r / self.range_for_reflectivity(reflectivity)
        near_part = self.near_sigma_m * np.minimum(1.0, self.near_range_m / r)
        return np.sqrt(self.range_sigma_m**2 + snr_part**2 + near_part**2)

    def footprint_m(self, distance: np.ndarray) -> np.ndarray:
        """Beam diameter at ``distance``."""
        return self.beam_aperture_m + self.beam_divergence_rad * np.asarray(distance)

    def pattern(self, frame_index: int) -> Pattern:
        """The rays of frame ``frame_index`` of a continuous stream of frames."""
        try:
            firing = _PATTERNS[self.model]
        except KeyError:
            raise ConfigError(_unknown(self.model)) from None
        return firing(frame_index, self.frame_period_s)


#: Data-sheet parameters. VLP-16: 100 m range (the real revolution in the tests has
#: returns at 110 m), accuracy +-3 cm typical, 3 mrad divergence, 12.7 mm exit aperture,
#: encoder-repeated angles. Mid-360: 40 m at 10 % and 70 m at 80 % reflectivity, 0.1 m
#: blind zone, range precision <= 2 cm at 10 m and <= 3 cm at 0.2 m, angular precision
#: < 0.15 deg (1 sigma). OS1-16 (gen 1): 120 m at 80 %, 40 m at 10 %, +-3 cm.
_MODELS: dict[str, SensorModel] = {
    "vlp16": SensorModel(
        model="vlp16",
        range_at_10pct_m=60.0,
        range_at_80pct_m=120.0,
        min_range_m=0.5,
        range_sigma_m=0.025,
        range_sigma_edge_m=0.06,
        dropout=0.005,
        beam_divergence_rad=0.003,
        beam_aperture_m=0.0127,
    ),
    "mid360": SensorModel(
        model="mid360",
        range_at_10pct_m=40.0,
        range_at_80pct_m=70.0,
        min_range_m=0.1,
        range_sigma_m=0.015,
        range_sigma_edge_m=0.0926,  # 2.0 cm at 10 m on an 80 % target
        dropout=0.01,
        beam_divergence_rad=0.0045,
        beam_aperture_m=0.008,
        angular_sigma_deg=0.15,
        near_sigma_m=0.025,  # 3 cm at 0.2 m with the floor
        near_range_m=0.2,
    ),
    "os1_16": SensorModel(
        model="os1_16",
        range_at_10pct_m=40.0,
        range_at_80pct_m=120.0,
        min_range_m=0.3,
        range_sigma_m=0.03,
        range_sigma_edge_m=0.06,
        dropout=0.01,
        beam_divergence_rad=0.0023,
        beam_aperture_m=0.005,
    ),
}


#: Every sensor model by name: the one list of names, which
#: :class:`vinelpr.sim.config.SensorConfig` validates ``model`` against.
SENSOR_MODELS: tuple[str, ...] = tuple(_MODELS)


def _unknown(model: str) -> str:
    return f"unknown sensor model {model!r}; expected one of {sorted(SENSOR_MODELS)}"


def sensor_model(model: str) -> SensorModel:
    """The default parameters of a sensor model (``vlp16``, ``mid360``, ``os1_16``)."""
    try:
        return _MODELS[model]
    except KeyError:
        raise ConfigError(_unknown(model)) from None


def _frame_phase(frame_index: int) -> float:
    """A small, never-repeating start-angle jitter (the head is not locked to the frame clock)."""
    return float(np.mod(frame_index * 0.6180339887498949, 1.0))


def _frozen(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


@functools.lru_cache(maxsize=4)
def _vlp16_base(period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Firing times, elevations, rings and the unit directions of a frame at azimuth phase 0."""
    n_seq = round(period / VLP16_SEQUENCE_PERIOD_S)
    el = np.deg2rad(np.asarray(VLP16_FIRING_ORDER_DEG))
    time = (
        np.arange(n_seq)[:, None] * VLP16_SEQUENCE_PERIOD_S
        + np.arange(16)[None, :] * VLP16_LASER_PERIOD_S
    ).ravel()
    ring = np.tile(((np.asarray(VLP16_FIRING_ORDER_DEG) + 15.0) / 2.0).astype(np.int16), n_seq)
    elevation = np.tile(el, n_seq)
    unit = Pattern(2 * np.pi * time / period, elevation, time, ring).directions()
    _frozen(time, elevation, ring, unit)
    return time, elevation, ring, unit


def _vlp16(frame_index: int, period: float) -> Pattern:
    time, el, ring, unit = _vlp16_base(period)
    step = 2 * np.pi * VLP16_SEQUENCE_PERIOD_S / period
    phase = step * _frame_phase(frame_index)
    # the cached phase-0 directions turned clockwise (seen from above) by the phase
    c, s = np.cos(phase), np.sin(phase)
    turned = unit @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    az = np.mod(2 * np.pi * time / period + phase, 2 * np.pi)
    return Pattern(az, el, time, ring, unit=turned)


@functools.lru_cache(maxsize=4)
def _os1_16(period: float) -> Pattern:
    """The OS1-16 frame (the same rays every frame; arrays read-only)."""
    el = np.deg2rad(np.asarray(OS1_16_ELEVATIONS_DEG))
    col = np.repeat(np.arange(OS1_COLUMNS), el.size)
    az = 2 * np.pi * col / OS1_COLUMNS
    ring = np.tile(np.arange(el.size, dtype=np.int16), OS1_COLUMNS)
    elevation = np.tile(el, OS1_COLUMNS)
    time = col * period / OS1_COLUMNS
    unit = Pattern(az, elevation, time, ring).directions()
    _frozen(az, elevation, time, ring, unit)
    return Pattern(az, elevation, time, ring, OS1_BEAM_ORIGIN_M, unit=unit)


@functools.lru_cache(maxsize=1)
def _mid360_inverse_cdf() -> tuple[np.ndarray, np.ndarray]:
    """Elevation density of the Mid-360 model: denser a little above the horizon."""
    lo, hi = MID360_ELEVATION_DEG
    grid = np.linspace(lo, hi, 1200)
    density = 1.0 + 1.2 * np.exp(-0.5 * ((grid - 4.0) / 11.0) ** 2)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]))])
    return cdf / cdf[-1], grid


def _mid360(frame_index: int, period: float, points_per_s: float = 200_000.0) -> Pattern:
    per_line = round(points_per_s * period / _MID360_LINES)
    t = (np.arange(per_line) + 0.5) * (period / per_line)
    tau = frame_index * period + t  # absolute time of a continuous stream
    k = np.arange(_MID360_LINES)[:, None]
    golden = 0.6180339887498949
    # triangle wave in [0, 1]: uniform dwell over the sweep, then warped to the density
    phase = _MID360_SWEEP_HZ * tau[None, :] + k * golden
    tri = 1.0 - np.abs(2.0 * np.mod(phase, 1.0) - 1.0)
    cdf, grid = _mid360_inverse_cdf()
    el = np.interp(tri, cdf, grid)
    wobble = 1.6 * np.sin(2 * np.pi * (3.0 * phase + k * golden * golden))
    az = 360.0 * (_MID360_SPIN_HZ * tau[None, :] + k / _MID360_LINES) + wobble
    return Pattern(
        np.mod(np.deg2rad(az), 2 * np.pi).ravel(order="F"),
        np.deg2rad(el).ravel(order="F"),
        np.broadcast_to(t[None, :], el.shape).ravel(order="F"),
        np.broadcast_to(k.astype(np.int16), el.shape).ravel(order="F"),
    )


#: The firing pattern of each model in :data:`SENSOR_MODELS`: ``(frame_index, period)``
#: -> the frame's rays.
_PATTERNS: dict[str, Callable[[int, float], Pattern]] = {
    "vlp16": _vlp16,
    "os1_16": lambda frame_index, period: _os1_16(period),
    "mid360": _mid360,
}
