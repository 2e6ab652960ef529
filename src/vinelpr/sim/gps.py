"""An RTK-like GPS receiver and the site frame -> UTM -> latitude/longitude mapping.

Fixes come at ``rate_hz``. With an RTK fixed solution (GGA quality 4) the
horizontal error is white noise of ``sigma_fixed_m`` per axis. Now and then the
receiver drops to a float solution (quality 5) for a while; the error then is a
correlated (Ornstein-Uhlenbeck) wander of ``float_sigma_m``. The antenna sits
``antenna_height_m`` above the robot base, so roll and pitch move it too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinelpr.io.gps import latlon_to_utm, utm_to_latlon
from vinelpr.sim.config import GpsConfig
from vinelpr.sim.noise import ou_noise
from vinelpr.sim.trajectory import Trajectory, pose_matrices

__all__ = ["RTK_FIXED", "RTK_FLOAT", "SimulatedGps", "SiteFrame", "simulate_gps"]

RTK_FIXED = 4
RTK_FLOAT = 5


@dataclass(frozen=True)
class SiteFrame:
    """Site frame (x across rows, y along rows) placed in UTM: origin and row heading."""

    origin_easting: float
    origin_northing: float
    zone: str
    heading_deg: float  # row direction (site +y), clockwise from north

    @staticmethod
    def from_latlon(lat: float, lon: float, heading_deg: float) -> SiteFrame:
        e, n, zone = latlon_to_utm(np.array([lat]), np.array([lon]))
        return SiteFrame(float(np.asarray(e)[0]), float(np.asarray(n)[0]), str(zone), heading_deg)

    def to_utm(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(easting, northing) of site-frame points (N, 2)."""
        h = np.deg2rad(self.heading_deg)
        x, y = xy[:, 0], xy[:, 1]
        east = x * np.cos(h) + y * np.sin(h)
        north = -x * np.sin(h) + y * np.cos(h)
        return self.origin_easting + east, self.origin_northing + north

    def to_latlon(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) in degrees of site-frame points (N, 2)."""
        e, n = self.to_utm(xy)
        lat, lon = utm_to_latlon(e, n, self.zone)
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)


@dataclass(frozen=True)
class SimulatedGps:
    """The simulated receiver's output in the site frame, with the truth for checking
    (what a dataset reader gives is :class:`vinelpr.datasets.gps.GpsTrack`)."""

    time: np.ndarray  # (K,) s from the run start
    measured: np.ndarray  # (K, 3) site frame (z: height of the antenna above the datum)
    truth: np.ndarray  # (K, 3) true antenna position
    status: np.ndarray  # (K,) GGA fix quality
    sigma_h: np.ndarray  # (K,) horizontal standard deviation the receiver reports

    @property
    def error(self) -> np.ndarray:
        return self.measured - self.truth

    def travelled(self) -> np.ndarray:
        """Cumulative horizontal distance along the measured track."""
        step = np.linalg.norm(np.diff(self.measured[:, :2], axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(step)])


def _float_mask(time: np.ndarray, cfg: GpsConfig, rng: np.random.Generator) -> np.ndarray:
    duration = float(time[-1]) if time.size else 0.0
    count = rng.poisson(cfg.float_per_hour * duration / 3600.0)
    starts = rng.uniform(0.0, duration, count)
    lengths = rng.uniform(*cfg.float_duration_s, count)
    mask = np.zeros(time.size, dtype=bool)
    for a, length in zip(starts, lengths, strict=True):
        mask |= (time >= a) & (time < a + length)
    return mask


def simulate_gps(traj: Trajectory, cfg: GpsConfig, rng: np.random.Generator) -> SimulatedGps:
    """GPS fixes along ``traj`` with RTK fixed noise and float segments."""
    time = np.arange(0.0, traj.duration + 1e-9, 1.0 / cfg.rate_hz)
    xyz, rpy = traj.pose(time)
    truth = xyz + pose_matrices(rpy)[:, :, 2] * cfg.antenna_height_m
    n = time.size
    ratio = np.array([1.0, 1.0, cfg.sigma_vertical_ratio])
    white = rng.normal(0.0, cfg.sigma_fixed_m, (n, 3)) * ratio
    is_float = _float_mask(time, cfg, rng)
    wander = ou_noise(rng, n, 1.0 / cfg.rate_hz, cfg.float_tau_s, cfg.float_sigma_m, 3) * ratio
    error = white + np.where(is_float[:, None], wander, 0.0)
    status = np.where(is_float, RTK_FLOAT, RTK_FIXED).astype(np.int64)
    sigma = np.where(is_float, cfg.float_sigma_m, cfg.sigma_fixed_m)
    return SimulatedGps(
        time=time, measured=truth + error, truth=truth, status=status, sigma_h=sigma
    )
