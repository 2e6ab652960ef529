"""Result tables of the experiments: our measured cells beside the paper's quoted ones."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Cell", "Figure", "ResultTable", "ValueTable"]


@dataclass(frozen=True)
class Cell:
    """One measured (R@1, R@1%) result, where it came from, and the paper's figures
    for the same cell when the paper reports them (quoted, never computed)."""

    recall_at_1: float
    recall_at_1pct: float
    num_queries: int
    source: Path
    reranked: bool = False
    paper_recall_at_1: float | None = None
    paper_recall_at_1pct: float | None = None

    def to_dict(self, base: Path | None = None) -> dict[str, Any]:
        """JSON-able form (``source`` relative to ``base``)."""
        source = Path(os.path.relpath(self.source, base)) if base else self.source
        return {
            "recall_at_1": _finite(self.recall_at_1),
            "recall_at_1pct": _finite(self.recall_at_1pct),
            "num_queries": self.num_queries,
            "reranked": self.reranked,
            "source": str(source),
            "paper_recall_at_1": self.paper_recall_at_1,
            "paper_recall_at_1pct": self.paper_recall_at_1pct,
        }


def _finite(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), 4)


@dataclass
class ResultTable:
    """Rows x columns of :class:`Cell` (missing combinations are absent)."""

    key: str
    title: str
    row_header: str
    columns: list[str]
    cells: dict[tuple[str, str], Cell] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def rows(self) -> list[str]:
        """Row labels in insertion order."""
        return list(dict.fromkeys(row for row, _ in self.cells))

    def add(self, row: str, column: str, cell: Cell) -> None:
        """Set one cell."""
        if column not in self.columns:
            self.columns.append(column)
        self.cells[(row, column)] = cell

    def to_dict(self, base: Path | None = None) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "key": self.key,
            "title": self.title,
            "row_header": self.row_header,
            "columns": self.columns,
            "rows": [
                {"row": row, "column": col, **cell.to_dict(base)}
                for (row, col), cell in self.cells.items()
            ],
            "notes": self.notes,
        }


@dataclass
class ValueTable:
    """A plain table of measured values (e.g. the compute cost), with optional quoted
    paper columns named in ``paper_columns``."""

    key: str
    title: str
    columns: list[str]
    rows: list[dict[str, Any]] = field(default_factory=list)
    paper_columns: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self, base: Path | None = None) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "key": self.key,
            "title": self.title,
            "columns": self.columns,
            "paper_columns": self.paper_columns,
            "rows": self.rows,
            "notes": self.notes,
        }


@dataclass(frozen=True)
class Figure:
    """A picture of the report: its file (inside the report folder) and caption."""

    path: Path
    caption: str
