"""The Manifest: a columnar table with one row per scan.

Columns (all numpy arrays of one length):

=========== ======= ==========================================================
dataset     str     layout the rows came from (``tempo_vine``, ``blt``, ``generic``)
site        str     ``vineyard`` / ``pergola`` (TEMPO-VINE), the BLT site, or ""
campaign    str     campaign index ``"05"`` (TEMPO-VINE), session name (BLT), or ""
date        str     ``YYYY-MM-DD`` or ""
stage       str     phenological stage (see ``campaigns.STAGES``) or ""
run         str     ``run1``/``run2``/``run3`` (TEMPO-VINE), session (BLT), sequence
sensor      str     ``velodyne``, ``livox``, ``ouster`` or a folder name
timestamp   int64   scan time in nanoseconds
path        str     scan file
easting     float64 UTM easting in metres (local x for generic sequences)
northing    float64 UTM northing in metres (local y for generic sequences)
zone        str     UTM zone such as ``"32N"``; "" for local metric coordinates
gps_status  int64   NMEA GGA fix quality of the fix used; -1 for poses from a file
=========== ======= ==========================================================

A scan sequence is identified by (dataset, site, campaign, run, sensor).
Columns are read-only views; every operation returns a new Manifest.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, overload

import numpy as np

from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text, read_text_file

STRING_COLUMNS: tuple[str, ...] = (
    "dataset",
    "site",
    "campaign",
    "date",
    "stage",
    "run",
    "sensor",
    "path",
    "zone",
)
_DTYPES: dict[str, Any] = {name: np.str_ for name in STRING_COLUMNS}
_DTYPES.update(timestamp=np.int64, easting=np.float64, northing=np.float64, gps_status=np.int64)

#: Column names in their canonical (CSV) order.
COLUMNS: tuple[str, ...] = (
    "dataset",
    "site",
    "campaign",
    "date",
    "stage",
    "run",
    "sensor",
    "timestamp",
    "path",
    "easting",
    "northing",
    "zone",
    "gps_status",
)

#: Columns that identify one scan sequence (one sensor driven along one run).
SEQUENCE_COLUMNS: tuple[str, ...] = ("dataset", "site", "campaign", "run", "sensor")


@dataclass(frozen=True, slots=True)
class ScanRecord:
    """One manifest row."""

    dataset: str
    site: str
    campaign: str
    date: str
    stage: str
    run: str
    sensor: str
    timestamp: int
    path: str
    easting: float
    northing: float
    zone: str
    gps_status: int


def _as_column(name: str, values: Any, length: int | None) -> np.ndarray:
    """Validate one column and return it as a read-only array of the column's dtype."""
    dtype = _DTYPES[name]
    array = np.asarray(values)
    if array.ndim == 0:
        if length is None:
            raise DatasetError(f"manifest column {name!r}: a scalar needs another column's length")
        array = np.full(length, array.item() if dtype is not np.str_ else str(array.item()))
    if array.ndim != 1:
        raise DatasetError(f"manifest column {name!r} must be 1-D, got shape {array.shape}")
    allowed = {np.str_: "OSU", np.int64: "iu", np.float64: "iuf"}[dtype]
    if array.size and array.dtype.kind not in allowed:
        raise DatasetError(f"manifest column {name!r} cannot hold {array.dtype} values")
    right_type = array.dtype.kind == "U" if dtype is np.str_ else array.dtype == dtype
    if not (right_type and not array.flags.writeable):  # share frozen arrays, copy the rest
        array = np.array(array, dtype=dtype) if array.size else np.zeros(0, dtype=dtype)
    array.setflags(write=False)
    return array


def _column(name: str) -> property:
    def getter(self: Manifest) -> np.ndarray:
        return self._columns[name]

    getter.__doc__ = f"The ``{name}`` column (read-only)."
    return property(getter)


class Manifest:
    """Columnar table of scans; see the module docstring for the columns.

    Build with keyword columns; scalars are broadcast to the length of the array
    columns, e.g. ``Manifest(dataset="generic", site="", ..., timestamp=ts, ...)``.
    """

    __slots__ = ("_columns",)

    def __init__(self, **columns: Any) -> None:
        missing = [name for name in COLUMNS if name not in columns]
        unknown = [name for name in columns if name not in _DTYPES]
        if missing or unknown:
            raise DatasetError(
                f"manifest columns: missing {missing}, unknown {unknown}; expected {list(COLUMNS)}"
            )
        arrays = {name: np.asarray(columns[name]) for name in COLUMNS}
        lengths = {len(a) for a in arrays.values() if a.ndim == 1}
        if len(lengths) > 1:
            raise DatasetError(f"manifest columns have different lengths {sorted(lengths)}")
        length = lengths.pop() if lengths else None
        self._columns = {name: _as_column(name, arrays[name], length) for name in COLUMNS}

    @classmethod
    def _trusted(cls, columns: Mapping[str, np.ndarray]) -> Manifest:
        # Columns already have the right dtypes (taken from manifests): skip validation.
        manifest = cls.__new__(cls)
        frozen = {}
        for name in COLUMNS:
            array = columns[name]
            array.setflags(write=False)
            frozen[name] = array
        manifest._columns = frozen
        return manifest

    dataset = _column("dataset")
    site = _column("site")
    campaign = _column("campaign")
    date = _column("date")
    stage = _column("stage")
    run = _column("run")
    sensor = _column("sensor")
    timestamp = _column("timestamp")
    path = _column("path")
    easting = _column("easting")
    northing = _column("northing")
    zone = _column("zone")
    gps_status = _column("gps_status")

    # -- construction ------------------------------------------------------------------
    @classmethod
    def empty(cls) -> Manifest:
        """A manifest with no rows."""
        return cls(**{name: np.zeros(0, dtype=_DTYPES[name]) for name in COLUMNS})

    @classmethod
    def concat(cls, manifests: Iterable[Manifest]) -> Manifest:
        """Rows of all ``manifests`` in order."""
        parts = list(manifests)
        if not parts:
            return cls.empty()
        return cls._trusted(
            {name: np.concatenate([m._columns[name] for m in parts]) for name in COLUMNS}
        )

    def replace(self, **columns: Any) -> Manifest:
        """A copy with some columns replaced (scalars are broadcast)."""
        merged: dict[str, Any] = dict(self._columns)
        for name, values in columns.items():
            if name not in _DTYPES:
                raise DatasetError(f"unknown manifest column {name!r}")
            merged[name] = np.full(len(self), values) if np.ndim(values) == 0 else values
        return Manifest(**merged)

    # -- access ------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._columns["timestamp"])

    @overload
    def __getitem__(self, key: str) -> np.ndarray: ...
    @overload
    def __getitem__(self, key: int) -> ScanRecord: ...
    def __getitem__(self, key: str | int) -> np.ndarray | ScanRecord:
        """``m["easting"]`` is a column; ``m[3]`` is the fourth row as a ScanRecord."""
        if isinstance(key, str):
            return self.column(key)
        index = int(key)
        if not -len(self) <= index < len(self):
            raise IndexError(f"row {key} out of range for a manifest of {len(self)} rows")
        return ScanRecord(**{name: self._columns[name][index].item() for name in COLUMNS})

    def column(self, name: str) -> np.ndarray:
        """The column ``name``; raises DatasetError for an unknown name."""
        try:
            return self._columns[name]
        except KeyError:
            raise DatasetError(
                f"unknown manifest column {name!r}; columns: {list(COLUMNS)}"
            ) from None

    @property
    def columns(self) -> Mapping[str, np.ndarray]:
        """All columns by name (read-only arrays)."""
        return dict(self._columns)

    def __iter__(self) -> Iterator[ScanRecord]:
        lists = [self._columns[name].tolist() for name in COLUMNS]
        for values in zip(*lists, strict=True):
            yield ScanRecord(*values)

    def positions(self) -> np.ndarray:
        """(N, 2) float64 array of (easting, northing)."""
        return np.column_stack((self._columns["easting"], self._columns["northing"]))

    def unique(self, column: str) -> np.ndarray:
        """Sorted distinct values of ``column``."""
        return np.unique(self.column(column))

    def __repr__(self) -> str:
        sensors = ", ".join(self.unique("sensor").tolist())
        return f"Manifest({len(self)} scans; sensors: {sensors or '-'})"

    def equals(self, other: Manifest) -> bool:
        """True when both manifests hold the same rows in the same order."""
        return len(self) == len(other) and all(
            np.array_equal(self._columns[name], other._columns[name]) for name in COLUMNS
        )

    # -- selection ---------------------------------------------------------------------
    def select(self, rows: np.ndarray | Sequence[int] | Sequence[bool] | slice) -> Manifest:
        """Rows chosen by a boolean mask of length N, integer indices (in that order) or a slice."""
        if isinstance(rows, slice):
            index: np.ndarray | slice = rows
        else:
            index = np.asarray(rows)
            if index.dtype == bool:
                if index.shape != (len(self),):
                    raise DatasetError(
                        f"mask of shape {index.shape} for a manifest of {len(self)} rows"
                    )
            elif index.size == 0:
                index = index.astype(np.int64)
            elif index.dtype.kind not in "iu":
                raise DatasetError(
                    f"select() needs a boolean mask or integer indices, got {index.dtype}"
                )
        return Manifest._trusted({name: self._columns[name][index] for name in COLUMNS})

    def mask(self, **column_equals: Any) -> np.ndarray:
        """Rows where every given column equals the value (or is in the given collection)."""
        result = np.ones(len(self), dtype=bool)
        for name, wanted in column_equals.items():
            column = self.column(name)
            scalar = isinstance(wanted, (str, bytes)) or not isinstance(wanted, Iterable)
            if scalar or (isinstance(wanted, np.ndarray) and wanted.ndim == 0):
                result &= column == wanted
            else:
                values = np.asarray(list(wanted))
                if values.size == 0:
                    result[:] = False
                else:
                    result &= np.isin(column, values)
        return result

    def where(self, **column_equals: Any) -> Manifest:
        """Rows matching all conditions, e.g. ``where(sensor="livox", run=["run1", "run3"])``."""
        return self.select(self.mask(**column_equals))

    def sort(self, by: Sequence[str] = (*SEQUENCE_COLUMNS, "timestamp")) -> Manifest:
        """Rows sorted (stably) by the given columns, first column most significant."""
        keys = [self.column(name) for name in reversed(tuple(by))]
        return self.select(np.lexsort(keys) if keys else np.arange(len(self)))

    def num_sequences(self) -> int:
        """How many sequences (distinct dataset, site, campaign, run and sensor) it holds."""
        return len(self.group_ids(SEQUENCE_COLUMNS)[1])

    def group_ids(self, by: Sequence[str] = SEQUENCE_COLUMNS) -> tuple[np.ndarray, list[tuple]]:
        """Per-row group index and the sorted list of distinct keys of the columns ``by``."""
        if len(self) == 0:
            return np.zeros(0, dtype=np.int64), []
        inverses = []
        uniques = []
        for name in by:
            values, inverse = np.unique(self.column(name), return_inverse=True)
            uniques.append(values)
            inverses.append(inverse.reshape(-1))
        codes, ids = np.unique(np.stack(inverses, axis=1), axis=0, return_inverse=True)
        keys = [
            tuple(uniques[j][codes[i, j]].item() for j in range(len(by))) for i in range(len(codes))
        ]
        return ids.reshape(-1).astype(np.int64), keys

    def groups(self, by: Sequence[str] = SEQUENCE_COLUMNS) -> Iterator[tuple[tuple, np.ndarray]]:
        """Yield ``(key, row indices)`` per distinct value of the columns ``by`` (sorted keys)."""
        ids, keys = self.group_ids(by)
        order = np.argsort(ids, kind="stable")
        bounds = np.searchsorted(ids[order], np.arange(len(keys) + 1))
        for i, key in enumerate(keys):
            yield key, order[bounds[i] : bounds[i + 1]]

    # -- CSV ---------------------------------------------------------------------------
    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the manifest as CSV atomically.

        Scan paths under the CSV's folder are stored relative to it (so the folder can
        be moved); others are stored as absolute paths.
        """
        path = Path(path)
        base = os.path.abspath(path.parent) + os.sep
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(COLUMNS)
        paths = [_relative_to(p, base) for p in self._columns["path"].tolist()]
        lists = [
            paths if name == "path" else [repr(v) if isinstance(v, float) else v for v in values]
            for name, values in ((n, self._columns[n].tolist()) for n in COLUMNS)
        ]
        writer.writerows(zip(*lists, strict=True))
        atomic_write_text(path, buffer.getvalue())
        return path

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> Manifest:
        """Read a manifest CSV written by :meth:`to_csv` (relative paths resolve against it)."""
        path = Path(path)
        text = read_text_file(path, "manifest", DatasetError)
        rows = list(csv.reader(io.StringIO(text)))
        if not rows:
            raise DatasetError(f"manifest {path} is empty (no header)")
        header = [name.strip() for name in rows[0]]
        missing = [name for name in COLUMNS if name not in header]
        if missing:
            raise DatasetError(f"manifest {path}: missing columns {missing}")
        body = rows[1:]
        for number, row in enumerate(body, start=2):
            if len(row) != len(header):
                raise DatasetError(
                    f"manifest {path}, line {number}: {len(row)} fields, expected {len(header)}"
                )
        fields = list(zip(*body, strict=True)) if body else [()] * len(header)
        raw = dict(zip(header, fields, strict=True))
        base = path.parent
        columns: dict[str, Any] = {}
        for name in COLUMNS:
            values = list(raw[name])
            try:
                if _DTYPES[name] is np.int64:
                    columns[name] = np.array([int(v) for v in values], dtype=np.int64)
                elif _DTYPES[name] is np.float64:
                    columns[name] = np.array([float(v) for v in values], dtype=np.float64)
                elif name == "path":
                    columns[name] = np.array(
                        [v if os.path.isabs(v) else str(base / v) for v in values], dtype=np.str_
                    )
                else:
                    columns[name] = np.array(values, dtype=np.str_)
            except ValueError as exc:
                raise DatasetError(f"manifest {path}: bad value in column {name!r}: {exc}") from exc
        if not body:
            return cls.empty()
        return cls(**columns)


def _relative_to(path: str, base: str) -> str:
    absolute = os.path.abspath(path)
    if absolute.startswith(base):
        return Path(absolute[len(base) :]).as_posix()
    return absolute
