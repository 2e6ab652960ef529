"""Season-dependent geometry: canopy leaves, grape bunches, grass and tree crowns.

Canopy leaves are small fixed triangles. Each leaf has *normalised* coordinates
in the canopy envelope (across, height, along the row), so the same leaf moves
with the envelope as it grows. Two pools of leaves make up a campaign's canopy:

- a permanent pool drawn once from the layout seed at the year's maximum density
  and thinned by a per-leaf rank, so a denser date keeps all the leaves of a
  sparser one (continuous growth, and a revisit sees the same structure);
- a campaign pool, a fraction ``reseed_fraction`` of the leaves, drawn from the
  campaign's own seed (new growth, pruning, wind): revisits are similar, never equal.

The along-row density follows the vigour of the vines planted there (missing vines
leave gaps), so rows look alike but differ in detail.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from vinelpr.sim.layout import Ground, Landmarks, RowBlock
from vinelpr.sim.meshing import Mesh, height_field, leaf_triangles
from vinelpr.sim.phenology import Phenology, phenology_for_date

__all__ = [
    "LeafSet",
    "bunch_centres",
    "grass_surface",
    "pergola_canopy",
    "tree_crowns",
    "trellis_canopy",
]

_BIN_M = 0.25
_VINE_SPREAD_M = 0.35  # along-row spread of one vine's shoots (Gaussian sigma)
_CAMPAIGN_VIGOUR = 0.15  # amplitude of the per-campaign vigour modulation


@dataclass(frozen=True)
class LeafSet:
    """Leaf triangles with their per-leaf reflectivity and pool of origin."""

    mesh: Mesh
    reflectivity: np.ndarray  # (F,) 0-1
    permanent: np.ndarray  # (F,) bool: drawn from the layout's permanent pool

    @property
    def count(self) -> int:
        return self.mesh.n_faces


def _envelope_area(p: Phenology) -> float:
    """Cross-section of the trellis canopy envelope (narrower at the bottom)."""
    return 2.0 * p.half_width_m * (p.canopy_top_m - p.canopy_bottom_m) * 0.8


@functools.lru_cache(maxsize=1)
def _max_trellis_leaves_per_m() -> float:
    best = 0.0
    for doy in range(1, 366, 2):
        date = np.datetime64("2025-01-01") + np.timedelta64(doy - 1, "D")
        p = phenology_for_date(str(date))
        best = max(best, p.leaves_per_m3 * _envelope_area(p))
    return best


@functools.lru_cache(maxsize=1)
def _max_pergola_leaves_per_m2() -> float:
    best = 0.0
    for doy in range(1, 366, 2):
        date = np.datetime64("2025-01-01") + np.timedelta64(doy - 1, "D")
        p = phenology_for_date(str(date))
        best = max(best, p.leaves_per_m3 * _pergola_thickness(p))
    return best


def _pergola_thickness(p: Phenology) -> float:
    return 0.5 * (p.canopy_top_m - p.canopy_bottom_m)


def _row_profile(block: RowBlock, row: int, edges: np.ndarray) -> np.ndarray:
    """Vigour-weighted vine density per along-row bin (1 = a full row of average vines)."""
    sel = block.vine_row == row
    y = block.vine_xy[sel, 1]
    vigour = block.vine_vigour[sel]
    centres = 0.5 * (edges[:-1] + edges[1:])
    spacing = np.median(np.diff(np.sort(y))) if y.size > 1 else 1.0
    d = (centres[:, None] - y[None, :]) / _VINE_SPREAD_M
    kernel = np.exp(-0.5 * d * d) / (np.sqrt(2 * np.pi) * _VINE_SPREAD_M)
    return (kernel * vigour[None, :]).sum(1) * spacing


def _campaign_modulation(rng: np.random.Generator, y: np.ndarray) -> np.ndarray:
    freq = rng.uniform(0.03, 0.15, 2)
    phase = rng.uniform(0, 2 * np.pi, 2)
    wave = np.sin(2 * np.pi * freq[None] * y[:, None] + phase[None]).mean(1)
    return 1.0 + _CAMPAIGN_VIGOUR * wave


def _draw_leaves(
    rng: np.random.Generator, edges: np.ndarray, intensity: np.ndarray, spread: str = "centred"
) -> dict[str, np.ndarray]:
    """Poisson leaves per bin with normalised envelope coordinates and fixed attributes.

    ``across`` is in [-1, 1]: peaked at the row line (``centred``) or ``uniform``.
    """
    counts = rng.poisson(np.maximum(intensity, 0.0))
    n = int(counts.sum())
    start = np.repeat(edges[:-1], counts)
    width = np.repeat(np.diff(edges), counts)
    normal = rng.normal(size=(n, 3))
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    if spread == "uniform":
        across = rng.uniform(-1.0, 1.0, n)
    else:
        across = np.clip(rng.normal(0.0, 0.45, n), -1.0, 1.0)
    return {
        "y": start + rng.random(n) * width,
        "across": across,
        "height": rng.random(n) ** 0.8,
        "rank": rng.random(n),
        "normal": normal,
        "spin": rng.uniform(0, 2 * np.pi, n),
        "size": rng.uniform(0.6, 1.4, n),
        "refl": rng.uniform(0.8, 1.2, n),
    }


def _select(leaves: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[keep] for k, v in leaves.items()}


def trellis_canopy(
    block: RowBlock,
    ground: Ground,
    phen: Phenology,
    layout_rng: np.random.Generator,
    campaign_rng: np.random.Generator,
    reseed_fraction: float,
) -> LeafSet:
    """Leaf triangles of every trellis row on the date of ``phen``."""
    cmax = _max_trellis_leaves_per_m()
    count_per_m = phen.leaves_per_m3 * _envelope_area(phen)
    keep_fraction = (1.0 - reseed_fraction) * count_per_m / cmax
    parts: list[dict[str, np.ndarray]] = []
    pool_flags: list[np.ndarray] = []
    for row in range(block.row_x.size):
        a, b = block.row_y0[row], block.row_y1[row]
        edges = np.arange(a - 0.5, b + 0.5 + _BIN_M, _BIN_M)
        profile = _row_profile(block, row, edges)
        centres = 0.5 * (edges[:-1] + edges[1:])
        # the permanent pool is drawn for every row whatever the date (stable streams)
        pool = _draw_leaves(layout_rng, edges, cmax * (1 + _CAMPAIGN_VIGOUR) * _BIN_M * profile)
        modulation = _campaign_modulation(campaign_rng, centres)
        mod_at = np.interp(pool["y"], centres, modulation)
        keep = pool["rank"] < keep_fraction * mod_at / (1 + _CAMPAIGN_VIGOUR)
        kept = _select(pool, keep)
        fresh = _draw_leaves(
            campaign_rng, edges, reseed_fraction * count_per_m * _BIN_M * profile * modulation
        )
        for part, permanent in ((kept, True), (fresh, False)):
            part["x0"] = np.full(part["y"].size, block.row_x[row])
            parts.append(part)
            pool_flags.append(np.full(part["y"].size, permanent))
    leaves = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    h = leaves["height"]
    x = leaves["x0"] + leaves["across"] * phen.half_width_m * (0.6 + 0.4 * h)
    y = leaves["y"]
    z = ground.height(x, y) + phen.canopy_bottom_m + h * (phen.canopy_top_m - phen.canopy_bottom_m)
    mesh = leaf_triangles(
        np.stack([x, y, z], 1), leaves["normal"], leaves["spin"], phen.leaf_area_m2 * leaves["size"]
    )
    refl = np.clip(phen.leaf_reflectivity * leaves["refl"], 0.02, 0.95)
    return LeafSet(mesh, refl, np.concatenate(pool_flags))


def pergola_canopy(
    block: RowBlock,
    ground: Ground,
    phen: Phenology,
    layout_rng: np.random.Generator,
    campaign_rng: np.random.Generator,
    reseed_fraction: float,
) -> LeafSet:
    """The overhead canopy slab of a pergola block, spanning all its rows."""
    cmax = _max_pergola_leaves_per_m2()
    per_m2 = phen.leaves_per_m3 * _pergola_thickness(phen)
    x_lo, x_hi = block.row_x.min() - 0.8, block.row_x.max() + 0.8
    width = x_hi - x_lo
    edges = np.arange(block.row_y0.min(), block.row_y1.max() + _BIN_M, _BIN_M)
    centres = 0.5 * (edges[:-1] + edges[1:])
    profile = np.mean([_row_profile(block, r, edges) for r in range(block.row_x.size)], axis=0)
    pool = _draw_leaves(
        layout_rng, edges, cmax * (1 + _CAMPAIGN_VIGOUR) * width * _BIN_M * profile, "uniform"
    )
    modulation = _campaign_modulation(campaign_rng, centres)
    keep_fraction = (1.0 - reseed_fraction) * per_m2 / cmax
    mod_at = np.interp(pool["y"], centres, modulation)
    kept = _select(pool, pool["rank"] < keep_fraction * mod_at / (1 + _CAMPAIGN_VIGOUR))
    fresh = _draw_leaves(
        campaign_rng,
        edges,
        reseed_fraction * per_m2 * width * _BIN_M * profile * modulation,
        "uniform",
    )
    leaves = {k: np.concatenate([kept[k], fresh[k]]) for k in kept}
    x = x_lo + 0.5 * (leaves["across"] + 1.0) * width
    y = leaves["y"]
    z = (
        ground.height(x, y)
        + block.canopy_height
        - 0.1
        + leaves["height"] * _pergola_thickness(phen)
    )
    mesh = leaf_triangles(
        np.stack([x, y, z], 1), leaves["normal"], leaves["spin"], phen.leaf_area_m2 * leaves["size"]
    )
    refl = np.clip(phen.leaf_reflectivity * leaves["refl"], 0.02, 0.95)
    flags = np.concatenate([np.ones(kept["y"].size, bool), np.zeros(fresh["y"].size, bool)])
    return LeafSet(mesh, refl, flags)


def bunch_centres(
    blocks: list[RowBlock], ground: Ground, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Permanent bunch positions (hanging below the cordon) and their size factors."""
    centres, sizes = [], []
    for block in blocks:
        alive = block.vine_alive
        xy = block.vine_xy[alive]
        counts = rng.poisson(4.0 * np.clip(block.vine_vigour[alive], 0.2, 2.0))
        n = int(counts.sum())
        base = np.repeat(xy, counts, axis=0)
        x = base[:, 0] + rng.normal(0.0, 0.07, n)
        y = base[:, 1] + rng.uniform(-0.45, 0.45, n)
        drop = rng.uniform(0.05, 0.28, n)
        z = ground.height(x, y) + block.trunk_height - drop
        if block.kind == "pergola":
            z = z - 0.05
        centres.append(np.stack([x, y, z], 1))
        sizes.append(rng.uniform(0.7, 1.25, n))
    return np.concatenate(centres), np.concatenate(sizes)


def grass_surface(
    ground: Ground,
    blocks: list[RowBlock],
    phen: Phenology,
    layout_rng: np.random.Generator,
    campaign_rng: np.random.Generator,
) -> tuple[Mesh, np.ndarray]:
    """The grass top as a porous surface over the ground: mesh and per-face hit probability.

    Height and density follow the season, a seeded patch field (permanent) and a
    campaign mowing field; the herbicide strip under each vine row has little grass.
    """
    xs, ys = ground.xs, ground.ys
    X, Y = np.meshgrid(xs, ys, indexing="ij")

    def field(rng: np.random.Generator, lo: float, hi: float, wavelength: float) -> np.ndarray:
        k = 3
        wl = wavelength * rng.uniform(0.6, 1.5, k)
        ang = rng.uniform(0, 2 * np.pi, k)
        ph = rng.uniform(0, 2 * np.pi, k)
        kx, ky = (2 * np.pi / wl) * np.cos(ang), (2 * np.pi / wl) * np.sin(ang)
        w = np.sin(X[..., None] * kx + Y[..., None] * ky + ph).mean(-1)
        return lo + (hi - lo) * (0.5 + 0.5 * w / 0.75).clip(0, 1)

    patch = field(layout_rng, 0.3, 1.3, 18.0)
    mow = field(campaign_rng, 0.45, 1.2, 30.0)
    cover = patch * mow
    for block in blocks:
        for x, a, b in zip(block.row_x, block.row_y0, block.row_y1, strict=True):
            strip = (np.abs(X - x) < 0.35) & (Y > a) & (Y < b)
            cover = np.where(strip, cover * 0.25, cover)
    heights = phen.grass_height_m * cover
    mesh = height_field(xs, ys, ground.grid_heights() + heights)
    face_cover = cover.ravel()[mesh.faces].mean(1)
    face_height = heights.ravel()[mesh.faces].mean(1)
    prob = np.clip(phen.grass_hit_probability * face_cover, 0.0, 0.95)
    keep = (face_height > 0.015) & (prob > 0.02)
    return Mesh(mesh.vertices, mesh.faces[keep]), prob[keep]


def tree_crowns(landmarks: Landmarks, ground: Ground, rng: np.random.Generator) -> Mesh:
    """Leaf clusters filling each tree's crown ellipsoid (permanent)."""
    centres, normals = [], []
    for (x, y), trunk, radii in zip(
        landmarks.tree_xy, landmarks.tree_trunk_height, landmarks.tree_crown_radii, strict=True
    ):
        volume = 4.0 / 3.0 * np.pi * float(np.prod(radii))
        n = int(rng.poisson(volume * 30.0))
        direction = rng.normal(size=(n, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        r = rng.random(n) ** (1.0 / 3.0)
        z0 = float(ground.height(np.array(x), np.array(y))) + trunk + radii[2] * 0.8
        centres.append(np.array([x, y, z0]) + direction * r[:, None] * radii)
        normals.append(rng.normal(size=(n, 3)))
    if not centres:
        return Mesh.empty()
    c = np.concatenate(centres)
    return leaf_triangles(c, np.concatenate(normals), rng.uniform(0, 2 * np.pi, c.shape[0]), 0.04)
