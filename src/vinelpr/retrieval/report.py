"""Writing an evaluation's files: JSON summary, per-query CSV, recall curves, maps."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from vinelpr.retrieval.results import EvaluationResult
from vinelpr.utils import atomic_write_text
from vinelpr.viz.recall import plot_evaluation_recall
from vinelpr.viz.trajectory import plot_pair_trajectory

__all__ = ["manifest_zone", "save_evaluation"]


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "pair"


def manifest_zone(manifest: Any) -> str:
    """The one UTM zone of a manifest's scans; "" for local coordinates or several zones."""
    zones = [str(z) for z in manifest.unique("zone").tolist() if z]
    return zones[0] if len(zones) == 1 else ""


def save_evaluation(
    result: EvaluationResult,
    out_dir: str | os.PathLike[str],
    plots: bool = True,
    *,
    zone: str = "",
    sensor: str = "",
    subject: str = "",
) -> dict[str, Path]:
    """Write ``evaluation.json``, ``per_query.csv``, ``table.txt`` (the table `vinelpr
    evaluate` prints) and (with ``plots``) ``recall.png`` and one ``trajectory_<pair>.png``
    per pair into ``out_dir``; returns name -> path.

    ``zone`` (UTM) is named on the maps, ``sensor`` colours the mean recall curves and
    ``subject`` (model and data) heads the recall plot."""
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    written = {
        "json": result.to_json(folder / "evaluation.json"),
        "csv": result.to_csv(folder / "per_query.csv"),
        "table": atomic_write_text(folder / "table.txt", result.table() + "\n"),
    }
    if plots:
        written["recall"] = plot_evaluation_recall(
            result, folder / "recall.png", sensor=sensor, subject=subject
        )
        seen: set[str] = set()
        for pair in result.pairs:
            slug = _slug(pair.name)
            while slug in seen:
                slug += "_"
            seen.add(slug)
            written[f"trajectory:{pair.name}"] = plot_pair_trajectory(
                pair, folder / f"trajectory_{slug}.png", zone=zone
            )
    return written
