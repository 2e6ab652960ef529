"""The permanent structure of the site: ground, rows, posts, trunks, wires and landmarks.

Everything here is drawn once from the layout seed and is identical for every
campaign. Foliage, grass and fruit, which change with the date, live in
:mod:`vinelpr.sim.foliage`. Coordinates are in the site frame (see
:mod:`vinelpr.sim.config`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vinelpr.sim.config import BlockConfig, GroundConfig, PergolaConfig, SimConfig
from vinelpr.sim.seeding import rng_for

__all__ = ["Ground", "Landmarks", "Layout", "RowBlock", "build_layout"]


@dataclass(frozen=True)
class Ground:
    """Height field z = h(x, y): plane + seeded undulations + gridded roughness."""

    slope_along: float
    slope_across: float
    wave_amplitude: np.ndarray  # (K,)
    wave_vector: np.ndarray  # (K, 2) rad/m
    wave_phase: np.ndarray  # (K,)
    x0: float
    y0: float
    cell: float
    roughness: np.ndarray  # (nx, ny) heights on the grid x0 + i*cell, y0 + j*cell

    @property
    def xs(self) -> np.ndarray:
        return self.x0 + self.cell * np.arange(self.roughness.shape[0])

    @property
    def ys(self) -> np.ndarray:
        return self.y0 + self.cell * np.arange(self.roughness.shape[1])

    def smooth_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height without the roughness term (plane + undulations)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = self.slope_along * y + self.slope_across * x
        phase = x[..., None] * self.wave_vector[:, 0] + y[..., None] * self.wave_vector[:, 1]
        return z + (self.wave_amplitude * np.sin(phase + self.wave_phase)).sum(-1)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height at (x, y); the roughness grid is interpolated bilinearly."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        nx, ny = self.roughness.shape
        u = np.clip((x - self.x0) / self.cell, 0.0, nx - 1.000001)
        v = np.clip((y - self.y0) / self.cell, 0.0, ny - 1.000001)
        i, j = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        fu, fv = u - i, v - j
        r = self.roughness
        rough = (
            r[i, j] * (1 - fu) * (1 - fv)
            + r[i + 1, j] * fu * (1 - fv)
            + r[i, j + 1] * (1 - fu) * fv
            + r[i + 1, j + 1] * fu * fv
        )
        return self.smooth_height(x, y) + rough

    def grid_heights(self) -> np.ndarray:
        """Heights at the grid nodes (the ground mesh vertices)."""
        X, Y = np.meshgrid(self.xs, self.ys, indexing="ij")
        return self.smooth_height(X, Y) + self.roughness


@dataclass(frozen=True)
class RowBlock:
    """A block of vine rows with their posts, trunks and wires (site frame)."""

    kind: str  # "trellis" or "pergola"
    row_x: np.ndarray  # (R,)
    row_y0: np.ndarray  # (R,)
    row_y1: np.ndarray  # (R,)
    post_xy: np.ndarray  # (P, 2)
    post_row: np.ndarray  # (P,) row index
    post_height: np.ndarray  # (P,)
    post_radius: np.ndarray  # (P,)
    post_lean: np.ndarray  # (P, 2) top offset
    post_is_end: np.ndarray  # (P,) bool
    vine_xy: np.ndarray  # (V, 2) every planting position, missing vines included
    vine_row: np.ndarray  # (V,)
    vine_alive: np.ndarray  # (V,) bool
    vine_vigour: np.ndarray  # (V,) relative canopy vigour of the vine (0 when missing)
    trunk_radius: np.ndarray  # (V,)
    trunk_lean: np.ndarray  # (V, 2)
    trunk_height: float
    wire_heights: tuple[float, ...]
    wire_radius: float
    canopy_height: float = 0.0  # pergola only: height of the overhead canopy

    @property
    def corridor_x(self) -> np.ndarray:
        """Centre lines between neighbouring rows (where the robot drives)."""
        return 0.5 * (self.row_x[:-1] + self.row_x[1:])

    @property
    def corridor_y(self) -> tuple[np.ndarray, np.ndarray]:
        """Start and end of each corridor (the outer of the two rows' ends)."""
        return (
            np.minimum(self.row_y0[:-1], self.row_y0[1:]),
            np.maximum(self.row_y1[:-1], self.row_y1[1:]),
        )

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (
            float(self.row_x.min()),
            float(self.row_x.max()),
            float(self.row_y0.min()),
            float(self.row_y1.max()),
        )


@dataclass(frozen=True)
class Landmarks:
    """Buildings, shed, trees, vehicle and fence around the block (site frame)."""

    box_centre: np.ndarray  # (B, 3) bottom centre
    box_size: np.ndarray  # (B, 3)
    box_yaw: np.ndarray  # (B,)
    box_roof: np.ndarray  # (B,) ridge height above the walls (0: flat)
    box_kind: tuple[str, ...]  # "building", "shed", "vehicle"
    tree_xy: np.ndarray  # (T, 2)
    tree_trunk_height: np.ndarray  # (T,)
    tree_trunk_radius: np.ndarray  # (T,)
    tree_crown_radii: np.ndarray  # (T, 3)
    fence_xy: np.ndarray  # (F, 2) fence posts in order
    fence_height: float = 1.6


@dataclass(frozen=True)
class Layout:
    """The permanent site: ground, trellis block, optional pergola block, landmarks."""

    ground: Ground
    trellis: RowBlock
    pergola: RowBlock | None
    landmarks: Landmarks
    bounds: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax of the ground mesh
    info: dict[str, float] = field(default_factory=dict)

    def blocks(self) -> dict[str, RowBlock]:
        """Row blocks by TEMPO-VINE site name (``vineyard``, ``pergola``)."""
        out = {"vineyard": self.trellis}
        if self.pergola is not None:
            out["pergola"] = self.pergola
        return out


def _row_positions(block: BlockConfig, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    spacing = rng.uniform(*block.row_spacing_m, block.n_rows - 1)
    row_x = np.concatenate([[0.0], np.cumsum(spacing)])
    y0 = rng.uniform(0.0, 1.2, block.n_rows)
    y1 = y0 + rng.uniform(*block.row_length_m, block.n_rows)
    return row_x, y0, y1


def _vine_vigour(y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Smooth along-row vigour field times a per-vine factor (lognormal)."""
    freq = rng.uniform(0.015, 0.08, 3)
    phase = rng.uniform(0.0, 2 * np.pi, 3)
    smooth = 1.0 + 0.3 * np.sin(2 * np.pi * freq[None] * y[:, None] + phase[None]).mean(1)
    return smooth * rng.lognormal(0.0, 0.25, y.size)


def _trellis_block(cfg: SimConfig, seed: int) -> RowBlock:
    block = cfg.block
    row_x, y0, y1 = _row_positions(block, rng_for(seed, "layout", "rows"))
    post_rng = rng_for(seed, "layout", "posts")
    vine_rng = rng_for(seed, "layout", "vines")
    post_xy, post_row, post_end = [], [], []
    vine_xy, vine_row = [], []
    for r, (x, a, b) in enumerate(zip(row_x, y0, y1, strict=True)):
        n_gaps = max(1, round((b - a) / np.mean(block.post_spacing_m)))
        gaps = post_rng.uniform(*block.post_spacing_m, n_gaps)
        ys = a + np.concatenate([[0.0], np.cumsum(gaps * ((b - a) / gaps.sum()))])
        ys[-1] = b
        post_xy.append(np.stack([x + post_rng.normal(0, 0.015, ys.size), ys], 1))
        post_row.append(np.full(ys.size, r))
        end = np.zeros(ys.size, dtype=bool)
        end[[0, -1]] = True
        post_end.append(end)
        n_vines = max(1, int(np.floor((b - a - 0.3) / block.vine_spacing_m)))
        vy = a + 0.5 * block.vine_spacing_m + block.vine_spacing_m * np.arange(n_vines)
        vy = vy + vine_rng.normal(0, 0.06, n_vines)
        vine_xy.append(np.stack([x + vine_rng.normal(0, 0.025, n_vines), vy], 1))
        vine_row.append(np.full(n_vines, r))
    post_xy_a = np.concatenate(post_xy)
    post_end_a = np.concatenate(post_end)
    n_posts = post_xy_a.shape[0]
    height = np.where(post_end_a, block.end_post_height_m, block.post_height_m)
    height = height + post_rng.normal(0, 0.03, n_posts)
    radius = np.where(post_end_a, 0.065, 0.04) * post_rng.uniform(0.9, 1.1, n_posts)
    lean = post_rng.normal(0, 0.01, (n_posts, 2))
    # end posts lean outwards along the row, some of them visibly
    leaning = post_end_a & (post_rng.random(n_posts) < block.end_post_lean_probability)
    tilt = np.tan(np.deg2rad(post_rng.uniform(5.0, 15.0, n_posts))) * height
    row_of = np.concatenate(post_row)
    outward = np.where(post_xy_a[:, 1] <= y0[row_of] + 1e-9, -1.0, 1.0)
    lean[:, 1] += np.where(leaning, outward * tilt, 0.0)

    vine_xy_a = np.concatenate(vine_xy)
    n_vines = vine_xy_a.shape[0]
    # missing vines come in short runs: seed a few gaps, grow some of them by one
    missing = vine_rng.random(n_vines) < block.missing_vine_fraction * 0.7
    grow = np.roll(missing, 1) & (vine_rng.random(n_vines) < 0.45)
    alive = ~(missing | grow)
    vigour = np.where(alive, _vine_vigour(vine_xy_a[:, 1], vine_rng), 0.0)
    return RowBlock(
        kind="trellis",
        row_x=row_x,
        row_y0=y0,
        row_y1=y1,
        post_xy=post_xy_a,
        post_row=row_of,
        post_height=height,
        post_radius=radius,
        post_lean=lean,
        post_is_end=post_end_a,
        vine_xy=vine_xy_a,
        vine_row=np.concatenate(vine_row),
        vine_alive=alive,
        vine_vigour=vigour,
        trunk_radius=vine_rng.uniform(0.025, 0.045, n_vines),
        trunk_lean=vine_rng.normal(0, 0.03, (n_vines, 2)),
        trunk_height=block.cordon_height_m,
        wire_heights=block.wire_heights_m,
        wire_radius=block.wire_radius_m,
    )


def _pergola_block(p: PergolaConfig, x_start: float, seed: int) -> RowBlock:
    rng = rng_for(seed, "layout", "pergola")
    n = p.n_rows
    row_x = x_start + p.row_spacing_m * np.arange(n) + rng.normal(0, 0.05, n)
    y0 = rng.uniform(0.0, 0.5, n)
    y1 = y0 + p.row_length_m + rng.normal(0, 0.5, n)
    post_xy, post_row, vine_xy, vine_row = [], [], [], []
    for r in range(n):
        ys = np.arange(y0[r], y1[r] + 1e-6, p.post_spacing_m)
        if y1[r] - ys[-1] > 0.5:
            ys = np.append(ys, y1[r])
        post_xy.append(np.stack([np.full(ys.size, row_x[r]), ys], 1))
        post_row.append(np.full(ys.size, r))
        vy = np.arange(y0[r] + 0.75, y1[r] - 0.3, 1.5)
        vine_xy.append(np.stack([row_x[r] + rng.normal(0, 0.03, vy.size), vy], 1))
        vine_row.append(np.full(vy.size, r))
    post_xy_a = np.concatenate(post_xy)
    row_of = np.concatenate(post_row)
    n_posts = post_xy_a.shape[0]
    is_end = np.zeros(n_posts, dtype=bool)
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], row_of])))
    is_end[starts] = True
    is_end[np.append(starts[1:] - 1, n_posts - 1)] = True
    vine_xy_a = np.concatenate(vine_xy)
    n_vines = vine_xy_a.shape[0]
    alive = rng.random(n_vines) > 0.05
    return RowBlock(
        kind="pergola",
        row_x=row_x,
        row_y0=y0,
        row_y1=y1,
        post_xy=post_xy_a,
        post_row=row_of,
        post_height=np.full(n_posts, p.canopy_height_m + 0.25),
        post_radius=np.where(is_end, 0.08, 0.06),
        post_lean=rng.normal(0, 0.01, (n_posts, 2)),
        post_is_end=is_end,
        vine_xy=vine_xy_a,
        vine_row=np.concatenate(vine_row),
        vine_alive=alive,
        vine_vigour=np.where(alive, _vine_vigour(vine_xy_a[:, 1], rng), 0.0),
        trunk_radius=rng.uniform(0.03, 0.05, n_vines),
        trunk_lean=rng.normal(0, 0.04, (n_vines, 2)),
        trunk_height=p.canopy_height_m,
        wire_heights=(p.canopy_height_m,),
        wire_radius=0.0015,
        canopy_height=p.canopy_height_m,
    )


#: Clearance between a landmark and the headland's or side margin's outer edge (m).
_LANDMARK_CLEARANCE_M = 4.0


def _landmarks(cfg: SimConfig, extent: tuple[float, float, float, float], seed: int) -> Landmarks:
    """Landmarks where a farm has them: beyond the headlands.

    Nothing stands within ``headland_m`` (plus a clearance) of the block on any side:
    from inside a corridor a landmark shows through gaps in the canopy, above it when
    it is taller than the vines, or far down the corridor's axis; never beside every
    scan.
    """
    rng = rng_for(seed, "layout", "landmarks")
    xmin, xmax, ymin, ymax = extent
    h = cfg.headland_m
    side = max(cfg.headland_m, cfg.side_margin_m)  # beyond the headland's width on the sides too
    gap = _LANDMARK_CLEARANCE_M
    lm = cfg.landmarks
    width = xmax - xmin
    centres, sizes, yaws, roofs, kinds = [], [], [], [], []
    # (x, y, size, roof); a box's half-extent is added to the clearance
    building_slots = [
        (xmin - side - gap - 6.0, ymin + 0.45 * (ymax - ymin), (12.0, 9.0, 6.0), 2.5),
        (xmin + 0.6 * width, ymax + h + gap + 5.0, (18.0, 10.0, 5.0), 0.0),
        (xmax + side + gap + 7.0, ymin + 0.7 * (ymax - ymin), (10.0, 14.0, 4.5), 2.0),
    ]
    for k in range(min(lm.buildings, len(building_slots))):
        x, y, size, roof = building_slots[k]
        centres.append((x + rng.normal(0, 1.0), y + rng.normal(0, 1.0), 0.0))
        sizes.append(np.asarray(size) * rng.uniform(0.9, 1.1, 3))
        yaws.append(rng.normal(0, 0.15))
        roofs.append(roof)
        kinds.append("building")
    if lm.shed:
        centres.append((xmin + 0.25 * width + rng.normal(0, 1.0), ymin - h - gap - 3.0, 0.0))
        sizes.append(np.array([6.0, 4.0, 2.8]) * rng.uniform(0.9, 1.1, 3))
        yaws.append(rng.normal(0, 0.1))
        roofs.append(0.8)
        kinds.append("shed")
    if lm.vehicle:
        centres.append((xmin + 0.25 * width + 7.0, ymin - h - gap - 2.0, 0.0))
        sizes.append(np.array([4.6, 1.9, 1.9]))
        yaws.append(rng.uniform(-0.5, 0.5))
        roofs.append(0.0)
        kinds.append("vehicle")
    # trees: the ring outside the headlands and side margins, away from the boxes
    x_lo, x_hi = xmin - side - gap, xmax + side + gap
    y_lo, y_hi = ymin - h - gap, ymax + h + gap
    trees: list[tuple[float, float]] = []
    for _ in range(400):
        if len(trees) >= lm.trees:
            break
        side_pick = rng.integers(4)
        if side_pick == 0:
            x, y = rng.uniform(x_lo - 22.0, x_lo), rng.uniform(y_lo, y_hi)
        elif side_pick == 1:
            x, y = rng.uniform(x_hi, x_hi + 22.0), rng.uniform(y_lo, y_hi)
        elif side_pick == 2:
            x, y = rng.uniform(x_lo, x_hi), rng.uniform(y_lo - 18.0, y_lo)
        else:
            x, y = rng.uniform(x_lo, x_hi), rng.uniform(y_hi, y_hi + 18.0)
        clear_boxes = all(
            np.hypot(x - c[0], y - c[1]) > 0.6 * np.hypot(s[0], s[1]) + 4.0
            for c, s in zip(centres, sizes, strict=True)
        )
        clear_trees = all(np.hypot(x - tx, y - ty) > 8.0 for tx, ty in trees)
        if clear_boxes and clear_trees:
            trees.append((x, y))
    n_trees = len(trees)
    crown = rng.uniform(2.0, 3.5, n_trees)
    fence_xy = np.zeros((0, 2))
    if lm.fence:
        y_f = ymin - h - 1.0
        xs = np.arange(xmin - cfg.side_margin_m, xmax + cfg.side_margin_m + 1e-6, 2.5)
        fence_xy = np.stack([xs, y_f + rng.normal(0, 0.05, xs.size)], 1)
    return Landmarks(
        box_centre=np.asarray(centres, dtype=np.float64).reshape(-1, 3),
        box_size=np.asarray(sizes, dtype=np.float64).reshape(-1, 3),
        box_yaw=np.asarray(yaws, dtype=np.float64),
        box_roof=np.asarray(roofs, dtype=np.float64),
        box_kind=tuple(kinds),
        tree_xy=np.asarray(trees, dtype=np.float64).reshape(-1, 2),
        tree_trunk_height=rng.uniform(1.8, 3.0, n_trees),
        tree_trunk_radius=rng.uniform(0.15, 0.3, n_trees),
        tree_crown_radii=np.stack([crown, crown * rng.uniform(0.8, 1.2, n_trees), crown * 0.8], 1)
        if n_trees
        else np.zeros((0, 3)),
        fence_xy=fence_xy,
    )


def _ground(cfg: GroundConfig, bounds: tuple[float, float, float, float], seed: int) -> Ground:
    rng = rng_for(seed, "layout", "ground")
    k = 4
    wavelength = cfg.undulation_wavelength_m * rng.uniform(0.6, 1.6, k)
    direction = rng.uniform(0, 2 * np.pi, k)
    vector = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(direction), np.sin(direction)], 1)
    amplitude = cfg.undulation_m * rng.uniform(0.5, 1.0, k) / np.sqrt(k)
    xmin, xmax, ymin, ymax = bounds
    nx = int(np.ceil((xmax - xmin) / cfg.cell_m)) + 1
    ny = int(np.ceil((ymax - ymin) / cfg.cell_m)) + 1
    return Ground(
        slope_along=cfg.slope_along,
        slope_across=cfg.slope_across,
        wave_amplitude=amplitude,
        wave_vector=vector,
        wave_phase=rng.uniform(0, 2 * np.pi, k),
        x0=xmin,
        y0=ymin,
        cell=cfg.cell_m,
        roughness=rng.normal(0.0, cfg.roughness_m, (nx, ny)),
    )


def build_layout(cfg: SimConfig) -> Layout:
    """Draw the permanent structure of the site from ``cfg.seed``."""
    seed = cfg.seed
    trellis = _trellis_block(cfg, seed)
    pergola = None
    xmin, xmax, ymin, ymax = trellis.bounds
    if cfg.pergola is not None:
        pergola = _pergola_block(cfg.pergola, xmax + cfg.pergola.gap_m, seed)
        _, pxmax, pymin, pymax = pergola.bounds
        xmax, ymin, ymax = max(xmax, pxmax), min(ymin, pymin), max(ymax, pymax)
    extent = (xmin, xmax, ymin, ymax)
    landmarks = _landmarks(cfg, extent, seed)
    m = cfg.ground.margin_m
    ring = _LANDMARK_CLEARANCE_M + 22.0  # the landmark ring beyond the headlands
    side = max(cfg.headland_m, cfg.side_margin_m)
    bounds = (
        xmin - side - ring - m,
        xmax + side + ring + m,
        ymin - cfg.headland_m - ring - m,
        ymax + cfg.headland_m + ring + m,
    )
    ground = _ground(cfg.ground, bounds, seed)
    return Layout(
        ground=ground,
        trellis=trellis,
        pergola=pergola,
        landmarks=landmarks,
        bounds=bounds,
        info={"block_xmin": xmin, "block_xmax": xmax, "block_ymin": ymin, "block_ymax": ymax},
    )
