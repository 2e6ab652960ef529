"""A small, deterministic TEMPO-VINE-layout dataset for the tests (imported by name).

The fixture is not a simulator: the world is a few hundred random points per
structure (ground, posts, trunks, per-campaign canopy, a shed), and every scan
is the Livox- or Velodyne-frame view of the points within range of the robot,
randomly subsampled to a few hundred points. Rows point 14 degrees east of north
near 45.372 N 7.789 E (UTM 32N) and are 2.43 m apart; the robot drives at 1 m/s.

- run1: every lane, serpentine, starting northwards.
- run2: the same lanes, the second half of them driven opposite to run1.
- run3: a closed loop over the first two lanes, only for campaigns "05" and
  later (as in TEMPO-VINE, where run3 starts with the late-June campaign).

GPS fixes (10 Hz, RTK fixed, 1.5 cm noise) are written as latitude/longitude
converted with ``vinelpr.io.utm_to_latlon``; ``calibration.yaml`` holds the true
Livox-Velodyne extrinsic and ``campaigns.yaml`` the campaign table.
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vinelpr.datasets.calibration import write_calibration_yaml
from vinelpr.datasets.campaigns import write_campaigns_yaml
from vinelpr.datasets.layouts import get_layout
from vinelpr.datasets.layouts.generic import write_poses_csv
from vinelpr.datasets.layouts.tempo_vine import run_name, write_gps_csv
from vinelpr.datasets.loader import load_dataset
from vinelpr.errors import DatasetError
from vinelpr.io import latlon_to_utm, utm_to_latlon

DEFAULT_CAMPAIGNS: dict[str, tuple[str, str]] = {
    "01": ("2025-02-15", "early_growth"),
    "05": ("2025-06-25", "flowering"),
    "08": ("2025-08-20", "pre_harvest"),
}
ORIGIN_LATLON = (45.372, 7.789)
HEADING_DEG = 14.0
ROW_SPACING = 2.43
SPEED = 1.0
GPS_RATE_HZ = 10.0
GPS_NOISE = 0.015
SENSOR_RANGE = 20.0
VELODYNE_DELAY_NS = 20_000_000
RUN3_FIRST_CAMPAIGN = "05"
_POINTS = {"livox": 400, "velodyne": 300}
_CANOPY = {  # stage -> (points per metre of row, bottom, top, half width)
    "early_growth": (8, 0.85, 1.05, 0.12),
    "flowering": (25, 0.75, 1.75, 0.25),
    "pre_harvest": (40, 0.70, 2.00, 0.35),
    "post_harvest": (15, 0.70, 1.90, 0.30),
}


def _rigid(
    yaw: float = 0.0, pitch: float = 0.0, translation: Sequence[float] = (0, 0, 0)
) -> np.ndarray:
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    matrix = np.eye(4)
    matrix[:3, :3] = rz @ ry
    matrix[:3, 3] = translation
    return matrix


#: Sensor poses on the robot (robot frame: x forward, z up, origin on the ground).
ROBOT_T_SENSOR = {
    "livox": _rigid(translation=(0.25, 0.0, 0.80)),
    "velodyne": _rigid(yaw=np.deg2rad(1.0), pitch=np.deg2rad(2.0), translation=(0.05, 0.0, 1.05)),
}


def fixture_extrinsics() -> dict[str, np.ndarray]:
    """``T_common_<sensor>`` with the Livox as the common frame."""
    livox_inv = np.linalg.inv(ROBOT_T_SENSOR["livox"])
    return {sensor: livox_inv @ pose for sensor, pose in ROBOT_T_SENSOR.items()}


def _lane_ends(lane: int, row_length: float, forward: bool) -> tuple[np.ndarray, np.ndarray]:
    heading = np.deg2rad(HEADING_DEG)
    along = np.array([np.sin(heading), np.cos(heading)])
    across = np.array([np.cos(heading), -np.sin(heading)])
    start = lane * ROW_SPACING * across
    end = start + row_length * along
    return (start, end) if forward else (end, start)


def _route(run: str, lanes: int, row_length: float) -> np.ndarray:
    """Waypoints (local metres east/north of the origin) of a run."""
    if run == "run1":
        plan = [(lane, lane % 2 == 0) for lane in range(lanes)]
    elif run == "run2":
        half = lanes // 2
        plan = [(lane, (lane % 2 == 0) != (lane >= half and lanes > 1)) for lane in range(lanes)]
    elif run == "run3":
        second = 1 if lanes > 1 else 0
        plan = [(0, True), (second, False)]
    else:
        raise DatasetError(f"fixture runs are run1, run2, run3; got {run!r}")
    points = []
    for lane, forward in plan:
        points.extend(_lane_ends(lane, row_length, forward))
    if run == "run3":
        points.append(points[0])
    return np.array(points)


def _sample_route(waypoints: np.ndarray, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (M, 2) and headings (M,) at ``times_s`` along the waypoints at SPEED."""
    segments = np.diff(waypoints, axis=0)
    lengths = np.linalg.norm(segments, axis=1)
    keep = lengths > 1e-9
    segments, lengths, starts = segments[keep], lengths[keep], waypoints[:-1][keep]
    cumulative = np.concatenate(([0.0], np.cumsum(lengths)))
    s = np.clip(times_s * SPEED, 0.0, cumulative[-1])
    index = np.clip(np.searchsorted(cumulative, s, side="right") - 1, 0, len(lengths) - 1)
    fraction = (s - cumulative[index]) / lengths[index]
    xy = starts[index] + fraction[:, None] * segments[index]
    yaw = np.arctan2(segments[index, 1], segments[index, 0])
    return xy, yaw


def _world(seed: int, lanes: int, row_length: float) -> np.ndarray:
    """Permanent structure (N, 4): x, y, z, intensity in local metres."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    heading = np.deg2rad(HEADING_DEG)
    along = np.array([np.sin(heading), np.cos(heading)])
    across = np.array([np.cos(heading), -np.sin(heading)])
    parts = []
    for row in range(lanes + 1):
        base = (row - 0.5) * ROW_SPACING * across
        posts = np.arange(0.0, row_length + 1e-9, 5.0) + rng.uniform(-0.3, 0.3)
        trunks = np.arange(0.5, row_length, 1.0)
        trunks = trunks[rng.random(len(trunks)) > 0.15]
        for positions, height, count, intensity in ((posts, 1.8, 12, 0.8), (trunks, 0.8, 6, 0.4)):
            s = np.repeat(positions, count)
            z = rng.uniform(0.0, height, len(s))
            xy = base + s[:, None] * along + rng.normal(0, 0.03, (len(s), 2))
            parts.append(np.column_stack((xy, z, np.full(len(s), intensity))))
    extent = max(lanes, 1) * ROW_SPACING
    ground = rng.uniform(-1.0, 1.0, (1500, 2))
    ground = (ground[:, :1] * extent + extent / 2) * across + (
        (ground[:, 1:] + 1) / 2 * (row_length + 10) - 5
    ) * along
    parts.append(
        np.column_stack((ground, rng.normal(0, 0.03, len(ground)), np.full(len(ground), 0.1)))
    )
    shed = rng.uniform(0, 1, (300, 3)) * [4.0, 3.0, 2.5]
    shed_xy = (-4.0 - shed[:, 0:1]) * across + (row_length + 4 + shed[:, 1:2]) * along
    parts.append(np.column_stack((shed_xy, shed[:, 2], np.full(len(shed), 0.6))))
    return np.concatenate(parts)


def _canopy(
    seed: int, campaign_index: int, stage: str, lanes: int, row_length: float
) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1, campaign_index]))
    density, bottom, top, half_width = _CANOPY.get(stage, _CANOPY["flowering"])
    heading = np.deg2rad(HEADING_DEG)
    along = np.array([np.sin(heading), np.cos(heading)])
    across = np.array([np.cos(heading), -np.sin(heading)])
    count = int(density * row_length)
    parts = []
    for row in range(lanes + 1):
        s = rng.uniform(0, row_length, count)
        offset = (row - 0.5) * ROW_SPACING + rng.uniform(-half_width, half_width, count)
        xy = s[:, None] * along + offset[:, None] * across
        parts.append(
            np.column_stack((xy, rng.uniform(bottom, top, count), rng.uniform(0.2, 0.5, count)))
        )
    return np.concatenate(parts)


def _scan(
    world: np.ndarray, xy: np.ndarray, yaw: float, sensor: str, rng: np.random.Generator
) -> np.ndarray:
    near = world[np.hypot(world[:, 0] - xy[0], world[:, 1] - xy[1]) <= SENSOR_RANGE]
    count = min(_POINTS[sensor], len(near))
    chosen = near[rng.choice(len(near), size=count, replace=False)]
    world_t_robot = _rigid(yaw=yaw, translation=(xy[0], xy[1], 0.0))
    sensor_t_world = np.linalg.inv(world_t_robot @ ROBOT_T_SENSOR[sensor])
    local = chosen[:, :3] @ sensor_t_world[:3, :3].T + sensor_t_world[:3, 3]
    local += rng.normal(0.0, 0.02, local.shape)
    return np.column_stack((local, chosen[:, 3])).astype(np.float32)


def make_fixture_dataset(
    root: str | os.PathLike[str],
    seed: int = 0,
    runs: Sequence[str] = ("run1", "run2", "run3"),
    campaigns: Mapping[str, tuple[str, str]] | None = None,
    *,
    lanes: int = 2,
    row_length: float = 12.0,
    scan_period: float = 1.0,
    sensors: Sequence[str] = ("livox", "velodyne"),
    site: str = "vineyard",
) -> Path:
    """Write the fixture dataset under ``root`` and return ``root``.

    ``campaigns`` maps campaign index to (date, stage) (default: one early-growth,
    one flowering and one pre-harvest campaign). The same arguments always give
    the same files.
    """
    campaigns = dict(DEFAULT_CAMPAIGNS if campaigns is None else campaigns)
    unknown = [s for s in sensors if s not in ROBOT_T_SENSOR]
    if unknown:
        raise DatasetError(f"fixture sensors are {sorted(ROBOT_T_SENSOR)}; got {unknown}")
    if lanes < 1 or row_length <= 0 or scan_period <= 0:
        raise DatasetError("fixture needs lanes >= 1, row_length > 0 and scan_period > 0")
    root = Path(root)
    east0, north0, zone = latlon_to_utm(np.array([ORIGIN_LATLON[0]]), np.array([ORIGIN_LATLON[1]]))
    origin = np.array(
        [float(np.asarray(east0).reshape(-1)[0]), float(np.asarray(north0).reshape(-1)[0])]
    )
    world = _world(seed, lanes, row_length)

    for campaign_index, (campaign, (date, stage)) in enumerate(sorted(campaigns.items())):
        scene = np.concatenate((world, _canopy(seed, campaign_index, stage, lanes, row_length)))
        day = _dt.datetime.fromisoformat(date).replace(hour=10, tzinfo=_dt.timezone.utc)
        for run_index, run in enumerate(runs):
            if run == "run3" and campaign < RUN3_FIRST_CAMPAIGN:
                continue
            name = run_name(run, campaign, site)
            run_id = get_layout("tempo_vine").checked_run(site, name)
            waypoints = _route(run, lanes, row_length)
            duration = np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum() / SPEED
            t0 = int(day.timestamp() * 1e9) + run_index * 3_600_000_000_000
            rng = np.random.default_rng(
                np.random.SeedSequence([seed, 2, campaign_index, run_index])
            )

            gps_times = np.arange(-0.5, duration + 0.5 + 1e-9, 1.0 / GPS_RATE_HZ)
            gps_xy, _ = _sample_route(waypoints, gps_times)
            gps_xy = gps_xy + rng.normal(0.0, GPS_NOISE, gps_xy.shape) + origin
            lat, lon = utm_to_latlon(gps_xy[:, 0], gps_xy[:, 1], zone)
            write_gps_csv(
                get_layout("tempo_vine").gps_file(root, run_id),
                t0 + np.round(gps_times * 1e9).astype(np.int64),
                lat,
                lon,
                np.full(len(gps_times), 250.0) + rng.normal(0.0, 0.02, len(gps_times)),
                status=np.full(len(gps_times), 4),
            )

            scan_times = np.arange(0.0, duration + 1e-9, scan_period)
            scan_xy, scan_yaw = _sample_route(waypoints, scan_times)
            for sensor_index, sensor in enumerate(sensors):
                sensor_rng = np.random.default_rng(
                    np.random.SeedSequence([seed, 3, campaign_index, run_index, sensor_index])
                )
                delay = VELODYNE_DELAY_NS if sensor == "velodyne" else 0
                for t, xy, yaw in zip(scan_times, scan_xy, scan_yaw, strict=True):
                    points = _scan(scene, xy, float(yaw), sensor, sensor_rng)
                    stamp = t0 + round(t * 1e9) + delay
                    get_layout("tempo_vine").write_scan(root, run_id, sensor, stamp, points)

    write_campaigns_yaml(root, campaigns)
    extrinsics = fixture_extrinsics()
    write_calibration_yaml(root, {s: extrinsics[s] for s in sensors}, common_frame="livox")
    return root


def as_generic_sequences(
    tempo_root: Path,
    out: Path,
    folders: Mapping[str, str] | None = None,
) -> Path:
    """A TEMPO-VINE dataset rewritten as generic sequences: one folder ``<run>_<NN>`` per
    run with a scan folder per sensor (``folders``: sensor -> folder name; default livox/
    and velodyne/) and a ``poses.csv`` of the scans' GPS positions in local metres
    (easting - 500000, northing - 4000000), plus the calibration."""
    chosen = dict(folders or {"livox": "livox", "velodyne": "velodyne"})
    manifest = load_dataset(tempo_root, warn=False)
    for key, rows in manifest.groups(("site", "campaign", "run")):
        run = manifest.select(rows)
        sequence = out / f"{key[2]}_{key[1]}"
        for sensor, folder in chosen.items():
            target = sequence / folder
            target.mkdir(parents=True)
            for path in run.where(sensor=sensor).path:
                shutil.copy2(path, target / Path(path).name)
        reference = run.where(sensor=next(iter(chosen)))
        order = np.argsort(reference.timestamp)
        stamps = reference.timestamp[order]
        xy = reference.positions()[order] - [500_000.0, 4_000_000.0]
        # poses a little beyond the scans so the other sensors' scans are inside the track
        first, last = stamps[0] - 200_000_000, stamps[-1] + 200_000_000
        write_poses_csv(
            sequence / "poses.csv",
            np.concatenate([[first], stamps, [last]]),
            np.vstack([xy[:1], xy, xy[-1:]]),
        )
    write_calibration_yaml(out, fixture_extrinsics(), common_frame="livox")
    return out
