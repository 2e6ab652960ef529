"""Rendering one LiDAR frame: rays from the moving sensor, hits, detection, noise.

Every ray is fired at its own time within the frame, from the sensor pose at that
time, and its point is expressed in the sensor frame *at that time* (what a driver
without de-skewing publishes): the motion of the robot during the 0.1 s frame
distorts the cloud as in real data.

Hits: solid and porous surfaces share one Embree scene (built once per campaign
and reused for every frame). A ray that first meets a porous surface (grass,
fence mesh, a thin wire) returns from it with the surface's probability;
otherwise it goes on from just behind it, up to ``_MAX_LAYERS`` porous layers
(a ray still passing through layers after that is lost, as a return split over
many partial targets is). Thin wires return with a probability that falls as the
beam footprint widens with range.

Detection: the return power falls with range and grows with the effective
reflectivity (reflectivity x cos incidence). A target is seen up to the
sensor's detection range for that reflectivity (interpolated on a power law
between the 10 % and 80 % ranges of the data sheet), with a soft edge, and any
return can drop out. Each sensor has its own noise: range noise with a floor and a
part that grows with distance relative to the target's detection range (weak
returns are noisier), and an angular error of the beam direction (large for the
Mid-360's prism scanner, negligible for an encoder-read spinning head).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vinelpr.sim.raycast import make_caster
from vinelpr.sim.sensors import Pattern, SensorModel
from vinelpr.sim.trajectory import Trajectory, pose_matrices
from vinelpr.sim.world import MATERIALS, WIRE_TUBE_RADIUS_M, Surface, World, material_id

__all__ = ["ScanPoints", "SceneCaster", "label_of", "material_names", "render_scan", "sensor_rays"]

_MAX_LAYERS = 6
_POSE_SAMPLES = 256
_WIRE_GAIN = 3.0  # a wire returns when it intercepts >= 1/3 of the beam at the threshold
_POROUS_COS = 0.6  # incidence factor of grass / mesh (blades face every way)
_SHEET_SKIP_M = 1e-3  # restart this far behind a rejected porous sheet (float32 safe)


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
    """One ray caster over a world's solid and porous surfaces, with per-face attributes.

    Faces are numbered solid surfaces first, then porous ones; ``porous[f]`` tells
    them apart. Build it once per world: the Embree scene (built here) then serves
    every frame of the campaign.
    """

    def __init__(self, world: World, backend: str = "embree") -> None:
        self.world = world
        surfaces = world.solid + world.porous
        self.caster = make_caster([s.mesh for s in surfaces], backend)
        self.n_faces = self.caster.n_faces
        self.material = _per_face(surfaces, lambda s: np.full(s.mesh.n_faces, s.material))
        self.material = self.material.astype(np.int16)
        self.reflectivity = _per_face(surfaces, lambda s: s.reflectivity)
        self.probability = _per_face(surfaces, lambda s: s.hit_probability)
        self.thin = _per_face(surfaces, lambda s: np.full(s.mesh.n_faces, s.thin_radius))
        n_solid = sum(s.mesh.n_faces for s in world.solid)
        self.porous = np.arange(self.n_faces) >= n_solid
        self.probability[~self.porous] = 1.0
        self.caster.prepare()


def _per_face(surfaces: tuple[Surface, ...], values: Callable[[Surface], np.ndarray]) -> np.ndarray:
    """Concatenate a per-face attribute over surfaces (faces numbered as in the caster)."""
    if not surfaces:
        return np.zeros(0)
    return np.concatenate([np.asarray(values(s), dtype=np.float64) for s in surfaces])


def sensor_rays(
    pattern: Pattern, mount: np.ndarray, trajectory: Trajectory, frame_start_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Site-frame origins and unit directions (N, 3) of a frame's rays, float32.

    Each ray leaves from the sensor pose at its firing time (poses on a fine clock,
    0.4 ms apart at 10 Hz: sub-millimetre at robot speeds).
    """
    period = float(pattern.time.max()) if pattern.size else 0.0
    clock = np.linspace(0.0, period, _POSE_SAMPLES)
    xyz_k, rpy_k = trajectory.pose(frame_start_s + clock)
    R_k = pose_matrices(rpy_k)
    M_k = (R_k @ mount[:3, :3]).astype(np.float32)  # site <- sensor rotation at each tick
    c_k = (xyz_k + R_k @ mount[:3, 3]).astype(np.float32)  # sensor origin at each tick
    k = np.rint(pattern.time * ((_POSE_SAMPLES - 1) / max(period, 1e-12))).astype(np.intp)
    M = M_k[k]
    dirs = np.einsum("nij,nj->ni", M, pattern.directions().astype(np.float32))
    origins = c_k[k]
    if pattern.origin_offset_m:
        origins += np.einsum("nij,nj->ni", M, pattern.origins().astype(np.float32))
    return origins, dirs


def _cast(
    scene: SceneCaster,
    sensor: SensorModel,
    origins: np.ndarray,
    dirs: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance, face, |cos incidence|) of the surface each ray returns from (face -1: none)."""
    n = origins.shape[0]
    r_max = np.float32(sensor.max_range_m)
    dist = np.full(n, np.inf, dtype=np.float32)
    face = np.full(n, -1, dtype=np.int64)
    cos_inc = np.zeros(n, dtype=np.float32)
    active = np.arange(n)
    start = np.zeros(n, dtype=np.float32)
    if scene.n_faces == 0:
        return dist, face, cos_inc
    o, d = origins, dirs
    for _ in range(_MAX_LAYERS):
        t_hit, f, cos = scene.caster.cast(o, d, r_max - start)
        got = f >= 0  # f = -1 (a miss) reads the last face's attributes: always masked
        t_abs = start + t_hit
        porous = got & scene.porous[f]
        passed = np.zeros(active.size, dtype=bool)
        if porous.any():
            pi = np.flatnonzero(porous)
            prob = scene.probability[f[pi]]
            thin = scene.thin[f[pi]]
            wire = thin > 0
            if wire.any():
                share = _WIRE_GAIN * 2.0 * thin[wire] / sensor.footprint_m(t_abs[pi[wire]])
                prob[wire] *= np.minimum(share, 1.0)
            passed[pi] = rng.random(pi.size) >= prob
            cos[pi[~wire]] = _POROUS_COS  # grass and mesh sheets: blades face every way
        stop = np.flatnonzero(got & ~passed)
        idx = active[stop]
        dist[idx] = t_abs[stop]
        face[idx] = f[stop]
        cos_inc[idx] = cos[stop]
        go_on = np.flatnonzero(passed)
        if go_on.size == 0:
            break
        # past a rejected wire tube (entry and exit are one chance), just past a sheet
        skip = np.where(scene.thin[f[go_on]] > 0, 3.0 * WIRE_TUBE_RADIUS_M, _SHEET_SKIP_M)
        start = t_abs[go_on] + skip.astype(np.float32)
        active = active[go_on]
        d = dirs[active]
        o = origins[active] + start[:, None] * d
    return dist, face, cos_inc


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
    origins, dirs = sensor_rays(pattern, mount, trajectory, frame_start_s)
    dist, face, cos_inc = _cast(scene, sensor, origins, dirs, rng)

    cand = np.flatnonzero((face >= 0) & (dist >= sensor.min_range_m))
    f = face[cand]
    refl = scene.reflectivity[f]
    cos_c = cos_inc[cand].astype(np.float64)
    r = dist[cand].astype(np.float64)
    detect_range = sensor.range_for_reflectivity(refl * np.maximum(cos_c, 0.05))
    with np.errstate(over="ignore"):
        p_detect = (1.0 - sensor.dropout) / (
            1.0 + np.exp((r - detect_range) / (0.05 * detect_range))
        )
    sel = rng.random(cand.size) < p_detect
    keep = cand[sel]
    effective = refl[sel] * np.maximum(cos_c[sel], 0.05)
    sigma = sensor.range_sigma(r[sel], effective)
    measured = r[sel] + sigma * rng.standard_normal(keep.size)
    points = measured[:, None] * _jittered(pattern.directions()[keep], sensor, rng)
    if pattern.origin_offset_m:
        points += pattern.origins()[keep]
    intensity = 100.0 * refl[sel] * (0.6 + 0.4 * cos_c[sel]) * rng.lognormal(0.0, 0.1, keep.size)
    cloud = np.empty((keep.size, 4), dtype=np.float32)
    cloud[:, :3] = points
    cloud[:, 3] = np.clip(np.round(intensity), 0, 255)
    return ScanPoints(
        points=cloud,
        time=pattern.time[keep].astype(np.float32),
        ring=pattern.ring[keep].astype(np.int16),
        label=scene.material[f[sel]],
        distance=measured.astype(np.float32),
        n_rays=int(pattern.size),
    )


def _jittered(directions: np.ndarray, sensor: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Unit directions with the sensor's angular error (1 sigma, split over two axes)."""
    if sensor.angular_sigma_deg <= 0.0 or directions.shape[0] == 0:
        return directions
    d = np.asarray(directions, dtype=np.float64)
    # two unit vectors across each ray (rays are never vertical for these sensors)
    across = np.stack([-d[:, 1], d[:, 0], np.zeros(d.shape[0])], 1)
    across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-9)
    up = np.cross(d, across)
    sigma = np.deg2rad(sensor.angular_sigma_deg) / np.sqrt(2.0)
    step = sigma * rng.standard_normal((d.shape[0], 2))
    out = d + step[:, :1] * across + step[:, 1:] * up
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def material_names(labels: np.ndarray) -> np.ndarray:
    """Material names of label indices (for inspection and tests)."""
    names = np.array([m.name for m in MATERIALS])
    return names[labels]


def label_of(name: str) -> int:
    """Label index of a material name."""
    return material_id(name)
