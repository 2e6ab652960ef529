"""Scan sampling by distance travelled."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vinelpr.datasets.manifest import SEQUENCE_COLUMNS, Manifest
from vinelpr.errors import DatasetError


def distance_keep_mask(xy: np.ndarray, distance: float) -> np.ndarray:
    """Greedy keep mask along one trajectory (rows in travel order).

    The first position is kept; every later one is kept when it lies at least
    ``distance`` metres (Euclidean) from the last kept position.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    keep = np.zeros(len(xy), dtype=bool)
    if len(xy) == 0:
        return keep
    if distance <= 0:
        keep[:] = True
        return keep
    limit = distance * distance
    points = xy.tolist()
    last_x, last_y = points[0]
    keep[0] = True
    for i in range(1, len(points)):
        x, y = points[i]
        if (x - last_x) ** 2 + (y - last_y) ** 2 >= limit:
            keep[i] = True
            last_x, last_y = x, y
    return keep


def resample_by_distance(
    manifest: Manifest, distance: float = 1.0, by: Sequence[str] = SEQUENCE_COLUMNS
) -> Manifest:
    """Keep a scan every ``distance`` metres of travel, per sequence in time order.

    Sequences are the distinct values of the columns ``by`` (default: one sensor
    along one run). Within each, scans are ordered by timestamp and
    :func:`distance_keep_mask` decides. The kept rows stay in their original order.
    """
    if not np.isfinite(distance) or distance < 0:
        raise DatasetError(f"resampling distance must be >= 0 metres, got {distance}")
    keep = np.zeros(len(manifest), dtype=bool)
    xy = manifest.positions()
    timestamps = manifest.timestamp
    for _, rows in manifest.groups(by):
        ordered = rows[np.argsort(timestamps[rows], kind="stable")]
        keep[ordered] = distance_keep_mask(xy[ordered], distance)
    return manifest.select(keep)
