"""The results report of a reproduction: ``report.md``, ``results.json``,
``results.csv`` and the figures under ``figures/``.

Our numbers are read from the experiments' evaluations; the paper's are quoted from
:mod:`vinelpr.experiments.paper`, always in their own labelled columns.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.experiments.catalog import ExperimentResult
from vinelpr.experiments.tables import ResultTable, ValueTable
from vinelpr.experiments.workspace import slug
from vinelpr.utils import atomic_write_text
from vinelpr.viz.heatmap import plot_heatmaps
from vinelpr.viz.recall import plot_recall_curves

__all__ = ["format_result_table", "write_report"]

CSV_COLUMNS = [
    "experiment",
    "table",
    "row",
    "column",
    "recall_at_1",
    "recall_at_1pct",
    "num_queries",
    "reranked",
    "paper_recall_at_1",
    "paper_recall_at_1pct",
    "source",
]


def _pair(a: float | None, b: float | None) -> str:
    def one(v: float | None) -> str:
        return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"

    if (a is None or not math.isfinite(a)) and (b is None or not math.isfinite(b)):
        return "-"
    return f"{one(a)} / {one(b)}"


def _linked(text: str, cell: Any, base: Path | None) -> str:
    """``text`` as a markdown link to the cell's per-query CSV (relative to ``base``)."""
    if base is None or text == "-":
        return text
    source = Path(cell.to_dict(base)["source"]).as_posix()
    return f"[{text}]({source})"


def format_result_table(
    table: ResultTable, markdown: bool = True, link_base: Path | None = None
) -> str:
    """The table with ``ours R@1 / R@1%`` and ``paper R@1 / R@1%`` per column (markdown,
    or aligned plain text with ``markdown=False``). With ``link_base`` (markdown), each
    measured cell links to the per-query CSV it was computed from, relative to it."""
    has_paper = any(c.paper_recall_at_1 is not None for c in table.cells.values())
    header = [table.row_header]
    for column in table.columns:
        header.append(f"{column} (ours)")
        if has_paper:
            header.append(f"{column} (paper)")
    lines = [header]
    for row in table.rows:
        line = [row]
        for column in table.columns:
            cell = table.cells.get((row, column))
            ours = _pair(cell.recall_at_1, cell.recall_at_1pct) if cell else "-"
            line.append(_linked(ours, cell, link_base if markdown else None))
            if has_paper:
                paper = _pair(cell.paper_recall_at_1, cell.paper_recall_at_1pct) if cell else "-"
                line.append(paper)
        lines.append(line)
    if markdown:
        out = ["| " + " | ".join(lines[0]) + " |", "|" + "---|" * len(lines[0])]
        out += ["| " + " | ".join(line) + " |" for line in lines[1:]]
        return "\n".join(out)
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(line, widths, strict=True)).rstrip()
        for line in lines
    )


def _value_text(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def _format_value_table(table: ValueTable) -> str:
    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    for row in table.rows:
        lines.append("| " + " | ".join(_value_text(row.get(c)) for c in table.columns) + " |")
    return "\n".join(lines)


def _csv_rows(result: ExperimentResult, base: Path) -> list[list[Any]]:
    rows = []
    for table in result.tables:
        if not isinstance(table, ResultTable):
            continue
        for (row, column), cell in table.cells.items():
            data = cell.to_dict(base)
            rows.append(
                [result.spec.name, table.key, row, column] + [data[k] for k in CSV_COLUMNS[4:]]
            )
    return rows


def _figures(result: ExperimentResult, folder: Path) -> list[tuple[str, str]]:
    """Draw (or copy) the experiment's figures into ``folder``; (relative path, caption)."""
    name = slug(result.spec.name)
    out: list[tuple[str, str]] = []
    for key, curve_set in result.curves.items():
        usable = [c for c in curve_set.curves if len(c.values) and np.isfinite(c.array()).any()]
        if usable:
            target = folder / f"{name}_{slug(key)}.png"
            path = plot_recall_curves(usable, target, title=curve_set.title)
            out.append((path.name, curve_set.caption))
    for key in result.heatmaps:
        table = next(t for t in result.tables if isinstance(t, ResultTable) and t.key == key)
        rows, columns = table.rows, table.columns
        panels = []
        for metric, attr in (("R@1", "recall_at_1"), ("R@1%", "recall_at_1pct")):
            values = np.full((len(rows), len(columns)), np.nan)
            for i, r in enumerate(rows):
                for j, c in enumerate(columns):
                    if (r, c) in table.cells:
                        values[i, j] = getattr(table.cells[(r, c)], attr)
            panels.append((metric, values))
        path = plot_heatmaps(panels, rows, columns, folder / f"{name}_{slug(key)}.png", "A", "B")
        out.append((path.name, table.title))
    for figure in result.figures:
        target = folder / f"{name}_{figure.path.name}"
        shutil.copyfile(figure.path, target)
        out.append((target.name, figure.caption))
    for source, caption in result.sources:
        for picture in sorted(source.glob("trajectory_*.png"))[:3]:
            target = folder / f"{name}_{slug(source.name)}_{picture.name}"
            shutil.copyfile(picture, target)
            pair = picture.stem.removeprefix("trajectory_").replace("_", " ")
            out.append(
                (
                    target.name,
                    f"Top-1 matches of the {pair} queries, {caption} (green: correct, red: "
                    "wrong, with a line to the place retrieved; grey: database)",
                )
            )
    return out


def write_report(
    results: Sequence[ExperimentResult],
    out: Path,
    *,
    title: str,
    context: dict[str, str],
) -> Path:
    """Write ``report.md``, ``results.json`` and ``results.csv`` (plus ``figures/``) into
    ``out`` and return the report's path. ``context`` lines (command, commit, machine,
    data origin, run time) are printed at the top."""
    out.mkdir(parents=True, exist_ok=True)
    figures_dir = out / "figures"
    figures_dir.mkdir(exist_ok=True)
    lines = [f"# {title}", ""]
    lines += [f"- **{key}:** {value}" for key, value in context.items()]
    lines += [
        "",
        "Cells read `R@1 / R@1%` (percent). *ours* columns are measured by this run; "
        "*paper* columns quote the MinkUNeXt-VINE++ paper (TEMPO-VINE / BLT) and are never "
        "computed. Every measured cell links to the per-query CSV it was computed from "
        "(also in `results.csv`, column `source`).",
        "",
    ]
    csv_rows: list[list[Any]] = []
    document: dict[str, Any] = {"context": context, "experiments": []}
    for result in results:
        spec = result.spec
        lines += [f"## {spec.title}", ""]
        if spec.description:
            lines += [spec.description, ""]
        for table in result.tables:
            lines += [f"**{table.title}**", ""]
            if isinstance(table, ResultTable):
                lines.append(format_result_table(table, link_base=out))
            else:
                lines.append(_format_value_table(table))
            lines += [""] + [f"_{note}_" for note in table.notes] + [""]
        if result.claims:
            lines += ["Checked against the paper's claims (our numbers):", ""]
            lines += [f"- {claim}" for claim in result.claims] + [""]
        for path, caption in _figures(result, figures_dir):
            lines += [f"![{caption}](figures/{path})", "", f"_{caption}_", ""]
        csv_rows += _csv_rows(result, out)
        document["experiments"].append(
            {
                "name": spec.name,
                "kind": spec.kind,
                "title": spec.title,
                "tables": [t.to_dict(out) for t in result.tables],
                "claims": result.claims,
            }
        )
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    writer.writerows(csv_rows)
    atomic_write_text(out / "results.csv", buffer.getvalue())
    atomic_write_text(out / "results.json", json.dumps(document, indent=2) + "\n")
    return atomic_write_text(out / "report.md", "\n".join(lines).rstrip() + "\n")
