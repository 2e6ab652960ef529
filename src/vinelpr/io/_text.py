"""Fast text formatting and parsing of numeric tables (CSV and ASCII PCD bodies)."""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np

from vinelpr.errors import CloudFormatError

_BAD_VALUE = re.compile(r"could not convert string (.*) to \w+ at row (\d+), column (\d+)")
_RAGGED = re.compile(r"the number of columns changed from (\d+) to (\d+) at row (\d+)")
# Significant digits tried for each value; 9 always round-trips a float32.
_DIGITS = (6, 7, 8)
_MAX_DIGITS = 9


def float32_digits(values: np.ndarray) -> np.ndarray:
    """Return, per float32 value, the fewest significant digits (6..9) that round-trip.

    A value written with ``"%.{p}g"`` and read back by parsing to float64 and
    casting to float32 (what every reader here does) gives the same float32
    exactly. The candidate decimal for ``p`` digits is ``round(v * 10**k) / 10**k``,
    which is exact in float64 when ``0 <= k <= 12`` (the product of a 24-bit
    mantissa and ``5**k`` fits in 53 bits, and ``np.round`` rounds half to even
    like ``%g``); values outside that range use 9 digits.
    """
    v32 = np.asarray(values, dtype=np.float32)
    v = v32.astype(np.float64)
    digits = np.full(v.shape, _MAX_DIGITS, dtype=np.int64)
    mag = np.abs(v)
    regular = np.isfinite(v) & (mag > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        exp10 = np.floor(np.log10(np.where(regular, mag, 1.0)))
        # Correct the rare off-by-one of log10 next to powers of ten.
        exp10 -= np.where(regular & (10.0**exp10 > mag), 1, 0)
        exp10 += np.where(regular & (10.0 ** (exp10 + 1) <= mag), 1, 0)
        done = ~regular
        digits[done] = 1  # zeros, NaN and inf print the same at any precision
        for p in _DIGITS:
            k = p - 1 - exp10
            usable = ~done & (k >= 0) & (k <= 12)
            scale = 10.0 ** np.where(usable, k, 0)
            candidate = (np.round(v * scale) / scale).astype(np.float32)
            ok = usable & (candidate == v32)
            digits[ok] = p
            done |= ok
    return digits


def format_rows(values: np.ndarray, sep: str) -> str:
    """Format a 2-D float32 array as text rows, each value in its shortest exact form.

    Every value reads back as the identical float32 (see :func:`float32_digits`);
    one ``%`` formatting call does the whole table, without a loop over rows.
    """
    table = np.asarray(values, dtype=np.float32)
    if table.ndim != 2:
        raise ValueError("format_rows expects a 2-D array")
    rows, cols = table.shape
    if rows == 0:
        return ""
    digits = float32_digits(table)
    args: list[float | int] = [0] * (2 * table.size)
    args[0::2] = digits.ravel().tolist()
    args[1::2] = table.astype(np.float64).ravel().tolist()
    row_format = sep.join(["%.*g"] * cols) + "\n"
    return (row_format * rows) % tuple(args)


def parse_rows(
    path: Path,
    text: str,
    delimiter: str | None,
    usecols: tuple[int, ...] | None,
    what: str,
) -> np.ndarray:
    """Parse numeric rows with numpy's C parser; raise CloudFormatError naming ``path``.

    ``what`` says where the rows are (for messages), e.g. "data after the header".
    Blank lines are skipped. Returns float64 of shape (rows, columns).
    """
    if not text.strip():
        width = len(usecols) if usecols is not None else 0
        return np.empty((0, width), dtype=np.float64)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            table = np.loadtxt(
                io.StringIO(text),
                dtype=np.float64,
                delimiter=delimiter,
                usecols=usecols,
                comments=None,
                ndmin=2,
            )
    except (ValueError, UserWarning) as err:
        raise CloudFormatError(f"{path}: malformed {what}: {_explain(str(err))}") from err
    return table


def _explain(message: str) -> str:
    """Restate numpy's loadtxt errors with 1-based data-row numbers (blank lines not counted)."""
    bad_value = _BAD_VALUE.match(message)
    if bad_value:
        text, row, column = bad_value.groups()
        return f"cannot read {text} as a number (data row {int(row) + 1}, column {column})"
    ragged = _RAGGED.match(message)
    if ragged:
        before, after, row = ragged.groups()
        return f"data row {row} has {after} values, the rows before it have {before}"
    return message
