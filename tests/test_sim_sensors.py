"""Sensor models of the simulator against the real VLP-16 and OS1-16 frames, and the Mid-360."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from vinelpr.errors import ConfigError
from vinelpr.sim import config
from vinelpr.sim.config import SensorConfig
from vinelpr.sim.sensors import (
    MID360_ELEVATION_DEG,
    OS1_16_ELEVATIONS_DEG,
    SENSOR_MODELS,
    VLP16_FIRING_ORDER_DEG,
    sensor_model,
)


def _read(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=np.float64) for name in data.dtype.names}


def _elevation_deg(xyz: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))


def _clockwise_azimuth_deg(xyz: np.ndarray) -> np.ndarray:
    return np.mod(np.degrees(np.arctan2(-xyz[:, 1], xyz[:, 0])), 360.0)


def _pattern_points(model: str, frame: int = 0, distance: float = 10.0) -> tuple[np.ndarray, ...]:
    """Points at a fixed range along every ray of a frame (origin offsets included)."""
    pattern = sensor_model(model).pattern(frame)
    xyz = pattern.origins() + distance * pattern.directions()
    return xyz, pattern.ring, pattern.time, pattern


@pytest.fixture(scope="module")
def vlp_real(real_data_dir: Path) -> dict[str, np.ndarray]:
    return _read(real_data_dir / "vlp16_revolution.csv")


@pytest.fixture(scope="module")
def os1_real(real_data_dir: Path) -> dict[str, np.ndarray]:
    return _read(real_data_dir / "os1_16_from_64.csv")


def test_vlp16_ring_elevations_match_the_real_frame(vlp_real: dict[str, np.ndarray]) -> None:
    real_xyz = np.stack([vlp_real["x"], vlp_real["y"], vlp_real["z"]], 1)
    real_el = _elevation_deg(real_xyz)
    xyz, ring, _, _ = _pattern_points("vlp16")
    sim_el = _elevation_deg(xyz)
    for k in range(16):
        expected = -15.0 + 2.0 * k
        assert np.median(real_el[vlp_real["ring"] == k]) == pytest.approx(expected, abs=0.05)
        assert np.median(sim_el[ring == k]) == pytest.approx(expected, abs=1e-6)


def test_vlp16_azimuth_step_and_firings_per_revolution(vlp_real: dict[str, np.ndarray]) -> None:
    real_steps, sim_steps = [], []
    xyz, ring, time, pattern = _pattern_points("vlp16")
    sim_az = _clockwise_azimuth_deg(xyz)
    for k in range(16):
        real_az = np.unwrap(np.radians(vlp_real["azimuth_deg"][vlp_real["ring"] == k]))
        real_steps.append(np.median(np.diff(np.degrees(real_az))))
        mine = np.unwrap(np.radians(sim_az[ring == k][np.argsort(time[ring == k])]))
        sim_steps.append(np.median(np.diff(np.degrees(mine))))
    assert np.median(real_steps) == pytest.approx(0.2, abs=0.005)
    assert np.median(sim_steps) == pytest.approx(np.median(real_steps), abs=0.005)
    # the real revolution holds 1,811 firing sequences (28,976 firings); 600 rpm gives 1,808
    assert pattern.size == pytest.approx(28_976, rel=0.01)
    assert pattern.size % 16 == 0


def test_vlp16_firing_timing_matches_the_real_frame(vlp_real: dict[str, np.ndarray]) -> None:
    # slot of each laser in its 55.296 us firing sequence (24 slots of 2.304 us)
    real_slot = np.round(vlp_real["time_us"] / 2.304).astype(int) % 24
    _, ring, time, _ = _pattern_points("vlp16")
    sim_slot = np.round(time * 1e6 / 2.304).astype(int) % 24
    for k in range(16):
        real_k = np.bincount(real_slot[vlp_real["ring"] == k], minlength=16).argmax()
        sim_k = np.unique(sim_slot[ring == k])
        assert sim_k.tolist() == [real_k]
        assert VLP16_FIRING_ORDER_DEG[real_k] == -15.0 + 2.0 * k
    steps = np.diff(np.sort(np.unique(np.round(time * 1e9))))
    assert set(np.round(steps).astype(int).tolist()) <= {2304, 55296 - 15 * 2304}
    assert time.max() < 0.1


def test_vlp16_frames_are_motion_timed_within_one_revolution() -> None:
    a = sensor_model("vlp16").pattern(0)
    b = sensor_model("vlp16").pattern(1)
    assert np.all(np.diff(a.time) > 0)
    # the head is not locked to the frame clock: start angles drift by a fraction of a step
    shift = np.degrees(np.mod(b.azimuth[0] - a.azimuth[0], 2 * np.pi))
    assert 0.0 < shift < 0.2


def test_os1_16_elevations_and_columns_match_the_real_frame(
    os1_real: dict[str, np.ndarray],
) -> None:
    real_xyz = np.stack([os1_real["x"], os1_real["y"], os1_real["z"]], 1)
    real_el = _elevation_deg(real_xyz)
    real_rng = np.linalg.norm(real_xyz, axis=1)
    xyz, ring, time, pattern = _pattern_points("os1_16", distance=float(np.median(real_rng)))
    sim_el = _elevation_deg(xyz)
    for k in range(16):
        real_k = np.median(real_el[os1_real["ring"] == k])
        assert np.median(sim_el[ring == k]) == pytest.approx(real_k, abs=0.1)
    span = OS1_16_ELEVATIONS_DEG[-1] - OS1_16_ELEVATIONS_DEG[0]
    assert 31.5 <= span <= 33.0
    # 1024 columns: the real azimuth step of every ring is 360/1024
    real_step = [
        np.median(np.diff(np.sort(os1_real["azimuth_deg"][os1_real["ring"] == k])))
        for k in range(8, 16)
    ]
    assert np.median(real_step) == pytest.approx(360 / 1024, abs=0.01)
    sim_az = np.sort(_clockwise_azimuth_deg(xyz[ring == 8]))
    assert np.median(np.diff(sim_az)) == pytest.approx(360 / 1024, abs=1e-3)
    assert pattern.size == 16 * 1024
    assert np.unique(time).size == 1024


def test_mid360_elevation_range_and_points_per_frame() -> None:
    pattern = sensor_model("mid360").pattern(7)
    el = np.degrees(pattern.elevation)
    lo, hi = MID360_ELEVATION_DEG
    assert pattern.size == pytest.approx(20_000, rel=0.02)
    assert el.min() >= lo - 1e-9 and el.max() <= hi + 1e-9
    assert el.min() < lo + 0.5 and el.max() > hi - 0.5
    assert np.all((pattern.time >= 0) & (pattern.time < 0.1))
    # all around the sensor in one frame
    az = np.degrees(pattern.azimuth)
    assert np.unique(np.floor(az / 10.0)).size == 36


def _coverage(frames: range, cell_deg: float = 1.0) -> float:
    """Share of the field of view's solid angle hit by the frames' rays (cells of cell_deg)."""
    lo, hi = MID360_ELEVATION_DEG
    n_az, n_el = round(360 / cell_deg), round((hi - lo) / cell_deg)
    hit = np.zeros((n_az, n_el), dtype=bool)
    for f in frames:
        p = sensor_model("mid360").pattern(f)
        i = np.floor(np.degrees(p.azimuth) / cell_deg).astype(int) % n_az
        j = np.clip(np.floor((np.degrees(p.elevation) - lo) / cell_deg).astype(int), 0, n_el - 1)
        hit[i, j] = True
    # a cell's solid angle is proportional to the cosine of its elevation
    weight = np.cos(np.radians(lo + cell_deg * (np.arange(n_el) + 0.5)))[None, :]
    return float((hit * weight).sum() / (weight.sum() * n_az))


def test_mid360_is_non_repetitive_and_coverage_accumulates() -> None:
    a = sensor_model("mid360").pattern(10)
    b = sensor_model("mid360").pattern(11)
    da = np.round(np.degrees(np.stack([a.azimuth, a.elevation], 1)), 2)
    db = np.round(np.degrees(np.stack([b.azimuth, b.elevation], 1)), 2)
    common = np.intersect1d(da.view([("", da.dtype)] * 2), db.view([("", db.dtype)] * 2))
    assert common.size < 0.01 * a.size
    one, five, twenty = _coverage(range(1)), _coverage(range(5)), _coverage(range(20))
    assert one < 0.6
    assert five > one + 0.15
    assert twenty > five and twenty > 0.95
    # on half-degree cells: one frame covers a fifth of the solid angle, ten frames most of it
    fine_one, fine_ten = _coverage(range(1), 0.5), _coverage(range(10), 0.5)
    assert fine_one < 0.3
    assert fine_ten > 3 * fine_one and fine_ten > 0.85


def test_detection_range_follows_reflectivity_data_sheet() -> None:
    mid = sensor_model("mid360")
    assert mid.range_for_reflectivity(0.1) == pytest.approx(40.0)
    assert mid.range_for_reflectivity(0.8) == pytest.approx(70.0)
    assert mid.range_for_reflectivity(0.4) > mid.range_for_reflectivity(0.2)
    vlp = sensor_model("vlp16")
    assert vlp.range_for_reflectivity(0.5) >= 100.0  # the real revolution has returns at 110 m
    assert sensor_model("os1_16").range_for_reflectivity(0.8) == pytest.approx(120.0)


def test_unknown_sensor_model_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="unknown sensor model"):
        sensor_model("hdl64")


def test_sensor_registry_is_what_the_configuration_accepts() -> None:
    assert set(SENSOR_MODELS) == {"vlp16", "mid360", "os1_16"}
    assert config.SENSOR_MODELS is SENSOR_MODELS
    for model in SENSOR_MODELS:
        assert sensor_model(model).model == model
        assert len(sensor_model(model).pattern(0).azimuth) > 0
        assert SensorConfig(name="s", model=model).model == model
    with pytest.raises(ValidationError, match="'vlp16', 'mid360' or 'os1_16'"):
        SensorConfig(name="s", model="hdl64")
