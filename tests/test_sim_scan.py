"""Rendering a frame in hand-made scenes: range limits, noise, motion distortion, porosity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.sim.config import CampaignConfig, SensorConfig
from vinelpr.sim.foliage import LeafSet
from vinelpr.sim.meshing import Mesh, boxes, cylinders, height_field
from vinelpr.sim.phenology import phenology_for_date
from vinelpr.sim.plan import sensor_mount
from vinelpr.sim.presets import DEFAULT_MOUNTS
from vinelpr.sim.raycast import EmbreeCaster
from vinelpr.sim.scan import SceneCaster, label_of, render_scan
from vinelpr.sim.sensors import MID360_ELEVATION_DEG, sensor_model
from vinelpr.sim.trajectory import BASE_HEIGHT_M, Trajectory
from vinelpr.sim.world import WIRE_TUBE_RADIUS_M, Surface, World


def _world(solid: list[Surface], porous: list[Surface] | None = None) -> World:
    empty = LeafSet(Mesh.empty(), np.zeros(0), np.zeros(0, dtype=bool))
    return World(
        campaign=CampaignConfig(id="01", date="2025-06-01"),
        phenology=phenology_for_date("2025-06-01"),
        solid=tuple(solid),
        porous=tuple(porous or ()),
        canopy_leaves=empty,
    )


def _trajectory(speed: float = 0.0, z: float = 0.0) -> Trajectory:
    t = np.array([0.0, 10.0])
    xyz = np.stack([speed * t, np.zeros(2), np.full(2, z)], 1)
    return Trajectory(
        time=t,
        xyz=xyz,
        rpy=np.zeros((2, 3)),
        distance=speed * t,
        segment=np.full(2, -1),
        legs=(),
        closed=False,
    )


def _wall(x: float, reflectivity: float) -> Surface:
    """A 200 m x 200 m wall facing the sensor at distance ``x`` along +x."""
    return Surface.make(
        "building",
        boxes(np.array([[x + 0.5, 0.0, -100.0]]), np.array([[1.0, 200.0, 200.0]])),
        reflectivity,
    )


def _frontal(scan, half_angle_deg: float = 8.0) -> np.ndarray:  # type: ignore[no-untyped-def]
    xyz = scan.points[:, :3].astype(np.float64)
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    return (np.abs(az) < half_angle_deg) & (np.abs(el) < half_angle_deg)


def _frontal_rays(pattern, half_angle_deg: float = 8.0) -> int:  # type: ignore[no-untyped-def]
    d = pattern.directions()
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    el = np.degrees(np.arcsin(d[:, 2]))
    return int(((np.abs(az) < half_angle_deg) & (np.abs(el) < half_angle_deg)).sum())


@pytest.mark.parametrize(
    ("distance", "reflectivity", "seen"),
    [(30.0, 0.1, True), (55.0, 0.1, False), (55.0, 0.8, True), (80.0, 0.8, False)],
)
def test_detection_range_depends_on_reflectivity(
    distance: float, reflectivity: float, seen: bool
) -> None:
    sensor = sensor_model("mid360")  # 40 m at 10 %, 70 m at 80 %
    scene = SceneCaster(_world([_wall(distance, reflectivity)]))
    pattern = sensor.pattern(0)
    scan = render_scan(
        scene, sensor, pattern, np.eye(4), _trajectory(), 0.0, np.random.default_rng(0)
    )
    fraction = _frontal(scan).sum() / _frontal_rays(pattern)
    if seen:
        assert fraction > 0.9
    else:
        # the soft edge (5 % of the range) still lets about 5 % through 10 m past it;
        # ~330 frontal rays: 0.12 is the mean plus 6 standard deviations
        assert fraction < 0.12


def _wall_errors(model: str, distance: float, reflectivity: float, seed: int = 1):  # type: ignore[no-untyped-def]
    """Range errors and lateral scatter of the frontal returns from a wall at ``distance``."""
    sensor = sensor_model(model)
    scene = SceneCaster(_world([_wall(distance, reflectivity)]))
    scan = render_scan(
        scene, sensor, sensor.pattern(3), np.eye(4), _trajectory(), 0.0, np.random.default_rng(seed)
    )
    xyz = scan.points[_frontal(scan, 8.0), :3].astype(np.float64)
    rng_meas = np.linalg.norm(xyz, axis=1)
    rng_true = rng_meas * distance / xyz[:, 0]  # the ray's distance to the plane x = d
    cos_inc = xyz[:, 0] / rng_meas
    return sensor, scan, rng_meas - rng_true, rng_true, cos_inc, xyz


def test_range_noise_matches_the_sensor_model() -> None:
    sensor, scan, error, rng_true, cos_inc, _ = _wall_errors("mid360", 10.0, 0.5)
    expected = np.sqrt(np.mean(sensor.range_sigma(rng_true, 0.5 * cos_inc) ** 2))
    assert abs(error.mean()) < 0.003
    assert error.std() == pytest.approx(expected, rel=0.15)
    assert np.all((scan.points[:, 3] >= 0) & (scan.points[:, 3] <= 255))


def test_range_noise_follows_the_data_sheets() -> None:
    mid, vlp = sensor_model("mid360"), sensor_model("vlp16")
    # Mid-360: <= 2 cm at 10 m, <= 3 cm at 0.2 m (80 % target); VLP-16: about 3 cm
    assert float(mid.range_sigma(10.0, 0.8)) == pytest.approx(0.02, abs=1e-4)
    assert float(mid.range_sigma(0.2, 0.8)) == pytest.approx(0.03, abs=0.002)
    assert 0.025 <= float(vlp.range_sigma(10.0, 0.45)) <= 0.03
    # weak returns far away are noisier, the Mid-360's more than the VLP-16's
    assert float(mid.range_sigma(35.0, 0.1)) > 3 * float(mid.range_sigma(10.0, 0.8))
    assert float(mid.range_sigma(35.0, 0.3)) > float(vlp.range_sigma(35.0, 0.3))


@pytest.mark.parametrize("model", ["mid360", "vlp16"])
def test_far_wall_noise_grows_with_range(model: str) -> None:
    near = _wall_errors(model, 8.0, 0.3)[2].std()
    far = _wall_errors(model, 30.0, 0.3)[2].std()
    assert far > near


def test_mid360_angular_error_scatters_a_far_wall_more_than_the_vlp16() -> None:
    def scatter(model: str) -> float:
        # on a flat wall, the angular error shows as range error growing with incidence
        sensor, _, error, rng_true, cos_inc, _xyz = _wall_errors(model, 25.0, 0.8, seed=3)
        predicted = sensor.range_sigma(rng_true, 0.8 * cos_inc)
        return float(np.std(error / predicted))

    # the range part alone gives a unit spread; the Mid-360's 0.15 deg adds to it
    assert scatter("vlp16") == pytest.approx(1.0, abs=0.15)
    assert scatter("mid360") > scatter("vlp16")


def test_motion_distortion_follows_per_point_time() -> None:
    speed = 2.0
    sensor = sensor_model("vlp16")
    scene = SceneCaster(_world([_wall(15.0, 0.6)]))
    scan = render_scan(
        scene,
        sensor,
        sensor.pattern(0),
        np.eye(4),
        _trajectory(speed),
        0.0,
        np.random.default_rng(2),
    )
    assert np.all((scan.time >= 0) & (scan.time < 0.1))
    xyz = scan.points[:, :3].astype(np.float64)
    t = scan.time.astype(np.float64)
    # with one pose for the whole frame the wall looks closer for late firings ...
    slope = np.polyfit(t, xyz[:, 0] - 15.0, 1)[0]
    assert slope == pytest.approx(-speed, rel=0.1)
    # ... and moving each point by the pose at its own time puts it back on the wall
    site_x = xyz[:, 0] + speed * t
    assert np.abs(site_x - 15.0).max() < 6 * sensor.range_sigma_m + 0.01
    assert abs(np.polyfit(t, site_x - 15.0, 1)[0]) < 0.1


def test_porous_surface_returns_with_its_probability() -> None:
    xs = np.linspace(-60, 60, 13)
    ground = Surface.make("ground", height_field(xs, xs, np.full((13, 13), -1.0)))
    grass = Surface.make(
        "grass", height_field(xs, xs, np.full((13, 13), -0.8)), hit_probability=0.3
    )
    sensor = sensor_model("vlp16")
    scene = SceneCaster(_world([ground], [grass]))
    scan = render_scan(
        scene, sensor, sensor.pattern(0), np.eye(4), _trajectory(), 0.0, np.random.default_rng(4)
    )
    near = np.linalg.norm(scan.points[:, :3], axis=1) < 20.0  # well inside the detection range
    on_grass = scan.label[near] == label_of("grass")
    assert on_grass.mean() == pytest.approx(0.3, abs=0.03)
    assert set(np.unique(scan.label[near]).tolist()) == {label_of("grass"), label_of("ground")}


@pytest.mark.parametrize("radius_m", [3.0, 15.0])
def test_thin_wires_return_less_often_with_range(radius_m: float) -> None:
    # vertical wires every degree around the sensor, a far wall behind them
    sensor = sensor_model("vlp16")
    angle = np.radians(np.arange(360) + 0.5)
    foot = np.stack([radius_m * np.cos(angle), radius_m * np.sin(angle), np.full(360, -10.0)], 1)
    top = foot + np.array([0.0, 0.0, 20.0])
    tubes = cylinders(foot, top, WIRE_TUBE_RADIUS_M, sides=8, caps=False)
    wire_radius = 0.00125
    wires = Surface.make("wire", tubes, thin_radius=wire_radius)
    backdrop = cylinders(
        np.array([[0.0, 0.0, -30.0]]), np.array([[0.0, 0.0, 30.0]]), 40.0, sides=64
    )
    scene = SceneCaster(_world([Surface.make("building", backdrop, 0.8)], [wires]))
    pattern = sensor.pattern(0)
    crossing = (
        EmbreeCaster([tubes]).intersect(np.zeros((pattern.size, 3)), pattern.directions(), 39.0).hit
    )
    scan = render_scan(
        scene, sensor, pattern, np.eye(4), _trajectory(), 0.0, np.random.default_rng(5)
    )
    returned = (scan.label == label_of("wire")).sum() / crossing.sum()
    expected = min(1.0, 3.0 * 2 * wire_radius / float(sensor.footprint_m(radius_m)))
    assert returned == pytest.approx(expected * (1 - sensor.dropout), abs=0.04)


def _flat_ground(z: float = 0.0) -> Surface:
    xs = np.linspace(-60.0, 60.0, 13)
    return Surface.make("ground", height_field(xs, xs, np.full((13, 13), z)))


def test_vlp16_scan_elevations_fall_into_the_real_clusters(real_data_dir: Path) -> None:
    def clusters(elevation_deg: np.ndarray) -> list[np.ndarray]:
        ordered = np.sort(elevation_deg)
        return np.split(ordered, np.flatnonzero(np.diff(ordered) > 0.5) + 1)

    real = np.genfromtxt(real_data_dir / "vlp16_revolution.csv", delimiter=",", names=True)
    real_xyz = np.stack([real["x"], real["y"], real["z"]], 1)
    real_xyz = real_xyz[np.linalg.norm(real_xyz, axis=1) > 1.0]
    real_el = np.degrees(np.arctan2(real_xyz[:, 2], np.hypot(real_xyz[:, 0], real_xyz[:, 1])))
    # a scan of the VLP-16 on its tilted default mount, driving, inside a closed drum
    drum = cylinders(np.array([[0.0, 0.0, -30.0]]), np.array([[0.0, 0.0, 30.0]]), 25.0, sides=64)
    sensor = sensor_model("vlp16")
    scan = render_scan(
        SceneCaster(_world([Surface.make("building", drum, 0.6)])),
        sensor,
        sensor.pattern(4),
        sensor_mount(DEFAULT_MOUNTS["velodyne"]),
        _trajectory(speed=1.0),
        0.0,
        np.random.default_rng(6),
    )
    assert len(scan) > 0.95 * scan.n_rays
    xyz = scan.points[:, :3].astype(np.float64)
    sim_el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    real_c, sim_c = clusters(real_el), clusters(sim_el)
    assert len(real_c) == len(sim_c) == 16
    for r, s in zip(real_c, sim_c, strict=True):
        assert np.median(s) == pytest.approx(np.median(r), abs=0.02)
        assert s.max() - s.min() < 0.05  # range noise runs along the ray: elevation is exact


@pytest.mark.parametrize("mount_z", [DEFAULT_MOUNTS["livox"].xyz_m[2], 1.6])
def test_mid360_nearest_ground_return_follows_mount_height_and_lower_edge(mount_z: float) -> None:
    mount_cfg = DEFAULT_MOUNTS["livox"]
    mount_cfg = SensorConfig(
        name=mount_cfg.name, model=mount_cfg.model, xyz_m=(*mount_cfg.xyz_m[:2], mount_z)
    )
    height = BASE_HEIGHT_M + mount_z  # sensor above the flat ground
    sensor = sensor_model("mid360")
    scene = SceneCaster(_world([_flat_ground()]))
    nearest = []
    for frame in range(3):
        scan = render_scan(
            scene,
            sensor,
            sensor.pattern(frame),
            sensor_mount(mount_cfg),
            _trajectory(z=BASE_HEIGHT_M),
            0.0,
            np.random.default_rng(frame),
        )
        xyz = scan.points[:, :3].astype(np.float64)
        # only the ground is there; the Mid-360's angular error moves far points in z
        reach = np.linalg.norm(xyz, axis=1)
        slack = 0.1 + 5.0 * reach * np.radians(sensor.angular_sigma_deg)
        assert np.all(np.abs(xyz[:, 2] + height) < slack)
        nearest.append(np.hypot(xyz[:, 0], xyz[:, 1]).min())
    edge = np.radians(-MID360_ELEVATION_DEG[0])
    expected = height / np.tan(edge)
    # tolerance: 5 sigma of the range noise (the minimum is taken over many near-edge
    # returns), plus the lowest ray of a frame lying within 0.05 deg of the edge
    # (d(distance)/d(elevation) = height / sin^2(7 deg))
    tolerance = 5 * float(sensor.range_sigma(expected, 0.25)) + height / np.sin(
        edge
    ) ** 2 * np.radians(0.05)
    assert np.array(nearest) == pytest.approx(expected, abs=tolerance)
