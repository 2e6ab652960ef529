"""Neighbours by GPS distance: positives and non-negatives for training and evaluation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.datasets.manifest import Manifest
from vinelpr.errors import DatasetError

#: TEMPO-VINE radii (metres): positive if d <= 5, negative if d > 13.
POSITIVE_RADIUS = 5.0
NEGATIVE_RADIUS = 13.0
#: BLT's negative radius (metres).
BLT_NEGATIVE_RADIUS = 12.0


def _as_xy(values: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise DatasetError(f"{name} must be an (N, 2) array of positions, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise DatasetError(f"{name} has non-finite positions")
    return array


def find_neighbours(query_xy: np.ndarray, db_xy: np.ndarray, radius: float) -> list[np.ndarray]:
    """For every query, the sorted int64 indices of database points with distance <= radius."""
    queries = _as_xy(query_xy, "query_xy")
    database = _as_xy(db_xy, "db_xy")
    if radius < 0:
        raise DatasetError(f"radius must be >= 0, got {radius}")
    if len(database) == 0 or len(queries) == 0:
        return [np.zeros(0, dtype=np.int64) for _ in range(len(queries))]
    tree = cKDTree(database)
    hits = tree.query_ball_point(queries, r=radius, return_sorted=True)
    return [np.asarray(h, dtype=np.int64) for h in hits]


def single_frame(manifest: Manifest) -> None:
    """Raise DatasetError unless all positions share one coordinate frame (one zone).

    Local coordinates (zone "") of different datasets or runs cannot be compared, unless
    the reader put them in one frame by naming their common ``site`` (generic sequences
    read with ``shared_frame=True``).
    """
    zones = manifest.unique("zone")
    if len(zones) > 1:
        raise DatasetError(f"positions are in several UTM zones {zones.tolist()}; select one first")
    if len(zones) == 1 and zones[0] == "":
        sites = manifest.unique("site").tolist()
        shared = all(sites) and manifest.unique("dataset").tolist() == ["generic"]
        key = ("dataset", "site") if shared else ("dataset", "run")
        frames = len(manifest.group_ids(key)[1])
        if frames > 1:
            raise DatasetError(
                "local (non-GPS) positions of several sequences are not in one frame; "
                "select one sequence, or set data.shared_frame=true (--shared-frame) if "
                "their poses share one frame"
            )


@dataclass(frozen=True)
class TrainingPairs:
    """Per manifest row: positives (d <= positive_radius, the row itself excluded) and
    non-negatives (d <= negative_radius, the row itself included). Every row not in
    ``non_negatives[i]`` is a negative of row i; rows in between are ignored."""

    positives: list[np.ndarray]
    non_negatives: list[np.ndarray]
    positive_radius: float
    negative_radius: float

    def __len__(self) -> int:
        return len(self.positives)


def training_pairs(
    manifest: Manifest,
    positive_radius: float = POSITIVE_RADIUS,
    negative_radius: float = NEGATIVE_RADIUS,
) -> TrainingPairs:
    """Positives and non-negatives of every row of ``manifest`` by GPS distance."""
    if negative_radius < positive_radius:
        raise DatasetError(
            f"negative radius {negative_radius} must be >= positive radius {positive_radius}"
        )
    single_frame(manifest)
    xy = manifest.positions()
    non_negatives = find_neighbours(xy, xy, negative_radius)
    near = find_neighbours(xy, xy, positive_radius)
    positives = [rows[rows != i] for i, rows in enumerate(near)]
    return TrainingPairs(positives, non_negatives, float(positive_radius), float(negative_radius))
