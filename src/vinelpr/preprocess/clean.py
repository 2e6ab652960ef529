"""Cleaning raw clouds: non-finite and all-zero rows, and range limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinelpr.errors import VinelprError

__all__ = ["CleanReport", "EmptyCloudError", "clean_cloud", "horizontal_range"]


class EmptyCloudError(VinelprError):
    """A cloud holds no usable point (empty input, or nothing survives cleaning)."""


@dataclass(frozen=True)
class CleanReport:
    """How many points cleaning kept and why it dropped the others."""

    num_input: int
    num_nonfinite: int
    num_zero: int
    num_too_close: int
    num_too_far: int

    @property
    def num_kept(self) -> int:
        """Points left after cleaning."""
        return (
            self.num_input
            - self.num_nonfinite
            - self.num_zero
            - self.num_too_close
            - self.num_too_far
        )


def horizontal_range(xyz: np.ndarray) -> np.ndarray:
    """sqrt(x^2 + y^2) of each point."""
    return np.hypot(xyz[:, 0], xyz[:, 1])


def clean_cloud(
    points: np.ndarray,
    min_range: float = 0.5,
    max_range: float = 60.0,
    name: str = "cloud",
    allow_empty: bool = False,
) -> tuple[np.ndarray, CleanReport]:
    """Drop non-finite rows, all-zero rows, points nearer than ``min_range`` (3-D range,
    removes the robot body) and farther than ``max_range`` (horizontal range).

    Returns the kept rows (float32, all input columns) and a report. Raises
    :class:`EmptyCloudError` naming ``name`` when nothing is left, unless
    ``allow_empty``.
    """
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] < 3:
        raise VinelprError(f"{name}: points must be an (N, >=3) array, got shape {array.shape}")
    array = array.astype(np.float32, copy=False)
    x, y, z = (np.ascontiguousarray(array[:, axis]) for axis in range(3))
    horizontal_sq = x * x + y * y
    range_sq = horizontal_sq + z * z
    finite = np.isfinite(range_sq)
    for extra in range(3, array.shape[1]):
        finite &= np.isfinite(array[:, extra])
    nonzero = (x != 0.0) | (y != 0.0) | (z != 0.0)
    valid = finite & nonzero
    with np.errstate(invalid="ignore"):
        too_close = valid & (range_sq < min_range * min_range)
        too_far = valid & ~too_close & (horizontal_sq > max_range * max_range)
    keep = finite & nonzero & ~too_close & ~too_far
    report = CleanReport(
        num_input=int(array.shape[0]),
        num_nonfinite=int((~finite).sum()),
        num_zero=int((finite & ~nonzero).sum()),
        num_too_close=int(too_close.sum()),
        num_too_far=int(too_far.sum()),
    )
    if not allow_empty and not keep.any():
        raise EmptyCloudError(
            f"{name}: no usable point ({report.num_input} in, {report.num_nonfinite} non-finite, "
            f"{report.num_zero} all-zero, {report.num_too_close} nearer than {min_range} m, "
            f"{report.num_too_far} beyond {max_range} m)"
        )
    return array[keep], report
