"""Robot routes through the rows and the resulting 6-DoF trajectories.

Routes (site frame, corridors numbered west to east from ``first_corridor``):

- ``run1``: ``run1_rows`` corridors, serpentine, the first driven north;
- ``run2``: ``run2_rows`` corridors; the first ones as in run1, the last
  ``run2_reversed`` ones driven in the opposite direction to run1 (taken from the
  far end back, which keeps the serpentine feasible);
- ``run3``: ``run3_rows`` corridors as a closed loop (back along the west edge);
- ``loop`` (BLT): ``run1_rows`` corridors as a closed loop.

The path is a polyline with rounded corners in the headlands, driven at about
1 m/s (slower in turns) with seeded lateral and heading wander. Height, roll and
pitch follow the ground under the wheels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinelpr.errors import ConfigError
from vinelpr.sim.config import TrajectoryConfig
from vinelpr.sim.layout import Ground, RowBlock
from vinelpr.sim.noise import ou_noise

__all__ = [
    "BASE_HEIGHT_M",
    "Leg",
    "Trajectory",
    "build_trajectory",
    "pose_matrices",
    "route_legs",
]

#: Height of the robot base origin above the ground.
BASE_HEIGHT_M = 0.25
_WHEELBASE_M = 0.7
_TRACK_M = 0.55
_DS = 0.05  # path sampling step (m)
_DT = 0.02  # trajectory sampling step (s)


@dataclass(frozen=True)
class Leg:
    """One corridor driven in one direction (+1 north, -1 south)."""

    corridor: int
    direction: int


@dataclass(frozen=True)
class Trajectory:
    """Poses sampled every 20 ms: position (site frame), roll/pitch/yaw (rad)."""

    time: np.ndarray  # (M,) s from the run start
    xyz: np.ndarray  # (M, 3)
    rpy: np.ndarray  # (M, 3), yaw unwrapped
    distance: np.ndarray  # (M,) travelled distance
    segment: np.ndarray  # (M,) corridor index when inside a corridor, -1 elsewhere
    legs: tuple[Leg, ...]
    closed: bool

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    @property
    def length(self) -> float:
        return float(self.distance[-1])

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated (xyz (N, 3), rpy (N, 3)) at times ``t`` (clamped to the run)."""
        t = np.asarray(t, dtype=np.float64)
        if t.size == 0:
            return np.zeros((*t.shape, 3)), np.zeros((*t.shape, 3))
        # interpolate within the samples that bracket ``t`` (a frame spans a few of them)
        lo = max(int(np.searchsorted(self.time, t.min(), side="right")) - 1, 0)
        hi = int(np.searchsorted(self.time, t.max(), side="left")) + 1
        window = slice(lo, hi)
        time = self.time[window]
        xyz = np.stack([np.interp(t, time, self.xyz[window, k]) for k in range(3)], -1)
        rpy = np.stack([np.interp(t, time, self.rpy[window, k]) for k in range(3)], -1)
        return xyz, rpy


def pose_matrices(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((rpy.shape[0], 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def _serpentine(corridors: list[int], first_direction: int) -> list[Leg]:
    return [Leg(c, first_direction * (1 if i % 2 == 0 else -1)) for i, c in enumerate(corridors)]


def route_legs(
    kind: str, cfg: TrajectoryConfig, n_corridors: int, site: str
) -> tuple[list[Leg], bool]:
    """The corridors of a run and whether the route closes on itself."""
    first = cfg.first_corridor if site == "vineyard" else 0
    if site == "vineyard":
        rows = {
            "run1": cfg.run1_rows,
            "run2": cfg.run2_rows,
            "run3": cfg.run3_rows,
            "loop": cfg.run1_rows,
        }
    else:
        rows = {k: min(cfg.pergola_rows, n_corridors) for k in ("run1", "run2", "loop")}
        rows["run3"] = min(cfg.run3_rows, n_corridors)
    if kind not in rows:
        raise ConfigError(f"unknown run kind {kind!r}")
    count = rows[kind]
    if first + count > n_corridors:
        raise ConfigError(f"{kind} needs {count} corridors from {first}, block has {n_corridors}")
    corridors = list(range(first, first + count))
    run1 = {leg.corridor: leg.direction for leg in _serpentine(corridors, +1)}
    if kind == "run2":
        reversed_n = cfg.run2_reversed if site == "vineyard" else count // 2
        keep = corridors[: count - reversed_n]
        legs = _serpentine(keep, +1)
        legs += [Leg(c, -run1[c]) for c in reversed(corridors[count - reversed_n :])]
        return legs, False
    legs = _serpentine(corridors, +1)
    return legs, kind in ("run3", "loop")


def _waypoints(legs: list[Leg], block: RowBlock, cfg: TrajectoryConfig, closed: bool) -> np.ndarray:
    cx = block.corridor_x
    y_south = block.row_y0.min() - cfg.row_exit_m
    y_north = block.row_y1.max() + cfg.row_exit_m
    depth = cfg.turn_radius_m
    west_lane = block.row_x.min() - 2.0
    east_lane = block.row_x.max() + 2.0

    def side_y(direction: int, exiting: bool) -> float:
        north = (direction > 0) == exiting
        return y_north if north else y_south

    pts: list[tuple[float, float]] = []
    first = legs[0]
    start = (cx[first.corridor], side_y(first.direction, False))
    pts.append(start)
    for leg, nxt in zip(legs, [*legs[1:], None], strict=True):
        x = cx[leg.corridor]
        y_exit = side_y(leg.direction, True)
        lane = y_exit + depth * (1 if y_exit == y_north else -1)
        if nxt is None:
            if not closed:
                pts.append((x, y_exit + (lane - y_exit) * 0.5))
                break
            x0 = start[0]
            if y_exit == start[1]:
                pts += [(x, lane), (x0, lane), start]
            else:
                other = start[1] + depth * (1 if start[1] == y_north else -1)
                pts += [(x, lane), (west_lane, lane), (west_lane, other), (x0, other), start]
            break
        nx = cx[nxt.corridor]
        y_entry = side_y(nxt.direction, False)
        if y_entry == y_exit:
            pts += [(x, lane), (nx, lane)]
        else:  # transfer to the other headland around the east end of the block
            other = y_entry + depth * (1 if y_entry == y_north else -1)
            pts += [(x, lane), (east_lane, lane), (east_lane, other), (nx, other)]
    return np.asarray(pts, dtype=np.float64)


def _fillet_path(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample a polyline with circular fillets at its corners; returns (xy, curvature)."""
    out: list[np.ndarray] = [points[:1]]
    curv: list[np.ndarray] = [np.zeros(1)]
    cursor = points[0]
    for i in range(1, len(points) - 1):
        a, b, c = points[i - 1], points[i], points[i + 1]
        u = (b - a) / np.linalg.norm(b - a)
        v = (c - b) / np.linalg.norm(c - b)
        cos_t = float(np.clip(np.dot(u, v), -1.0, 1.0))
        turn = np.arccos(cos_t)
        if turn < 1e-6:
            continue
        half = np.tan(turn / 2)
        r = min(radius, 0.5 * np.linalg.norm(b - a) / half, 0.5 * np.linalg.norm(c - b) / half)
        p_in = b - u * r * half
        p_out = b + v * r * half
        seg = _line(cursor, p_in)
        out.append(seg)
        curv.append(np.zeros(len(seg)))
        sign = np.sign(u[0] * v[1] - u[1] * v[0])
        centre = p_in + sign * r * np.array([-u[1], u[0]])
        a0 = np.arctan2(*(p_in - centre)[::-1])
        n = max(2, int(np.ceil(r * turn / _DS)))
        ang = a0 + sign * turn * np.arange(1, n + 1) / n
        arc = centre + r * np.stack([np.cos(ang), np.sin(ang)], 1)
        out.append(arc)
        curv.append(np.full(n, 1.0 / r))
        cursor = p_out
    seg = _line(cursor, points[-1])
    out.append(seg)
    curv.append(np.zeros(len(seg)))
    xy = np.concatenate(out)
    k = np.concatenate(curv)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
    return xy[keep], k[keep]


def _line(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / _DS)))
    return a + (b - a) * (np.arange(1, n + 1) / n)[:, None]


def build_trajectory(
    kind: str,
    block: RowBlock,
    ground: Ground,
    cfg: TrajectoryConfig,
    rng: np.random.Generator,
    site: str = "vineyard",
) -> Trajectory:
    """The trajectory of run ``kind`` through ``block``, with the wander drawn from ``rng``."""
    legs, closed = route_legs(kind, cfg, block.corridor_x.size, site)
    xy, curvature = _fillet_path(_waypoints(legs, block, cfg, closed), cfg.turn_radius_m)
    seg_len = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    tangent = np.gradient(xy, s, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    n = s.size
    # wander: a lateral offset that fades out in the turns, plus a heading oscillation
    in_turn = np.convolve((curvature > 0).astype(float), np.ones(41) / 41, mode="same")
    lateral = ou_noise(rng, n, _DS, 4.0, cfg.lateral_wander_m) * (1.0 - np.clip(3 * in_turn, 0, 1))
    path = xy + normal * lateral[:, None]
    heading = np.unwrap(np.arctan2(*np.gradient(path, s, axis=0).T[::-1]))
    heading = heading + ou_noise(rng, n, _DS, 1.5, np.deg2rad(cfg.heading_wander_deg))
    speed = cfg.speed_mps * (1.0 + ou_noise(rng, n, _DS, 10.0, cfg.speed_jitter))
    speed = np.where(curvature > 0, cfg.turn_speed_mps, speed)
    speed = np.convolve(np.pad(speed, 30, mode="edge"), np.ones(61) / 61, mode="valid")
    time = np.concatenate([[0.0], np.cumsum(seg_len / (0.5 * (speed[1:] + speed[:-1])))])
    # resample on a regular clock
    t = np.arange(0.0, time[-1] + 1e-9, _DT)
    px = np.interp(t, time, path[:, 0])
    py = np.interp(t, time, path[:, 1])
    yaw = np.interp(t, time, heading)
    dist = np.interp(t, time, s)
    cy, sy = np.cos(yaw), np.sin(yaw)
    hw = 0.5 * _WHEELBASE_M
    ht = 0.5 * _TRACK_M
    front = ground.height(px + hw * cy, py + hw * sy)
    rear = ground.height(px - hw * cy, py - hw * sy)
    left = ground.height(px - ht * sy, py + ht * cy)
    right = ground.height(px + ht * sy, py - ht * cy)
    pitch = -np.arctan2(front - rear, _WHEELBASE_M) + ou_noise(
        rng, t.size, _DT, 0.3, np.deg2rad(0.3)
    )
    roll = np.arctan2(left - right, _TRACK_M) + ou_noise(rng, t.size, _DT, 0.3, np.deg2rad(0.3))
    z = 0.25 * (front + rear + left + right) + BASE_HEIGHT_M
    cx = block.corridor_x
    y_lo, y_hi = block.corridor_y
    segment = np.full(t.size, -1, dtype=np.int64)
    for leg in legs:
        inside = (
            (np.abs(px - cx[leg.corridor]) < 0.6)
            & (py > y_lo[leg.corridor])
            & (py < y_hi[leg.corridor])
        )
        segment[inside] = leg.corridor
    return Trajectory(
        time=t,
        xyz=np.stack([px, py, z], 1),
        rpy=np.stack([roll, pitch, yaw], 1),
        distance=dist,
        segment=segment,
        legs=tuple(legs),
        closed=closed,
    )
