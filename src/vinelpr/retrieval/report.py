"""Writing an evaluation's files: JSON summary, per-query CSV, recall curves, maps."""

from __future__ import annotations

import os
import re
from pathlib import Path

from vinelpr.retrieval.results import EvaluationResult
from vinelpr.utils import atomic_write_text

__all__ = ["save_evaluation"]


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "pair"


def save_evaluation(
    result: EvaluationResult, out_dir: str | os.PathLike[str], plots: bool = True
) -> dict[str, Path]:
    """Write ``evaluation.json``, ``per_query.csv``, ``table.txt`` (the table `vinelpr
    evaluate` prints) and (with ``plots``) ``recall.png`` and one ``trajectory_<pair>.png``
    per pair into ``out_dir``; returns name -> path."""
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    written = {
        "json": result.to_json(folder / "evaluation.json"),
        "csv": result.to_csv(folder / "per_query.csv"),
        "table": atomic_write_text(folder / "table.txt", result.table() + "\n"),
    }
    if plots:
        from vinelpr.viz.recall import plot_evaluation_recall
        from vinelpr.viz.trajectory import plot_pair_trajectory

        written["recall"] = plot_evaluation_recall(result, folder / "recall.png")
        seen: set[str] = set()
        for pair in result.pairs:
            slug = _slug(pair.name)
            while slug in seen:
                slug += "_"
            seen.add(slug)
            written[f"trajectory:{pair.name}"] = plot_pair_trajectory(
                pair, folder / f"trajectory_{slug}.png"
            )
    return written
