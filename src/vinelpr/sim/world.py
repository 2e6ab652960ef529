"""The world of one campaign: triangle surfaces with materials, ready for ray casting.

Surfaces come in two kinds:

- *solid* surfaces always return a hit (ground, posts, trunks, leaves, buildings...);
- *porous* surfaces return a hit with a probability, otherwise the ray goes on:
  grass (a surface at the grass height, hit with the grass density), wire-mesh
  fencing, and thin wires. Wires are inflated to a tube about the beam footprint
  wide; the hit probability then depends on the range and the sensor's beam
  (see :mod:`vinelpr.sim.scan`), so thin wires are seen at close range and
  disappear with distance, as with a real LiDAR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinelpr.sim.config import CampaignConfig, SimConfig
from vinelpr.sim.foliage import (
    LeafSet,
    bunch_centres,
    grass_surface,
    pergola_canopy,
    tree_crowns,
    trellis_canopy,
)
from vinelpr.sim.layout import Layout, RowBlock
from vinelpr.sim.meshing import (
    Mesh,
    boxes,
    concat,
    cylinders,
    ellipsoids,
    gable_roofs,
    height_field,
)
from vinelpr.sim.phenology import Phenology, phenology_for_date
from vinelpr.sim.seeding import rng_for

__all__ = ["MATERIALS", "WIRE_TUBE_RADIUS_M", "Material", "Surface", "World", "build_world"]

#: Radius of the tube a thin wire is inflated to (about a beam footprint at a few metres).
WIRE_TUBE_RADIUS_M = 0.012


@dataclass(frozen=True)
class Material:
    """A surface class: its name (semantic label) and reflectivity at 905 nm (0-1)."""

    name: str
    reflectivity: float


MATERIALS: tuple[Material, ...] = (
    Material("ground", 0.25),
    Material("grass", 0.45),
    Material("post", 0.35),
    Material("end_post", 0.40),
    Material("trunk", 0.20),
    Material("cordon", 0.25),
    Material("wire", 0.55),
    Material("leaf", 0.45),
    Material("bunch", 0.22),
    Material("building", 0.55),
    Material("roof", 0.30),
    Material("shed", 0.60),
    Material("vehicle", 0.80),
    Material("tree_trunk", 0.20),
    Material("tree_leaf", 0.40),
    Material("fence", 0.50),
    Material("person", 0.30),
)
_MATERIAL_INDEX = {m.name: i for i, m in enumerate(MATERIALS)}


def material_id(name: str) -> int:
    """Index of a material in :data:`MATERIALS`."""
    return _MATERIAL_INDEX[name]


@dataclass(frozen=True)
class Surface:
    """One geometry of the scene: a mesh of one material with per-face attributes."""

    material: int
    mesh: Mesh
    reflectivity: np.ndarray  # (F,) 0-1
    hit_probability: np.ndarray  # (F,) 1 for solid surfaces
    thin_radius: float = 0.0  # > 0: a wire of this true radius inflated to a tube

    @staticmethod
    def make(
        name: str,
        mesh: Mesh,
        reflectivity: np.ndarray | float | None = None,
        hit_probability: np.ndarray | float = 1.0,
        thin_radius: float = 0.0,
    ) -> Surface:
        n = mesh.n_faces
        refl = MATERIALS[material_id(name)].reflectivity if reflectivity is None else reflectivity
        return Surface(
            material=material_id(name),
            mesh=mesh,
            reflectivity=np.broadcast_to(np.asarray(refl, dtype=np.float64), (n,)).copy(),
            hit_probability=np.broadcast_to(np.asarray(hit_probability, np.float64), (n,)).copy(),
            thin_radius=thin_radius,
        )


@dataclass(frozen=True)
class World:
    """All surfaces of the site on one campaign date."""

    campaign: CampaignConfig
    phenology: Phenology
    solid: tuple[Surface, ...]
    porous: tuple[Surface, ...]
    canopy_leaves: LeafSet

    def face_count(self) -> dict[str, int]:
        """Number of triangles per material name (solid and porous together)."""
        out: dict[str, int] = {}
        for s in self.solid + self.porous:
            name = MATERIALS[s.material].name
            out[name] = out.get(name, 0) + s.mesh.n_faces
        return out


def _posts_and_trunks(block: RowBlock, layout: Layout) -> list[Surface]:
    g = layout.ground
    px, py = block.post_xy[:, 0], block.post_xy[:, 1]
    base = np.stack([px, py, g.height(px, py) - 0.05], 1)
    top = base + np.concatenate([block.post_lean, block.post_height[:, None] + 0.05], 1)
    end = block.post_is_end
    surfaces = [
        Surface.make("post", cylinders(base[~end], top[~end], block.post_radius[~end], sides=6)),
        Surface.make("end_post", cylinders(base[end], top[end], block.post_radius[end], sides=8)),
    ]
    alive = block.vine_alive
    vx, vy = block.vine_xy[alive, 0], block.vine_xy[alive, 1]
    tb = np.stack([vx, vy, g.height(vx, vy) - 0.05], 1)
    tt = tb + np.concatenate(
        [block.trunk_lean[alive], np.full((tb.shape[0], 1), block.trunk_height + 0.05)], 1
    )
    surfaces.append(
        Surface.make("trunk", cylinders(tb, tt, block.trunk_radius[alive], sides=6, caps=False))
    )
    return surfaces


def _row_segments(block: RowBlock, layout: Layout, height: float, dx: float) -> np.ndarray:
    """Segments (S, 2, 3) between consecutive posts of each row at ``height`` above ground."""
    g = layout.ground
    segs = []
    for r in range(block.row_x.size):
        xy = block.post_xy[block.post_row == r]
        xy = xy[np.argsort(xy[:, 1])]
        x = xy[:, 0] + dx
        z = g.height(xy[:, 0], xy[:, 1]) + height
        p = np.stack([x, xy[:, 1], z], 1)
        segs.append(np.stack([p[:-1], p[1:]], 1))
    return np.concatenate(segs)


def _wires(block: RowBlock, layout: Layout) -> tuple[list[Surface], list[Surface]]:
    """(solid cordon, porous wires) of a row block."""
    solid, porous = [], []
    if block.kind == "trellis":
        cordon = _row_segments(block, layout, block.trunk_height, 0.0)
        solid.append(Surface.make("cordon", cylinders(cordon[:, 0], cordon[:, 1], 0.02, sides=6)))
        segments = []
        for k, h in enumerate(block.wire_heights):
            offsets = (0.0,) if k == 0 else (-0.12, 0.12)
            segments += [_row_segments(block, layout, h, dx) for dx in offsets]
        # anchor wires from the top of each end post to the ground outside the row
        end = block.post_is_end
        exy = block.post_xy[end]
        top = np.concatenate(
            [
                exy + block.post_lean[end],
                (layout.ground.height(*exy.T) + block.post_height[end])[:, None],
            ],
            axis=1,
        )
        y_mid = 0.5 * (block.row_y0.min() + block.row_y1.max())
        out = np.sign(exy[:, 1] - y_mid)
        gy = exy[:, 1] + out * 1.4
        anchor = np.stack([exy[:, 0], gy, layout.ground.height(exy[:, 0], gy)], 1)
        segments.append(np.stack([top, anchor], 1))
    else:
        segments = [_row_segments(block, layout, block.canopy_height, 0.0)]
        # cross wires between neighbouring rows at every post position of the first row
        g = layout.ground
        ys = np.sort(block.post_xy[block.post_row == 0, 1])
        x0, x1 = block.row_x[:-1], block.row_x[1:]
        X0, Y = np.meshgrid(x0, ys, indexing="ij")
        X1, _ = np.meshgrid(x1, ys, indexing="ij")
        p0 = np.stack(
            [X0.ravel(), Y.ravel(), g.height(X0.ravel(), Y.ravel()) + block.canopy_height], 1
        )
        p1 = np.stack(
            [X1.ravel(), Y.ravel(), g.height(X1.ravel(), Y.ravel()) + block.canopy_height], 1
        )
        segments.append(np.stack([p0, p1], 1))
    seg = np.concatenate(segments)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    seg = seg[length > 1e-3]
    tube = cylinders(seg[:, 0], seg[:, 1], WIRE_TUBE_RADIUS_M, sides=4, caps=False)
    porous.append(Surface.make("wire", tube, thin_radius=block.wire_radius))
    return solid, porous


def _landmarks(layout: Layout, rng: np.random.Generator) -> tuple[list[Surface], list[Surface]]:
    lm = layout.landmarks
    g = layout.ground
    solid: list[Surface] = []
    porous: list[Surface] = []
    for kind in ("building", "shed", "vehicle"):
        sel = np.array([k == kind for k in lm.box_kind], dtype=bool)
        if not sel.any():
            continue
        centre = lm.box_centre[sel].copy()
        size = lm.box_size[sel]
        yaw = lm.box_yaw[sel]
        # sunk 0.3 m into the ground, so that no slope leaves a gap under a wall
        centre[:, 2] = g.height(centre[:, 0], centre[:, 1]) - 0.3
        lift = size.copy()
        lift[:, 2] += 0.3
        if kind == "vehicle":
            body_c = centre + np.array([0.0, 0.0, 0.6])
            body = boxes(body_c, size * [1.0, 1.0, 0.45], yaw)
            cabin = boxes(
                body_c + np.stack([0.6 * np.cos(yaw), 0.6 * np.sin(yaw), 0.45 * size[:, 2]], 1),
                size * [0.5, 0.95, 0.4],
                yaw,
            )
            solid.append(Surface.make("vehicle", concat([body, cabin])))
            continue
        solid.append(Surface.make(kind, boxes(centre, lift, yaw)))
        roofed = lm.box_roof[sel] > 0
        if roofed.any():
            roof = gable_roofs(centre[roofed], lift[roofed], lm.box_roof[sel][roofed], yaw[roofed])
            solid.append(Surface.make("roof", roof))
    if lm.tree_xy.size:
        tx, ty = lm.tree_xy[:, 0], lm.tree_xy[:, 1]
        base = np.stack([tx, ty, g.height(tx, ty) - 0.1], 1)
        top = base + np.stack([rng.normal(0, 0.2, tx.size), rng.normal(0, 0.2, tx.size),
                               lm.tree_trunk_height + lm.tree_crown_radii[:, 2]], 1)  # fmt: skip
        solid.append(Surface.make("tree_trunk", cylinders(base, top, lm.tree_trunk_radius, 10)))
        crowns = tree_crowns(lm, g, rng)
        refl = np.clip(0.4 * rng.uniform(0.8, 1.2, crowns.n_faces), 0.02, 0.95)
        solid.append(Surface.make("tree_leaf", crowns, refl))
    if lm.fence_xy.shape[0] >= 2:
        fx, fy = lm.fence_xy[:, 0], lm.fence_xy[:, 1]
        fz = g.height(fx, fy)
        base = np.stack([fx, fy, fz - 0.05], 1)
        top = base + np.array([0.0, 0.0, lm.fence_height + 0.05])
        solid.append(Surface.make("fence", cylinders(base, top, 0.04, sides=6)))
        # wire-mesh panels between posts: porous quads from 0.05 m to the top
        a, b = np.arange(fx.size - 1), np.arange(1, fx.size)
        v = np.concatenate(
            [
                np.stack([fx[a], fy[a], fz[a] + 0.05], 1),
                np.stack([fx[b], fy[b], fz[b] + 0.05], 1),
                np.stack([fx[b], fy[b], fz[b] + lm.fence_height], 1),
                np.stack([fx[a], fy[a], fz[a] + lm.fence_height], 1),
            ]
        )
        m = a.size
        i = np.arange(m)
        faces = np.concatenate(
            [np.stack([i, i + m, i + 2 * m], 1), np.stack([i, i + 2 * m, i + 3 * m], 1)]
        )
        porous.append(Surface.make("fence", Mesh(v, faces), hit_probability=0.3))
    return solid, porous


def build_world(cfg: SimConfig, layout: Layout, campaign: CampaignConfig) -> World:
    """Assemble the surfaces of ``layout`` on the date of ``campaign``.

    Permanent parts use streams of the layout seed; foliage and grass use the
    campaign's streams, so two campaigns share structure but not every leaf.
    """
    seed = cfg.seed
    phen = phenology_for_date(campaign.date, campaign.stage)
    ground = layout.ground
    solid: list[Surface] = [
        Surface.make("ground", height_field(ground.xs, ground.ys, ground.grid_heights()))
    ]
    porous: list[Surface] = []
    blocks = list(layout.blocks().values())
    for block in blocks:
        solid += _posts_and_trunks(block, layout)
        s, p = _wires(block, layout)
        solid += s
        porous += p
    leaves = trellis_canopy(
        layout.trellis,
        ground,
        phen,
        rng_for(seed, "layout", "leaves", "trellis"),
        rng_for(seed, "foliage", campaign.id, "trellis"),
        cfg.foliage_reseed_fraction,
    )
    solid.append(Surface.make("leaf", leaves.mesh, leaves.reflectivity))
    if layout.pergola is not None:
        overhead = pergola_canopy(
            layout.pergola,
            ground,
            phen,
            rng_for(seed, "layout", "leaves", "pergola"),
            rng_for(seed, "foliage", campaign.id, "pergola"),
            cfg.foliage_reseed_fraction,
        )
        solid.append(Surface.make("leaf", overhead.mesh, overhead.reflectivity))
    if phen.bunch_scale > 0:
        centres, sizes = bunch_centres(blocks, ground, rng_for(seed, "layout", "bunches"))
        radii = 0.001 + phen.bunch_scale * sizes[:, None] * np.array([0.045, 0.045, 0.08])
        solid.append(Surface.make("bunch", ellipsoids(centres, radii, subdivisions=0)))
    grass_mesh, grass_prob = grass_surface(
        ground,
        blocks,
        phen,
        rng_for(seed, "layout", "grass"),
        rng_for(seed, "grass", campaign.id),
    )
    porous.append(Surface.make("grass", grass_mesh, hit_probability=grass_prob))
    s, p = _landmarks(layout, rng_for(seed, "layout", "landmark-meshes"))
    solid += s
    porous += p
    solid_t = tuple(s for s in solid if s.mesh.n_faces)
    porous_t = tuple(s for s in porous if s.mesh.n_faces)
    return World(campaign, phen, solid_t, porous_t, leaves)
