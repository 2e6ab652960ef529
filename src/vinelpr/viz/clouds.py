"""Pictures of point clouds: fused clouds coloured by source sensor."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vinelpr.utils import atomic_path

__all__ = ["plot_fused_cloud"]

SOURCE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")


def plot_fused_cloud(
    points: np.ndarray,
    source: np.ndarray,
    path: str | Path,
    names: Sequence[str] = ("Livox (< split)", "Velodyne (>= split)"),
    split_ranges: Sequence[float] = (10.0,),
    extent: float = 40.0,
    title: str = "heterogeneous early fusion",
) -> Path:
    """Save a top view and a side view of a fused cloud, coloured by source sensor."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figure, (top, side) = plt.subplots(
        1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1.0, 1.4]}, constrained_layout=True
    )
    for index in np.unique(source):
        mask = source == index
        label = names[index] if index < len(names) else f"sensor {index}"
        colour = SOURCE_COLOURS[int(index) % len(SOURCE_COLOURS)]
        count = int(mask.sum())
        top.scatter(*points[mask, :2].T, s=0.3, c=colour, label=f"{label}: {count}", linewidths=0)
        side.scatter(points[mask, 0], points[mask, 2], s=0.3, c=colour, linewidths=0)
    angles = np.linspace(0.0, 2.0 * np.pi, 256)
    for radius in split_ranges:
        top.plot(radius * np.cos(angles), radius * np.sin(angles), "k--", linewidth=0.8)
    top.set(xlim=(-extent, extent), ylim=(-extent, extent), xlabel="x (m)", ylabel="y (m)")
    top.set_aspect("equal")
    top.set_title("top view (dashed: split range)")
    top.legend(loc="upper right", markerscale=15, fontsize=8)
    side.set(xlim=(-extent, extent), xlabel="x (m)", ylabel="z (m)")
    side.set_title("side view")
    figure.suptitle(f"{title}: {len(points)} points")
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=110, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target
