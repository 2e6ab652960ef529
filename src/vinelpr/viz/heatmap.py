"""Heatmaps of a square result table (e.g. cross-season Recall@1)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["plot_heatmaps"]


def plot_heatmaps(
    panels: Sequence[tuple[str, np.ndarray]],
    rows: Sequence[str],
    columns: Sequence[str],
    path: str | Path,
    row_label: str = "",
    column_label: str = "",
) -> Path:
    """Save side-by-side heatmaps (one per (title, values) panel, values in percent,
    NaN = not measured) with the value written in every cell."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    width = 4.2 * len(panels)
    figure, axes = plt.subplots(1, len(panels), figsize=(width, 3.8), constrained_layout=True)
    for axis, (title, values) in zip(np.atleast_1d(axes), panels, strict=True):
        data = np.asarray(values, dtype=np.float64)
        image = axis.imshow(data, vmin=0.0, vmax=100.0, cmap="viridis")
        axis.set_xticks(range(len(columns)), [c.replace("_", " ") for c in columns], rotation=20)
        axis.set_yticks(range(len(rows)), [r.replace("_", " ") for r in rows])
        axis.set_xlabel(column_label)
        axis.set_ylabel(row_label)
        axis.set_title(title)
        for (i, j), value in np.ndenumerate(data):
            text = "-" if not np.isfinite(value) else f"{value:.1f}"
            colour = "white" if not np.isfinite(value) or value < 60 else "black"
            axis.text(j, i, text, ha="center", va="center", color=colour)
        figure.colorbar(image, ax=axis, shrink=0.8, label="%")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(target, dpi=110)
    plt.close(figure)
    return target
