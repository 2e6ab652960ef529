"""Backbone input preprocessing (METHOD.md section 2), configurable per model.

Three kinds of model input come out of one raw cloud:

- ``sparse`` (MinkUNeXt-VINE, MinkUNeXt, MinkLoc3Dv2): keep horizontal range below
  ``max_range`` (optionally sample ``sample_points`` points), subtract the mean, divide
  by ``scale`` (or by the cloud's extent), quantise with voxel size ``quantization`` in
  normalised units -> unique integer voxel coordinates plus a feature per voxel (1, the
  mean intensity / 255 with ``use_intensity``, or the mean horizontal range from the
  sensor / ``max_range`` with ``use_range``);
- ``points`` (PointNetVLAD): the normalised cloud sampled to exactly
  ``num_points`` points;
- ``scancontext``: the metric cloud downsampled on a ``downsample`` metre grid.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field

from vinelpr.config import PreprocessConfig, StrictModel
from vinelpr.preprocess.clean import EmptyCloudError, clean_cloud
from vinelpr.preprocess.voxel import group_by_voxel, voxel_downsample

__all__ = [
    "ModelInput",
    "ModelInputConfig",
    "normalize_cloud",
    "normalize_with",
    "preprocess_cloud",
    "quantize_normalized",
    "sample_fixed_size",
]


class ModelInputConfig(StrictModel):
    """Which input a model takes, with the method's defaults."""

    kind: Literal["sparse", "points", "scancontext"] = "sparse"
    cloud: PreprocessConfig = Field(default_factory=PreprocessConfig)
    min_range: float = Field(0.0, ge=0.0, description="drop points nearer than this (3-D)")
    num_points: int = Field(4096, ge=1, description="points per cloud for kind=points")
    downsample: float = Field(0.5, gt=0.0, description="metric voxel for kind=scancontext")


@dataclass(frozen=True)
class ModelInput:
    """Arrays ready for a model.

    ``coords`` int32 (M, 3) unique voxel coordinates and ``feats`` float32 (M, C) for
    sparse models; ``points`` float32 (M, 3) for point-based and handcrafted ones.
    """

    kind: str
    coords: np.ndarray | None = None
    feats: np.ndarray | None = None
    points: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The non-empty arrays by name (what the cache stores)."""
        named = {"coords": self.coords, "feats": self.feats, "points": self.points}
        return {name: value for name, value in named.items() if value is not None}

    @classmethod
    def from_arrays(cls, kind: str, arrays: dict[str, np.ndarray]) -> ModelInput:
        """Inverse of :meth:`arrays`."""
        return cls(kind, arrays.get("coords"), arrays.get("feats"), arrays.get("points"))


def normalize_cloud(
    points: np.ndarray,
    max_range: float = 60.0,
    scale: float = 60.0,
    *,
    scaling: Literal["fixed", "extent"] = "fixed",
    sample_points: int | None = None,
) -> np.ndarray:
    """Keep horizontal range < ``max_range``, subtract the mean xyz, divide by ``scale``.

    ``scaling="extent"`` divides by the largest absolute centred coordinate instead, so
    that the cloud fills [-1, 1]. ``sample_points`` first samples exactly that many
    points (seeded by the cloud's content, so a scan always gives the same sample).
    Extra columns (intensity) are passed through unchanged. Raises
    :class:`EmptyCloudError` when no point is left.
    """
    array = np.asarray(points, dtype=np.float32)
    keep = np.hypot(array[:, 0], array[:, 1]) < max_range
    if not keep.any():
        raise EmptyCloudError(f"no point within {max_range} m horizontal range")
    kept = array[keep].copy()
    if sample_points is not None:
        kept = sample_fixed_size(kept, sample_points, _content_seed(kept))
    xyz = kept[:, :3].astype(np.float64)
    centred = xyz - xyz.mean(axis=0)
    if scaling == "extent":
        extent = float(np.abs(centred).max())
        scale = extent if extent > 0 else 1.0
    kept[:, :3] = centred / scale
    return kept


def normalize_with(points: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """:func:`normalize_cloud` with the settings of a ``preprocess`` section; with
    ``use_range`` the fourth column becomes the horizontal range from the sensor divided
    by ``max_range`` (computed before centring, so augmentation never moves it)."""
    if config.use_range:
        xyz = np.asarray(points, dtype=np.float32)[:, :3]
        ranges = np.hypot(xyz[:, 0], xyz[:, 1]) / np.float32(config.max_range)
        points = np.column_stack([xyz, ranges.astype(np.float32)])
    return normalize_cloud(
        points,
        config.max_range,
        config.scale,
        scaling=config.scaling,
        sample_points=config.sample_points,
    )


def quantize_normalized(
    normalized: np.ndarray,
    quantization: float,
    use_intensity: bool = False,
    use_range: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Unique voxel coordinates floor(p / q) (int32, sorted by voxel) and per-voxel features.

    The feature is 1 per voxel, the voxel's mean intensity divided by 255, or with
    ``use_range`` the voxel's mean of the fourth column (see :func:`normalize_with`).
    """
    groups = group_by_voxel(normalized[:, :3], quantization)
    coords = groups.voxels.astype(np.int32)
    if not (use_intensity or use_range):
        return coords, np.ones((coords.shape[0], 1), dtype=np.float32)
    if normalized.shape[1] > 3:
        column = normalized[:, 3:4]
    elif use_range:
        raise ValueError("use_range needs the range column of normalize_with")
    else:
        column = np.zeros((len(normalized), 1))
    mean = voxel_downsample(np.hstack([normalized[:, :3], column]), quantization, groups)
    scale = 255.0 if use_intensity else 1.0
    return coords, (mean[:, 3:4] / scale).astype(np.float32)


def sample_fixed_size(points: np.ndarray, num_points: int, seed: int = 0) -> np.ndarray:
    """Exactly ``num_points`` rows: a random subset, or all rows plus random repeats."""
    count = points.shape[0]
    rng = np.random.default_rng(seed)
    if count >= num_points:
        index = np.sort(rng.choice(count, size=num_points, replace=False))
    else:
        index = np.concatenate([np.arange(count), rng.choice(count, size=num_points - count)])
    return points[index]


def _content_seed(points: np.ndarray) -> int:
    """A seed derived from the cloud itself, so sampling is reproducible per scan."""
    return zlib.crc32(np.ascontiguousarray(points[:, :3]).tobytes())


def preprocess_cloud(points: np.ndarray, config: ModelInputConfig | None = None) -> ModelInput:
    """Turn a raw (N, >=3) metric cloud into the input of a model of ``config.kind``."""
    config = config or ModelInputConfig()
    cleaned, _ = clean_cloud(
        points, min_range=config.min_range, max_range=config.cloud.max_range, name="cloud"
    )
    if config.kind == "scancontext":
        return ModelInput("scancontext", points=voxel_downsample(cleaned[:, :3], config.downsample))
    normalized = normalize_with(cleaned, config.cloud)
    if config.kind == "points":
        sampled = sample_fixed_size(normalized[:, :3], config.num_points, _content_seed(cleaned))
        return ModelInput("points", points=sampled.astype(np.float32))
    coords, feats = quantize_normalized(
        normalized, config.cloud.quantization, config.cloud.use_intensity, config.cloud.use_range
    )
    return ModelInput("sparse", coords=coords, feats=feats)
