"""Rendering one LiDAR frame: rays from the moving sensor, hits, detection, noise.

Every ray is fired at its own time within the frame, from the sensor pose at that
time, and its point is expressed in the sensor frame *at that time* (what a driver
without de-skewing publishes): the motion of the robot during the 0.1 s frame
distorts the cloud as in real data.

Detection: the return power falls with range and grows with the effective
reflectivity (reflectivity x cos incidence). A target is seen up to the
sensor's detection range for that reflectivity (interpolated on a power law
between the 10 % and 80 % ranges of the data sheet), with a soft edge, and any
return can drop out. Porous surfaces (grass, fence mesh) return with their
per-face probability; thin wires with a probability that falls as the beam
footprint widens with range.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vinelpr.sim.raycast import make_caster
from vinelpr.sim.sensors import Pattern, SensorModel
from vinelpr.sim.trajectory import Trajectory, pose_matrices
from vinelpr.sim.world import MATERIALS, WIRE_TUBE_RADIUS_M, Surface, World, material_id

__all__ = ["ScanPoints", "SceneCaster", "label_of", "material_names", "render_scan"]

_MAX_POROUS_LAYERS = 4
_POSE_SAMPLES = 256
_WIRE_GAIN = 3.0  # a wire returns when it intercepts >= 1/3 of the beam at the threshold
_POROUS_COS = 0.6  # incidence factor of grass / mesh (blades face every way)


@dataclass(frozen=True)
class ScanPoints:
    """A rendered frame in the sensor frame, in firing order."""

    points: np.ndarray  # (N, 4) float32: x, y, z, intensity (0-255)
    time: np.ndarray  # (N,) float32 seconds from the frame start
    ring: np.ndarray  # (N,) int16
    label: np.ndarray  # (N,) int16 material index (see world.MATERIALS)
    distance: np.ndarray  # (N,) float32 measured range
    n_rays: int

    def __len__(self) -> int:
        return int(self.points.shape[0])


class SceneCaster:
    """Ray casters over a world's solid and porous surfaces, with per-face attributes."""

    def __init__(self, world: World, backend: str = "embree") -> None:
        self.world = world
        self.solid = make_caster([s.mesh for s in world.solid], backend)
        self.porous = make_caster([s.mesh for s in world.porous], backend)
        self.solid_material = _per_face(world.solid, lambda s: np.full(s.mesh.n_faces, s.material))
        self.solid_reflectivity = _per_face(world.solid, lambda s: s.reflectivity)
        self.porous_material = _per_face(
            world.porous, lambda s: np.full(s.mesh.n_faces, s.material)
        )
        self.porous_reflectivity = _per_face(world.porous, lambda s: s.reflectivity)
        self.porous_probability = _per_face(world.porous, lambda s: s.hit_probability)
        self.porous_thin = _per_face(world.porous, lambda s: np.full(s.mesh.n_faces, s.thin_radius))
        self.solid_material = self.solid_material.astype(np.int16)
        self.porous_material = self.porous_material.astype(np.int16)


def _per_face(surfaces: tuple[Surface, ...], values: Callable[[Surface], np.ndarray]) -> np.ndarray:
    """Concatenate a per-face attribute over surfaces (faces numbered as in the casters)."""
    if not surfaces:
        return np.zeros(0)
    return np.concatenate([np.asarray(values(s), dtype=np.float64) for s in surfaces])


def _transform(mount: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return mount[:3, :3], mount[:3, 3]


def render_scan(
    scene: SceneCaster,
    sensor: SensorModel,
    pattern: Pattern,
    mount: np.ndarray,
    trajectory: Trajectory,
    frame_start_s: float,
    rng: np.random.Generator,
) -> ScanPoints:
    """Render one frame of ``sensor`` (mounted by base->sensor ``mount``) starting at a run time."""
    d_s = pattern.directions()
    o_s = pattern.origins()
    R_bs, t_bs = _transform(mount)
    # poses on a fine clock through the frame (0.4 ms apart: sub-millimetre at robot speeds)
    period = float(pattern.time.max()) if pattern.size else 0.0
    clock = np.linspace(0.0, period, _POSE_SAMPLES)
    xyz_k, rpy_k = trajectory.pose(frame_start_s + clock)
    R_k = pose_matrices(rpy_k)
    k = np.rint(pattern.time * ((_POSE_SAMPLES - 1) / max(period, 1e-12))).astype(np.int64)
    R_wb = R_k[k]
    xyz = xyz_k[k]
    origins = xyz + np.einsum("nij,nj->ni", R_wb, o_s @ R_bs.T + t_bs)
    dirs = np.einsum("nij,nj->ni", R_wb, d_s @ R_bs.T)
    n = dirs.shape[0]
    r_max = sensor.max_range_m

    solid = scene.solid.intersect(origins, dirs, r_max)
    dist = solid.distance.copy()
    hit = solid.hit.copy()
    face = np.maximum(solid.face, 0)
    label = np.where(hit, scene.solid_material[face] if face.size else 0, -1).astype(np.int16)
    refl = np.where(hit, scene.solid_reflectivity[face] if face.size else 0.0, 0.0)
    cos_inc = np.abs(np.einsum("ij,ij->i", solid.normal, dirs))

    # porous layers in front of the solid hit: accept with their probability or go on
    start = np.zeros(n)
    active = np.arange(n)
    for _ in range(_MAX_POROUS_LAYERS):
        if active.size == 0 or scene.porous.n_faces == 0:
            break
        limit = np.where(hit[active], dist[active], r_max) - start[active]
        o = origins[active] + start[active, None] * dirs[active]
        layer = scene.porous.intersect(o, dirs[active], limit)
        got = layer.hit
        pf = np.maximum(layer.face, 0)
        t_abs = start[active] + layer.distance
        prob = np.where(got, scene.porous_probability[pf], 0.0)
        thin = scene.porous_thin[pf]
        is_thin = got & (thin > 0)
        if is_thin.any():
            share = _WIRE_GAIN * 2.0 * thin / sensor.footprint_m(np.where(is_thin, t_abs, 1.0))
            prob = np.where(is_thin, prob * np.minimum(share, 1.0), prob)
        accept = got & (rng.random(active.size) < prob)
        idx = active[accept]
        dist[idx] = t_abs[accept]
        hit[idx] = True
        label[idx] = scene.porous_material[pf[accept]]
        refl[idx] = scene.porous_reflectivity[pf[accept]]
        cos_inc[idx] = np.where(
            scene.porous_thin[pf[accept]] > 0,
            np.abs(np.einsum("ij,ij->i", layer.normal[accept], dirs[idx])),
            _POROUS_COS,
        )
        go_on = got & ~accept
        # past a rejected wire tube (entry and exit are one chance), just past a sheet
        skip = np.where(thin[go_on] > 0, 3.0 * WIRE_TUBE_RADIUS_M, 1e-4)
        start[active[go_on]] = t_abs[go_on] + skip
        active = active[go_on]

    effective = refl * np.maximum(cos_inc, 0.05)
    detect_range = sensor.range_for_reflectivity(effective)
    with np.errstate(over="ignore"):
        p_detect = (1.0 - sensor.dropout) / (
            1.0 + np.exp((dist - detect_range) / (0.05 * detect_range))
        )
    keep = hit & (dist >= sensor.min_range_m) & (rng.random(n) < np.where(hit, p_detect, 0.0))
    measured = dist[keep] + rng.normal(0.0, sensor.range_sigma_m, int(keep.sum()))
    points = o_s[keep] + measured[:, None] * d_s[keep]
    intensity = (
        100.0 * refl[keep] * (0.6 + 0.4 * cos_inc[keep]) * rng.lognormal(0.0, 0.1, measured.size)
    )
    cloud = np.concatenate([points, np.clip(np.round(intensity), 0, 255)[:, None]], 1)
    return ScanPoints(
        points=cloud.astype(np.float32),
        time=pattern.time[keep].astype(np.float32),
        ring=pattern.ring[keep].astype(np.int16),
        label=label[keep],
        distance=measured.astype(np.float32),
        n_rays=n,
    )


def material_names(labels: np.ndarray) -> np.ndarray:
    """Material names of label indices (for inspection and tests)."""
    names = np.array([m.name for m in MATERIALS])
    return names[labels]


def label_of(name: str) -> int:
    """Label index of a material name."""
    return material_id(name)
