"""What changes between the runs of one campaign: wind in the canopy, people, vehicles.

A campaign's world (:func:`vinelpr.sim.world.build_world`) fixes the permanent
structure and that date's foliage. Each run then sees it a little differently:

- **wind**: the run draws a wind direction, a downwind lean of the shoot tips and a
  per-leaf flutter; every leaf triangle moves by (lean + flutter) scaled by its
  height in the canopy to the power 1.5 (the cordon holds still, the tips sway);
- **people** standing beside the vines in random corridors, off the robot's lane;
- **vehicles** parked in the headlands, clear of the turns.

Everything is drawn from the run's own stream, so the variation does not depend on
the order in which runs are rendered.
"""

from __future__ import annotations

import numpy as np

from vinelpr.sim.config import VariationConfig
from vinelpr.sim.layout import Layout, RowBlock
from vinelpr.sim.meshing import Mesh, boxes
from vinelpr.sim.world import Surface, World, material_id

__all__ = ["apply_run_variation", "parked_vehicles", "standing_people", "wind_moved"]

_HEADLAND_CLEAR_M = 9.0  # vehicles park at least this far beyond the row ends (turns are nearer)
_LANE_OFFSET_M = (0.5, 0.7)  # a person stands this far from the corridor's centre line


def wind_moved(
    mesh: Mesh, height_fraction: np.ndarray, config: VariationConfig, rng: np.random.Generator
) -> Mesh:
    """Leaf triangles (three vertices each) moved by one run's wind.

    ``height_fraction`` (F,) is each leaf's height in the canopy (0 at the bottom, 1 at
    the top); the displacement is ``height_fraction ** 1.5`` times the run's lean plus
    the leaf's own flutter.
    """
    n = mesh.n_faces
    if n == 0:
        return mesh
    if mesh.vertices.shape[0] != 3 * n:
        raise ValueError("wind_moved expects one separate triangle (three vertices) per leaf")
    direction = rng.uniform(0.0, 2.0 * np.pi)
    lean = rng.uniform(*config.wind_lean_m) * np.array([np.cos(direction), np.sin(direction), 0])
    flutter = rng.uniform(*config.wind_flutter_m)
    jitter = rng.standard_normal((n, 3)) * (flutter * np.array([1.0, 1.0, 0.5]))
    weight = np.clip(np.asarray(height_fraction, dtype=np.float64), 0.0, 1.0) ** 1.5
    shift = weight[:, None] * (lean[None, :] + jitter)
    vertices = mesh.vertices.reshape(n, 3, 3) + shift[:, None, :]
    return Mesh(vertices.reshape(-1, 3), mesh.faces)


def _leaf_height_fraction(mesh: Mesh, world: World, layout: Layout) -> np.ndarray:
    centre = mesh.vertices.reshape(-1, 3, 3).mean(axis=1)
    phen = world.phenology
    above = centre[:, 2] - layout.ground.height(centre[:, 0], centre[:, 1])
    span = max(phen.canopy_top_m - phen.canopy_bottom_m, 1e-3)
    return np.clip((above - phen.canopy_bottom_m) / span, 0.0, 1.0)


def standing_people(layout: Layout, count: int, rng: np.random.Generator) -> Mesh:
    """``count`` people (boxes 0.45 x 0.3 m, 1.6-1.9 m tall) beside the vines of random
    corridors of the trellis block."""
    if count == 0:
        return Mesh.empty()
    block = layout.trellis
    corridor = rng.integers(0, block.corridor_x.size, count)
    y_lo, y_hi = block.corridor_y
    y = rng.uniform(y_lo[corridor] + 2.0, y_hi[corridor] - 2.0)
    side = rng.choice([-1.0, 1.0], count)
    x = block.corridor_x[corridor] + side * rng.uniform(*_LANE_OFFSET_M, count)
    height = rng.uniform(1.6, 1.9, count)
    size = np.stack([np.full(count, 0.3), np.full(count, 0.45), height], 1)
    base = np.stack([x, y, layout.ground.height(x, y) - 0.02], 1)
    return boxes(base, size, rng.uniform(-0.4, 0.4, count))


def parked_vehicles(layout: Layout, count: int, rng: np.random.Generator) -> Mesh:
    """``count`` vehicles parked in the headlands of the row blocks, clear of the turns."""
    if count == 0:
        return Mesh.empty()
    blocks: list[RowBlock] = list(layout.blocks().values())
    centres, sizes = [], []
    for _ in range(count):
        block = blocks[int(rng.integers(len(blocks)))]
        xmin, xmax, ymin, ymax = block.bounds
        north = bool(rng.integers(2))
        offset = _HEADLAND_CLEAR_M + rng.uniform(0.0, 10.0)
        y = ymax + offset if north else ymin - offset
        x = rng.uniform(xmin, xmax)
        centres.append((x, y, float(layout.ground.height(np.array(x), np.array(y))) - 0.05))
        sizes.append((rng.uniform(4.2, 5.0), rng.uniform(1.8, 2.0), rng.uniform(1.6, 2.3)))
    return boxes(np.asarray(centres), np.asarray(sizes), rng.uniform(-np.pi, np.pi, count))


def apply_run_variation(
    world: World, layout: Layout, config: VariationConfig, rng: np.random.Generator
) -> World:
    """``world`` as one run sees it: wind-moved leaves, people and parked vehicles."""
    leaf = material_id("leaf")
    solid: list[Surface] = []
    for surface in world.solid:
        if surface.material == leaf and surface.mesh.n_faces:
            fraction = _leaf_height_fraction(surface.mesh, world, layout)
            moved = wind_moved(surface.mesh, fraction, config, rng)
            surface = Surface(
                surface.material,
                moved,
                surface.reflectivity,
                surface.hit_probability,
                surface.thin_radius,
            )
        solid.append(surface)
    people = standing_people(layout, config.people, rng)
    vehicles = parked_vehicles(layout, config.vehicles, rng)
    if people.n_faces:
        solid.append(Surface.make("person", people))
    if vehicles.n_faces:
        solid.append(Surface.make("vehicle", vehicles))
    return World(world.campaign, world.phenology, tuple(solid), world.porous, world.canopy_leaves)
