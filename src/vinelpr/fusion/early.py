"""Heterogeneous early fusion of LiDAR scans by range bands (METHOD.md section 1).

Each sensor owns a band ``[r_min, r_max)`` of range in the common frame: close to
the robot the dense short-range sensor (Livox Mid-360) is kept, far away the
long-range one (Velodyne VLP-16). The two-sensor fusion of the paper is the
special case ``{livox: [0, 10), velodyne: [10, inf)}``.

Steps, per sensor: clean, voxel-downsample to the common resolution, move into the
common frame with the extrinsic, keep the points of its band. Then concatenate and
downsample the union on the same grid so the density is even over the whole cloud.
Points farther than a voxel's diagonal outside their band are dropped before the
downsampling: the same fused cloud, bit for bit, with less work.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vinelpr.config import FusionConfig
from vinelpr.errors import VinelprError
from vinelpr.geometry import check_rigid_transform, transform_points
from vinelpr.preprocess.clean import CleanReport, EmptyCloudError, clean_cloud, horizontal_range
from vinelpr.preprocess.voxel import group_by_voxel, voxel_downsample

__all__ = [
    "FusedCloud",
    "FusionError",
    "RangeBand",
    "early_fusion",
    "fuse_livox_velodyne",
    "fuse_pair",
    "point_range",
]

LIVOX, VELODYNE = 0, 1


class FusionError(VinelprError):
    """The inputs of a fusion are inconsistent (counts, bands, modes)."""


@dataclass(frozen=True)
class RangeBand:
    """A half-open band ``[r_min, r_max)`` of range in the common frame."""

    r_min: float = 0.0
    r_max: float = math.inf

    def __post_init__(self) -> None:
        if not (self.r_min >= 0.0 and self.r_max > self.r_min):
            raise FusionError(f"invalid range band [{self.r_min}, {self.r_max})")

    def contains(self, ranges: np.ndarray) -> np.ndarray:
        """Boolean mask of the ranges inside the band."""
        return (ranges >= self.r_min) & (ranges < self.r_max)


@dataclass
class FusedCloud:
    """A fused cloud: points (K, 3) float32 in the common frame and their source sensor.

    ``source[i]`` is the index of the sensor (in the order given to
    :func:`early_fusion`; 0 = Livox, 1 = Velodyne for :func:`fuse_livox_velodyne`)
    that contributed most of the points of voxel ``i``.
    """

    points: np.ndarray
    source: np.ndarray
    clean_reports: list[CleanReport] = field(default_factory=list)
    points_in_band: list[int] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def counts_per_source(self, num_sources: int | None = None) -> np.ndarray:
        """Number of fused points from each source."""
        size = num_sources if num_sources is not None else len(self.points_in_band)
        return np.bincount(self.source, minlength=max(size, 1))


def _range_axes(range_mode: str) -> int:
    """How many coordinates the range of ``range_mode`` spans: 2 (``"xy"``) or 3
    (``"xyz"``)."""
    if range_mode == "xy":
        return 2
    if range_mode == "xyz":
        return 3
    raise FusionError(f"range_mode must be 'xy' or 'xyz', got {range_mode!r}")


def point_range(xyz: np.ndarray, range_mode: str = "xy") -> np.ndarray:
    """Range of each point: horizontal (``"xy"``) or 3-D (``"xyz"``)."""
    if _range_axes(range_mode) == 2:
        return horizontal_range(xyz)
    return np.linalg.norm(xyz[:, :3], axis=1)


def _as_band(band: RangeBand | Sequence[float]) -> RangeBand:
    if isinstance(band, RangeBand):
        return band
    r_min, r_max = band
    return RangeBand(float(r_min), float(r_max))


def early_fusion(
    clouds: Sequence[np.ndarray],
    extrinsics: Sequence[np.ndarray | None],
    bands: Sequence[RangeBand | Sequence[float]],
    voxel_size: float = 0.1,
    *,
    min_range: float = 0.5,
    max_range: float = 60.0,
    range_mode: str = "xy",
    names: Sequence[str] | None = None,
) -> FusedCloud:
    """Fuse N clouds, each restricted to its own range band in the common frame.

    ``clouds[i]`` is (N_i, >=3) in sensor i's frame; ``extrinsics[i]`` the rigid 4x4
    transform from that frame into the common one (None = identity);
    ``bands[i]`` the ``(r_min, r_max)`` it owns. A cloud that is empty after
    cleaning is an :class:`EmptyCloudError` naming the sensor.
    """
    count = len(clouds)
    if count == 0:
        raise FusionError("early_fusion needs at least one cloud")
    if len(extrinsics) != count or len(bands) != count:
        raise FusionError(
            f"got {count} clouds, {len(extrinsics)} extrinsics and {len(bands)} bands"
        )
    if not voxel_size > 0:
        raise FusionError(f"voxel_size must be positive, got {voxel_size}")
    labels = list(names) if names is not None else [f"sensor {i}" for i in range(count)]
    parts: list[np.ndarray] = []
    sources: list[np.ndarray] = []
    reports: list[CleanReport] = []
    in_band: list[int] = []
    for index, (cloud, extrinsic, band) in enumerate(zip(clouds, extrinsics, bands, strict=True)):
        label = labels[index]
        matrix = (
            None if extrinsic is None else check_rigid_transform(extrinsic, f"{label} extrinsic")
        )
        cleaned, report = clean_cloud(cloud, min_range, max_range, name=label)
        reports.append(report)
        owned = _as_band(band)
        xyz = voxel_downsample(
            _near_band(cleaned[:, :3], matrix, owned, voxel_size, range_mode), voxel_size
        )
        if matrix is not None:
            xyz = transform_points(xyz, matrix)
        keep = owned.contains(point_range(xyz, range_mode))
        in_band.append(int(keep.sum()))
        parts.append(xyz[keep])
        sources.append(np.full(int(keep.sum()), index, dtype=np.int64))
    union = np.concatenate(parts, axis=0)
    if union.shape[0] == 0:
        raise EmptyCloudError(
            "fusion: no point of any sensor lies inside its range band "
            f"(points per band: {dict(zip(labels, in_band, strict=True))})"
        )
    union_source = np.concatenate(sources)
    groups = group_by_voxel(union, voxel_size)
    points = voxel_downsample(union, voxel_size, groups)
    source = _majority_source(union_source[groups.order], groups.starts, count)
    return FusedCloud(points=points, source=source, clean_reports=reports, points_in_band=in_band)


#: Room for rounding beyond a voxel's diagonal in :func:`_near_band` (m).
_BAND_SLACK = 1e-3


def _near_band(
    xyz: np.ndarray,
    matrix: np.ndarray | None,
    band: RangeBand,
    voxel_size: float,
    range_mode: str,
) -> np.ndarray:
    """The points of ``xyz`` (sensor frame) whose voxel's centroid can lie in ``band``
    (common frame): a point and its voxel's centroid are at most the voxel's diagonal
    apart in either frame (the extrinsic is rigid), so a point farther than that outside
    the band has its centroid outside too, whatever the voxel's other points. Dropping
    them first leaves every kept centroid, its value and the voxels' order (they are
    sorted by voxel, each voxel's points in input order) as they were, and spares the
    downsampling most of a sensor's points outside its band (83 % of a VLP-16's in the
    simulated vineyard lie within 10 m). The squared ranges are computed column by
    column in float64 (about 0.1 ms for 15,000 points)."""
    axes = _range_axes(range_mode)
    if (band.r_min <= 0.0 and math.isinf(band.r_max)) or len(xyz) == 0:
        return xyz
    # with an extrinsic, each common-frame coordinate mixes all three of the sensor's
    columns = [xyz[:, axis].astype(np.float64) for axis in range(3 if matrix is not None else axes)]
    squared = np.zeros(len(xyz))
    for axis in range(axes):
        if matrix is None:
            value = columns[axis]
        else:
            row = matrix[axis]
            value = row[0] * columns[0] + row[1] * columns[1] + row[2] * columns[2] + row[3]
        squared += value * value
    margin = voxel_size * math.sqrt(3.0) + _BAND_SLACK
    near = squared < (band.r_max + margin) ** 2
    if band.r_min - margin > 0.0:
        near &= squared >= (band.r_min - margin) ** 2
    return xyz if near.all() else xyz[near]


def _majority_source(sorted_source: np.ndarray, starts: np.ndarray, count: int) -> np.ndarray:
    """Per voxel, the source with most points (ties go to the lower index)."""
    num_voxels = starts.shape[0]
    sizes = np.diff(np.append(starts, sorted_source.shape[0]))
    voxel_of = np.repeat(np.arange(num_voxels), sizes)
    votes = np.bincount(voxel_of * count + sorted_source, minlength=num_voxels * count)
    return votes.reshape(num_voxels, count).argmax(axis=1).astype(np.uint8)


def fuse_livox_velodyne(
    livox: np.ndarray,
    velodyne: np.ndarray,
    T_common_velodyne: np.ndarray,
    split_range: float = 10.0,
    voxel_size: float = 0.1,
    range_mode: str = "xy",
    *,
    min_range: float = 0.5,
    max_range: float = 60.0,
) -> FusedCloud:
    """The paper's fusion: Livox points below ``split_range``, Velodyne points beyond.

    The common frame is the Livox frame; ``T_common_velodyne`` moves Velodyne
    points into it. ``source`` is 0 for Livox and 1 for Velodyne.
    """
    return early_fusion(
        [livox, velodyne],
        [None, T_common_velodyne],
        [RangeBand(0.0, split_range), RangeBand(split_range, math.inf)],
        voxel_size,
        min_range=min_range,
        max_range=max_range,
        range_mode=range_mode,
        names=["livox", "velodyne"],
    )


def fuse_pair(
    livox: np.ndarray, velodyne: np.ndarray, T_common_velodyne: np.ndarray, config: FusionConfig
) -> FusedCloud:
    """:func:`fuse_livox_velodyne` with the bands, grid and range limits of ``config``."""
    return fuse_livox_velodyne(
        livox,
        velodyne,
        T_common_velodyne,
        split_range=config.split_range,
        voxel_size=config.voxel_size,
        range_mode=config.range_mode,
        min_range=config.min_range,
        max_range=config.max_range,
    )
