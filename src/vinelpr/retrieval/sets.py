"""Descriptor sets: descriptors with the positions, times and run of every scan.

A :class:`DescriptorSet` is what retrieval and re-ranking work on: built from raw
arrays, or from a manifest selection and a descriptor array aligned with a (larger)
manifest, where ``descriptors[i]`` belongs to manifest row ``i``. Rows of a selection
are found in the full manifest by their scan identity (path, sensor, timestamp).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import as_descriptors

if TYPE_CHECKING:
    from vinelpr.datasets.manifest import Manifest

__all__ = [
    "RUN_COLUMNS",
    "DescriptorPair",
    "DescriptorSet",
    "ManifestLookup",
    "as_positions",
    "manifest_rows",
    "scan_keys",
]

#: Columns naming one run (one drive through a site); sensors of a run share it.
RUN_COLUMNS: tuple[str, ...] = ("dataset", "site", "campaign", "run")


def as_positions(values: object, name: str, length: int | None = None) -> np.ndarray:
    """Validate an (N, 2) finite position array (metres) and return it as float64."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise RetrievalError(f"{name} must be an (N, 2) array of positions, got {array.shape}")
    if length is not None and len(array) != length:
        raise RetrievalError(f"{name} has {len(array)} rows, the descriptors {length}")
    if not np.all(np.isfinite(array)):
        raise RetrievalError(f"{name} holds NaN or infinite positions")
    return array


def _column(values: object, length: int, name: str, dtype: type, default: object) -> np.ndarray:
    if values is None:
        return np.full(length, default, dtype=dtype)
    array = np.asarray(values, dtype=dtype)
    if array.shape != (length,):
        raise RetrievalError(f"{name} must have shape ({length},), got {array.shape}")
    return array


def _geometry(values: np.ndarray | None, length: int) -> np.ndarray | None:
    if values is None:
        return None
    array = np.asarray(values, dtype=np.float32)
    if array.ndim != 3 or len(array) != length:
        raise RetrievalError(
            f"Scan Context matrices must be ({length}, rings, sectors), got {array.shape}"
        )
    return array


@dataclass(frozen=True)
class DescriptorSet:
    """Descriptors (N, D) float32 with per-row ``positions`` (N, 2) metres, ``timestamps``
    (int64 ns), ``runs`` (run identity, for mining across runs), ``labels`` (e.g. scan
    paths) and ``keys`` (int64 scan identities, see :func:`scan_keys`; 0 when unknown).
    ``geometry``: optional per-row Scan Context matrices (N, R, S) for a re-ranking head
    that takes the pairs' Scan Context distance."""

    descriptors: np.ndarray
    positions: np.ndarray
    timestamps: np.ndarray
    runs: np.ndarray
    labels: np.ndarray
    keys: np.ndarray
    geometry: np.ndarray | None = None

    @classmethod
    def from_arrays(
        cls,
        descriptors: np.ndarray,
        positions: np.ndarray,
        *,
        timestamps: np.ndarray | None = None,
        runs: Sequence[str] | np.ndarray | None = None,
        labels: Sequence[str] | np.ndarray | None = None,
        keys: np.ndarray | None = None,
        geometry: np.ndarray | None = None,
    ) -> DescriptorSet:
        """Validate raw arrays; missing columns get defaults (run "", label = row number)."""
        desc = as_descriptors(descriptors, "descriptors")
        n = len(desc)
        xy = as_positions(positions, "positions", n)
        label_values = np.arange(n).astype(str) if labels is None else labels
        return cls(
            descriptors=desc,
            positions=xy,
            timestamps=_column(timestamps, n, "timestamps", np.int64, 0),
            runs=_column(runs, n, "runs", np.str_, ""),
            labels=_column(label_values, n, "labels", np.str_, ""),
            keys=_column(keys, n, "keys", np.int64, 0),
            geometry=_geometry(geometry, n),
        )

    @classmethod
    def from_manifest(
        cls,
        manifest: Manifest,
        descriptors: np.ndarray,
        subset: Manifest | None = None,
        geometry: np.ndarray | None = None,
    ) -> DescriptorSet:
        """The rows of ``subset`` (default: all of ``manifest``), with descriptors (and
        optional Scan Context matrices) taken from arrays aligned with ``manifest``
        (``descriptors[i]`` = row ``i``)."""
        rows = np.arange(len(manifest)) if subset is None else manifest_rows(manifest, subset)
        return cls.from_rows(manifest, descriptors, rows, geometry)

    @classmethod
    def from_rows(
        cls,
        manifest: Manifest,
        descriptors: np.ndarray,
        rows: np.ndarray,
        geometry: np.ndarray | None = None,
    ) -> DescriptorSet:
        """Manifest rows ``rows`` (integer indices) with their descriptors (and optional
        Scan Context matrices, aligned with ``manifest`` as the descriptors are)."""
        desc = as_descriptors(descriptors, "descriptors")
        if len(desc) != len(manifest):
            raise RetrievalError(
                f"{len(desc)} descriptors for a manifest of {len(manifest)} rows; "
                "descriptors[i] must belong to manifest row i"
            )
        geometry = _geometry(geometry, len(manifest))
        rows = np.asarray(rows, dtype=np.int64)
        chosen = manifest.select(rows)
        return cls(
            descriptors=desc[rows],
            positions=as_positions(chosen.positions(), "manifest positions"),
            timestamps=np.asarray(chosen.timestamp, dtype=np.int64),
            runs=_join_columns(chosen, RUN_COLUMNS),
            labels=np.asarray(chosen.path, dtype=np.str_),
            keys=scan_keys(chosen),
            geometry=None if geometry is None else geometry[rows],
        )

    def __len__(self) -> int:
        return int(self.descriptors.shape[0])

    @property
    def dim(self) -> int:
        """Descriptor dimension."""
        return int(self.descriptors.shape[1])

    def select(self, rows: np.ndarray | Sequence[int] | Sequence[bool]) -> DescriptorSet:
        """Rows chosen by a boolean mask or integer indices."""
        index = np.asarray(rows)
        if index.dtype == bool and index.shape != (len(self),):
            raise RetrievalError(f"mask of shape {index.shape} for a set of {len(self)} rows")
        if index.dtype != bool:
            index = index.astype(np.int64)
        return DescriptorSet(
            self.descriptors[index],
            self.positions[index],
            self.timestamps[index],
            self.runs[index],
            self.labels[index],
            self.keys[index],
            None if self.geometry is None else self.geometry[index],
        )


@dataclass(frozen=True)
class DescriptorPair:
    """One evaluation set: the ``queries`` are searched against the ``database``."""

    name: str
    database: DescriptorSet
    queries: DescriptorSet
    #: loop closure: a query may only retrieve database scans at least this many
    #: nanoseconds older than itself (None: the whole database)
    min_age_ns: int | None = None

    def __post_init__(self) -> None:
        if len(self.database) and len(self.queries) and self.database.dim != self.queries.dim:
            raise RetrievalError(
                f"pair {self.name!r}: database descriptors are {self.database.dim}-d, "
                f"queries {self.queries.dim}-d"
            )


def _join_columns(manifest: Manifest, columns: Sequence[str]) -> np.ndarray:
    parts = [np.asarray(manifest.column(name), dtype=np.str_) for name in columns]
    joined = parts[0]
    for part in parts[1:]:
        joined = np.char.add(np.char.add(joined, "/"), part)
    return np.asarray(joined, dtype=np.str_)


def _identity(manifest: Manifest) -> list[tuple[str, str, int]]:
    return list(
        zip(
            manifest.path.tolist(),
            manifest.sensor.tolist(),
            manifest.timestamp.tolist(),
            strict=True,
        )
    )


class ManifestLookup:
    """Finds rows of a manifest by scan identity (path, sensor, timestamp)."""

    def __init__(self, manifest: Manifest) -> None:
        self._index: dict[tuple[str, str, int], int] = {}
        duplicates = 0
        for row, key in enumerate(_identity(manifest)):
            duplicates += key in self._index
            self._index.setdefault(key, row)
        if duplicates:
            raise RetrievalError(
                f"manifest has {duplicates} rows with the same (path, sensor, timestamp) as "
                "another; its rows cannot be matched to descriptors unambiguously"
            )

    def rows(self, subset: Manifest) -> np.ndarray:
        """Row indices of every row of ``subset``; RetrievalError for absent rows."""
        keys = _identity(subset)
        found = (self._index.get(key, -1) for key in keys)
        rows = np.fromiter(found, dtype=np.int64, count=len(keys))
        missing = np.flatnonzero(rows < 0)
        if len(missing):
            path, sensor, stamp = keys[missing[0]]
            raise RetrievalError(
                f"{len(missing)} selected scans are not in the described manifest, e.g. "
                f"{path} ({sensor}, t={stamp})"
            )
        return rows


def manifest_rows(manifest: Manifest, subset: Manifest) -> np.ndarray:
    """Row indices in ``manifest`` of every row of ``subset`` (matched by path, sensor and
    timestamp); raises RetrievalError for rows absent from ``manifest`` or ambiguous keys."""
    return ManifestLookup(manifest).rows(subset)


def scan_keys(manifest: Manifest) -> np.ndarray:
    """A 64-bit identity per row from (dataset, site, campaign, run, timestamp).

    The sensor is left out on purpose: the scans of one moment of one run by different
    sensors (or fused) are the same place at the same time. Used to check that a
    re-ranking head was never trained on the queries it is evaluated on.
    """
    columns = [manifest.column(name).tolist() for name in (*RUN_COLUMNS, "timestamp")]
    out = np.empty(len(manifest), dtype=np.int64)
    for row, values in enumerate(zip(*columns, strict=True)):
        text = "\x1f".join(str(v) for v in values).encode("utf-8")
        digest = hashlib.blake2b(text, digest_size=8).digest()
        out[row] = np.frombuffer(digest, dtype="<i8")[0]
    return out
