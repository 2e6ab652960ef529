"""Pictures of point clouds: fused clouds coloured by source sensor."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vinelpr.utils import atomic_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_fused_cloud"]

#: source 0 (Livox) blue and 1 (Velodyne) red, as the sensors' recall curves
SOURCE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")


def _source_names(split_ranges: Sequence[float]) -> tuple[str, str]:
    if len(split_ranges) == 1:
        split = f"{split_ranges[0]:g} m"
        return f"Livox (< {split})", f"Velodyne (>= {split})"
    return "Livox (< split)", "Velodyne (>= split)"


def _fused_cloud_figure(
    points: np.ndarray,
    source: np.ndarray,
    names: Sequence[str] | None = None,
    split_ranges: Sequence[float] = (10.0,),
    extent: float = 40.0,
    title: str = "heterogeneous early fusion",
) -> Figure:
    """The figure of :func:`plot_fused_cloud` (also for tests)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    labels = tuple(names) if names is not None else _source_names(split_ranges)
    source = np.asarray(source).reshape(-1)
    figure, (top, side) = plt.subplots(
        1, 2, figsize=(11, 6.0), gridspec_kw={"width_ratios": [1.0, 1.4]}, constrained_layout=True
    )
    total = max(len(points), 1)
    for index in np.unique(source):
        mask = source == index
        label = labels[index] if index < len(labels) else f"sensor {index}"
        colour = SOURCE_COLOURS[int(index) % len(SOURCE_COLOURS)]
        count = int(mask.sum())
        text = f"{label}: {count:,} points ({100.0 * count / total:.0f}%)"
        top.scatter(*points[mask, :2].T, s=0.3, c=colour, label=text, linewidths=0)
        side.scatter(points[mask, 0], points[mask, 2], s=0.3, c=colour, label=text, linewidths=0)
    angles = np.linspace(0.0, 2.0 * np.pi, 256)
    for number, radius in enumerate(split_ranges):
        top.plot(
            radius * np.cos(angles), radius * np.sin(angles), "k--", linewidth=0.8,
            label=f"split range {radius:g} m" if number == 0 else None,
        )  # fmt: skip
    top.set(xlim=(-extent, extent), ylim=(-extent, extent), xlabel="x (m)", ylabel="y (m)")
    top.set_aspect("equal")
    top.set_title("top view")
    side.set(xlim=(-extent, extent), xlabel="x (m)", ylabel="z (m)")
    side.set_title("side view (x-z)")
    for axes in (top, side):
        axes.legend(
            loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2,
            fontsize=8, markerscale=15, frameon=False,
        )  # fmt: skip
    figure.suptitle(f"{title}: {len(points):,} points")
    return figure


def plot_fused_cloud(
    points: np.ndarray,
    source: np.ndarray,
    path: str | Path,
    names: Sequence[str] | None = None,
    split_ranges: Sequence[float] = (10.0,),
    extent: float = 40.0,
    title: str = "heterogeneous early fusion",
) -> Path:
    """Save a top view and a side view of a fused cloud, coloured by source sensor,
    each with a legend of the sources and their point counts (``names`` default to
    Livox inside and Velodyne beyond the split range)."""
    import matplotlib.pyplot as plt

    figure = _fused_cloud_figure(points, source, names, split_ranges, extent, title)
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=110, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target
