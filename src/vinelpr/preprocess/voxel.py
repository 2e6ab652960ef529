"""Voxel grids: integer voxel keys and centroid downsampling, vectorised with numpy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vinelpr.errors import VinelprError

__all__ = ["VoxelGroups", "group_by_voxel", "voxel_downsample", "voxel_indices"]


#: Largest |voxel index| accepted: far inside int64, so the float -> int cast is exact.
_MAX_INDEX = 2.0**52


def _check_voxel_size(voxel_size: float) -> None:
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise VinelprError(f"voxel_size must be a positive finite number, got {voxel_size}")


def _grid(columns: np.ndarray) -> np.ndarray:
    """``floor`` of scaled coordinates as int64, refusing what int64 cannot hold.

    The check runs on the floats, before the cast: a NaN, an infinity or an index
    beyond 2**52 (a voxel size of 1e-300, or a coordinate of 1e300) would otherwise
    become an arbitrary integer and silently merge or scatter the points.
    """
    # min / max propagate NaN, and a NaN comparison is False: one test covers all cases.
    if columns.size and not (-_MAX_INDEX <= columns.min() and columns.max() <= _MAX_INDEX):
        raise VinelprError(
            "voxel indices overflow (non-finite coordinates, or a voxel size far too small "
            "for the cloud's extent); check units and voxel_size"
        )
    return columns.astype(np.int64)


def voxel_indices(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """Integer voxel index ``floor(p / voxel_size)`` of each point, int64 (N, 3)."""
    _check_voxel_size(voxel_size)
    return _grid(np.floor(np.asarray(xyz, dtype=np.float64) / voxel_size))


@dataclass(frozen=True)
class VoxelGroups:
    """Points grouped by voxel.

    ``order`` sorts the points so that each voxel's points are contiguous;
    voxel ``j`` holds ``order[starts[j]:starts[j] + counts[j]]``. Voxels are in
    ascending linear-key order, so the grouping does not depend on input order.
    ``inverse[i]`` is the voxel of input point ``i``.
    """

    order: np.ndarray
    starts: np.ndarray
    counts: np.ndarray
    voxels: np.ndarray  # int64 (V, 3) voxel indices

    @property
    def inverse(self) -> np.ndarray:
        """Voxel number of every input point."""
        inverse = np.empty(self.order.shape[0], dtype=np.int64)
        inverse[self.order] = np.repeat(np.arange(self.counts.shape[0]), self.counts)
        return inverse

    def __len__(self) -> int:
        return int(self.counts.shape[0])


def _sort_keys(keys: np.ndarray) -> np.ndarray:
    """Stable argsort of non-negative int64 keys (the points of a voxel stay in input
    order; fast path packs the point index in low bits)."""
    n = keys.shape[0]
    index_bits = max(int(n - 1).bit_length(), 1)
    if n and int(keys.max()) < (1 << (62 - index_bits)):
        packed = np.sort((keys << index_bits) | np.arange(n, dtype=np.int64))
        return packed & ((1 << index_bits) - 1)
    return np.argsort(keys, kind="stable")


def group_by_voxel(xyz: np.ndarray, voxel_size: float) -> VoxelGroups:
    """Group points by the voxel of side ``voxel_size`` they fall in."""
    _check_voxel_size(voxel_size)
    n = int(np.shape(xyz)[0])
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return VoxelGroups(empty, empty, empty, np.zeros((0, 3), dtype=np.int64))
    # Work on contiguous columns: reductions along a strided axis are several times slower.
    columns = np.floor(
        np.ascontiguousarray(np.asarray(xyz)[:, :3].T, dtype=np.float64) / voxel_size
    )
    grid = _grid(columns)
    lows = grid.min(axis=1)
    extents = [int(high - low) + 1 for low, high in zip(lows, grid.max(axis=1), strict=True)]
    if math.prod(float(extent) for extent in extents) >= 2.0**62:
        raise VinelprError("cloud extent too large for the voxel grid; check units and voxel_size")
    keys = np.zeros(n, dtype=np.int64)
    for axis in range(3):
        keys *= extents[axis]
        keys += grid[axis] - lows[axis]
    order = _sort_keys(keys)
    sorted_keys = keys[order]
    is_start = np.empty(n, dtype=bool)
    is_start[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=is_start[1:])
    starts = np.flatnonzero(is_start)
    counts = np.diff(np.append(starts, n))
    voxels = np.ascontiguousarray(grid[:, order[starts]].T)
    return VoxelGroups(order=order, starts=starts, counts=counts, voxels=voxels)


def voxel_downsample(
    points: np.ndarray, voxel_size: float, groups: VoxelGroups | None = None
) -> np.ndarray:
    """One point per occupied voxel: the centroid of all its columns (float32).

    ``points`` is (N, C) with x, y, z in the first three columns; other columns
    (intensity, time) are averaged too. The output is ordered by voxel key, so it
    does not depend on the order of the input points.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise VinelprError(f"points must be an (N, >=3) array, got shape {points.shape}")
    if groups is None:
        groups = group_by_voxel(points, voxel_size)
    if len(groups) == 0:
        return np.zeros((0, points.shape[1]), dtype=np.float32)
    out = np.empty((len(groups), points.shape[1]), dtype=np.float32)
    for column in range(points.shape[1]):
        values = np.ascontiguousarray(points[:, column], dtype=np.float64)[groups.order]
        out[:, column] = np.add.reduceat(values, groups.starts) / groups.counts
    return out
