"""Scan Context: a handcrafted, rotation-aware place descriptor (no training).

Implemented from the description in Kim & Kim, "Scan Context: Egocentric Spatial
Descriptor for Place Recognition within 3D Point Cloud Map" (IROS 2018):

- the cloud (metric, sensor at the origin) is downsampled on a voxel grid, then split into
  ``num_rings`` x ``num_sectors`` polar bins up to ``max_range``; a bin holds the highest
  point's ``z + sensor_height`` (0 when empty);
- the *ring key* (fraction of occupied bins per ring; optionally the ring's mean) is
  invariant to yaw and is searched with a KD-tree to shortlist candidates;
- the distance of two descriptors is ``1 - max_s mean_j cos(a[:, j], b[:, j - s])`` over the
  column pairs where both columns are non-empty, searched over every column shift ``s``
  (``search="full"``) or only around the shift that aligns the *sector keys* (column
  means; ``search="fast"``).

Shift convention: ``shift`` is the ``s`` with ``np.roll(b, s, axis=1) ~ a``. When cloud
``a`` is cloud ``b`` rotated by ``theta`` about z, ``shift ~ theta / (360 / num_sectors)``
degrees (``yaw = shift * 360 / num_sectors``, wrapped to (-180, 180]).

Everything is vectorised over bins, shifts and candidate pairs.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, ValidationError

from vinelpr.config import PreprocessConfig, StrictModel, format_validation_error
from vinelpr.errors import ConfigError, VinelprError
from vinelpr.models.describe import QueryResult
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.preprocess.voxel import voxel_downsample

__all__ = [
    "ScanContext",
    "ScanContextConfig",
    "ScanContextDatabase",
    "ScanContextMatch",
]

SearchMode = Literal["full", "fast"]
#: Queries compared per step in :meth:`ScanContextDatabase.query`.
_QUERY_CHUNK = 32


class ScanContextConfig(StrictModel):
    """Parameters of Scan Context (the paper's values by default)."""

    num_rings: int = Field(20, ge=1)
    num_sectors: int = Field(60, ge=2)
    max_range: float = Field(80.0, gt=0.0, description="metres; farther points are ignored")
    downsample: float = Field(0.5, ge=0.0, description="voxel size in metres; 0 = none")
    sensor_height: float = Field(2.0, description="added to z before taking the bin maximum")
    num_candidates: int = Field(10, ge=1, description="ring-key KD-tree candidates per query")
    search: SearchMode = "fast"
    ring_key: Literal["occupancy", "mean"] = Field(
        "occupancy", description="ring key: fraction of occupied bins (paper) or mean bin value"
    )
    fast_window: int = Field(3, ge=0, description="shifts searched each side of the alignment")


@dataclass(frozen=True)
class ScanContextMatch:
    """Result of aligning two descriptors: distance in [0, 2], best column shift, yaw (deg)."""

    distance: float
    shift: int
    yaw_deg: float


def _check_descriptors(desc: np.ndarray, rings: int, sectors: int, name: str) -> np.ndarray:
    """(..., rings, sectors) float64 view of ``desc``, or a clear error."""
    array = np.asarray(desc, dtype=np.float64)
    if array.ndim < 2 or array.shape[-2:] != (rings, sectors):
        raise VinelprError(
            f"{name} must have shape (..., {rings}, {sectors}), got {np.shape(desc)}"
        )
    return array


class ScanContext:
    """Scan Context descriptor, distance and retrieval database.

    ``describe(points)`` turns a metric cloud (N, >=3) into a (num_rings, num_sectors)
    float32 matrix; ``distance(a, b)`` is the rotation-searched distance;
    :meth:`align` also returns the shift. Through :meth:`describe_clouds` and
    :meth:`build_database` it serves retrieval like a learned descriptor model (see
    :mod:`vinelpr.models.describe`).
    """

    name = "scancontext"

    def __init__(self, config: ScanContextConfig | None = None, **overrides: object) -> None:
        if config is None:
            try:
                config = ScanContextConfig(**overrides)  # type: ignore[arg-type]
            except ValidationError as exc:
                raise ConfigError(f"scancontext: {format_validation_error(exc)}") from None
        elif overrides:
            raise ConfigError("pass either a ScanContextConfig or keyword overrides, not both")
        self.config = config

    # -- description -------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(num_rings, num_sectors)."""
        return (self.config.num_rings, self.config.num_sectors)

    def input_config(self) -> ModelInputConfig:
        """The preprocessing that matches :meth:`describe` (range and downsampling), for
        pipelines that preprocess and cache clouds before describing them."""
        cfg = self.config
        return ModelInputConfig(
            kind="scancontext",
            cloud=PreprocessConfig(max_range=cfg.max_range),
            downsample=cfg.downsample if cfg.downsample > 0 else 1e-3,  # 0: a 1 mm grid
        )

    def describe(self, points: np.ndarray) -> np.ndarray:
        """The (num_rings, num_sectors) float32 Scan Context of one metric cloud.

        Non-finite rows are dropped; the cloud is downsampled on a ``downsample`` grid
        (centroids) unless it is 0. An empty cloud gives an all-zero descriptor.
        """
        array = np.asarray(points)
        if array.ndim != 2 or array.shape[1] < 3:
            raise VinelprError(f"points must be an (N, >=3) array, got shape {array.shape}")
        cfg = self.config
        xyz = array[:, :3].astype(np.float64)
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        rng = np.hypot(xyz[:, 0], xyz[:, 1])
        xyz = xyz[rng < cfg.max_range]
        if cfg.downsample > 0 and len(xyz):
            xyz = voxel_downsample(xyz, cfg.downsample).astype(np.float64)
        rings, sectors = self.shape
        desc = np.full(rings * sectors, -np.inf)
        if len(xyz):
            rng = np.hypot(xyz[:, 0], xyz[:, 1])
            inside = rng < cfg.max_range
            xyz, rng = xyz[inside], rng[inside]
            ring = np.minimum((rng / cfg.max_range * rings).astype(np.int64), rings - 1)
            azimuth = np.arctan2(xyz[:, 1], xyz[:, 0]) + np.pi  # [0, 2 pi]
            sector = (azimuth / (2.0 * np.pi) * sectors).astype(np.int64) % sectors
            np.maximum.at(desc, ring * sectors + sector, xyz[:, 2] + cfg.sensor_height)
        desc[np.isneginf(desc)] = 0.0
        return desc.reshape(rings, sectors).astype(np.float32)

    def describe_clouds(self, clouds: Iterable[np.ndarray]) -> np.ndarray:
        """Descriptors (N, num_rings, num_sectors) of several clouds."""
        descs = [self.describe(cloud) for cloud in clouds]
        if not descs:
            return np.zeros((0, *self.shape), dtype=np.float32)
        return np.stack(descs)

    # -- keys --------------------------------------------------------------------------

    def ring_key(self, desc: np.ndarray) -> np.ndarray:
        """Yaw-invariant ring key (..., num_rings): the fraction of occupied bins per ring
        (``ring_key="occupancy"``, the paper's) or the ring's mean bin value."""
        d = _check_descriptors(desc, *self.shape, "desc")
        if self.config.ring_key == "mean":
            return d.mean(axis=-1)
        return (d != 0).mean(axis=-1)

    def sector_key(self, desc: np.ndarray) -> np.ndarray:
        """Sector key: mean of each column, (..., num_sectors); it shifts with yaw."""
        d = _check_descriptors(desc, *self.shape, "desc")
        return d.mean(axis=-2)

    # -- distances ---------------------------------------------------------------------

    def shift_distances(
        self, a: np.ndarray, b: np.ndarray, shifts: np.ndarray | None = None
    ) -> np.ndarray:
        """Distance at column shifts: entry ``[..., w]`` compares ``a`` with
        ``np.roll(b, shifts[..., w], axis=-1)``. ``shifts`` defaults to every shift
        ``0 .. num_sectors - 1``; leading dimensions broadcast (e.g. (P, R, S) pairs)."""
        rings, sectors = self.shape
        a = _check_descriptors(a, rings, sectors, "a")
        b = _check_descriptors(b, rings, sectors, "b")
        if shifts is None:
            shifts = np.arange(sectors)
        shifts = np.asarray(shifts, dtype=np.int64)
        na = np.linalg.norm(a, axis=-2)  # (..., S) column norms
        nb = np.linalg.norm(b, axis=-2)
        au = np.divide(a, na[..., None, :], out=np.zeros_like(a), where=na[..., None, :] > 0)
        bu = np.divide(b, nb[..., None, :], out=np.zeros_like(b), where=nb[..., None, :] > 0)
        lead = np.broadcast_shapes(au.shape[:-2], bu.shape[:-2], shifts.shape[:-1])
        width = shifts.shape[-1]
        # start[..., w]: where np.roll(b, s)'s column 0 lies in [b | b] (column j - s of b)
        start = np.broadcast_to((-shifts) % sectors, (*lead, width)).reshape(-1, width)
        flat = np.broadcast_to(bu, (*lead, rings, sectors)).reshape(-1, rings, sectors)
        windows = np.lib.stride_tricks.sliding_window_view(
            np.concatenate([flat, flat], axis=-1), sectors, axis=-1
        )  # (L, R, S + 1, S) views: windows[l, r, t, j] = b[l, r, (t + j) % S]
        rows = np.arange(len(flat))[:, None]
        gathered = windows[rows, :, start].reshape(*lead, width, rings, sectors)
        occupied = np.broadcast_to(nb > 0, (*lead, sectors)).reshape(-1, sectors)
        occupied = np.lib.stride_tricks.sliding_window_view(
            np.concatenate([occupied, occupied], axis=-1), sectors, axis=-1
        )[rows, start].reshape(*lead, width, sectors)
        sim = np.einsum("...rj,...wrj->...wj", au, gathered)
        valid = (na > 0)[..., None, :] & occupied
        count = valid.sum(axis=-1)
        mean = np.where(count > 0, (sim * valid).sum(axis=-1) / np.maximum(count, 1), 0.0)
        return 1.0 - mean

    def _best(
        self, a: np.ndarray, b: np.ndarray, search: SearchMode
    ) -> tuple[np.ndarray, np.ndarray]:
        """(distance, shift) arrays over the leading dimensions."""
        if search not in ("full", "fast"):
            raise ConfigError(f"search must be 'full' or 'fast', got {search!r}")
        sectors = self.config.num_sectors
        if search == "full":
            shifts = np.arange(sectors)
        else:
            # align the sector keys (|S| x |S| on 1-D keys), then refine +-fast_window
            ka, kb = self.sector_key(a), self.sector_key(b)
            cols = np.arange(sectors)
            rolled = (cols[None, :] - cols[:, None]) % sectors  # [s, j] -> j - s
            key_err = np.linalg.norm(ka[..., None, :] - kb[..., rolled], axis=-1)
            centre = key_err.argmin(axis=-1)
            window = np.arange(-self.config.fast_window, self.config.fast_window + 1)
            shifts = (centre[..., None] + window) % sectors
        dists = self.shift_distances(a, b, shifts)
        pick = dists.argmin(axis=-1)[..., None]
        best = np.take_along_axis(dists, pick, axis=-1)[..., 0]
        shift = np.take_along_axis(np.broadcast_to(shifts, dists.shape), pick, axis=-1)[..., 0]
        return best, shift

    def align(
        self, a: np.ndarray, b: np.ndarray, search: SearchMode | None = None
    ) -> ScanContextMatch:
        """Distance, best shift and yaw of descriptor ``a`` relative to ``b``."""
        dist, shift = self._best(a, b, search or self.config.search)
        if np.ndim(dist) != 0:
            raise VinelprError("align compares two single descriptors; use pair_distances")
        s = int(shift)
        signed = s - self.config.num_sectors if s > self.config.num_sectors // 2 else s
        return ScanContextMatch(float(dist), s, signed * 360.0 / self.config.num_sectors)

    def distance(self, a: np.ndarray, b: np.ndarray, search: SearchMode | None = None) -> float:
        """Scan Context distance of two descriptors (0 = identical up to yaw)."""
        return self.align(a, b, search).distance

    def pair_distances(
        self, a: np.ndarray, b: np.ndarray, search: SearchMode | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances and shifts of many pairs (shapes broadcast, e.g. (P, R, S) each)."""
        return self._best(a, b, search or self.config.search)

    # -- retrieval ---------------------------------------------------------------------

    def build_database(self, descriptors: np.ndarray) -> ScanContextDatabase:
        """A ring-key KD-tree over database descriptors (N, num_rings, num_sectors)."""
        return ScanContextDatabase(self, descriptors)


class ScanContextDatabase:
    """Two-stage Scan Context retrieval: ring-key KD-tree shortlist, then column-shift
    distance over the ``num_candidates`` shortlisted scans."""

    def __init__(self, scan_context: ScanContext, descriptors: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.scan_context = scan_context
        descs = _check_descriptors(descriptors, *scan_context.shape, "database descriptors")
        if descs.ndim != 3:
            raise VinelprError(f"database descriptors must be (N, R, S), got {descs.shape}")
        self.descriptors = descs.astype(np.float32)
        self._tree = cKDTree(scan_context.ring_key(descs)) if len(descs) else None

    def __len__(self) -> int:
        return int(self.descriptors.shape[0])

    def query(
        self, descriptors: np.ndarray, k: int = 1, search: SearchMode | None = None
    ) -> QueryResult:
        """Best ``k`` database scans per query, by Scan Context distance (ascending).

        ``k`` is at most ``num_candidates``; rows with fewer candidates than ``k`` (tiny
        databases) are padded with index -1 and distance inf.
        """
        sc = self.scan_context
        q = _check_descriptors(descriptors, *sc.shape, "query descriptors")
        if q.ndim == 2:
            q = q[None]
        n_cand = sc.config.num_candidates
        if not 1 <= k <= n_cand:
            raise VinelprError(f"k must be in 1..num_candidates={n_cand}, got {k}")
        nq = q.shape[0]
        indices = np.full((nq, k), -1, dtype=np.int64)
        distances = np.full((nq, k), np.inf)
        if self._tree is None or nq == 0:
            return QueryResult(indices, distances)
        m = min(n_cand, len(self))
        _, cand = self._tree.query(sc.ring_key(q), k=m)
        cand = np.asarray(cand, dtype=np.int64).reshape(nq, m)
        dist = np.empty((nq, m))
        for lo in range(0, nq, _QUERY_CHUNK):  # bounds the (chunk, m, W, R, S) temporaries
            hi = min(nq, lo + _QUERY_CHUNK)
            dist[lo:hi] = sc.pair_distances(q[lo:hi, None], self.descriptors[cand[lo:hi]], search)[
                0
            ]
        order = np.argsort(dist, axis=1, kind="stable")[:, :k]
        kk = order.shape[1]
        indices[:, :kk] = np.take_along_axis(cand, order, axis=1)
        distances[:, :kk] = np.take_along_axis(dist, order, axis=1)
        return QueryResult(indices, distances)
