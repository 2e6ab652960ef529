"""Maps of query trajectories: where the top-1 retrieved place (or the localisation
estimate) is correct, and where it points instead.

Axes are in metres east and north of a named origin, the south-west corner of what
is drawn (its UTM easting and northing and zone in the axis labels); the limits are
the data's bounds with a small margin, at equal aspect.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vinelpr.utils import atomic_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from vinelpr.retrieval.results import PairEvaluation

__all__ = ["MapFrame", "map_frame", "plot_pair_trajectory", "plot_trajectory_matches"]

CORRECT_COLOUR = "#2ca02c"
WRONG_COLOUR = "#d62728"
SKIPPED_COLOUR = "#7f7f7f"
DATABASE_COLOUR = "#c7c7c7"
ESTIMATE_COLOUR = "#222222"
LINK_COLOUR = "#555555"
#: the widest a map may be relative to its height (and the reverse); a thinner strip
#: of data is widened about its centre so the map stays readable
MAX_ASPECT = 3.0


@dataclass(frozen=True)
class MapFrame:
    """The frame of a map: ``origin`` (easting, northing) subtracted from every
    position, the axis limits ``xlim``/``ylim`` (metres from the origin) and ``zone``
    (UTM zone such as ``"32N"``; "" where unknown or local)."""

    origin: tuple[float, float]
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    zone: str = ""

    def labels(self) -> tuple[str, str]:
        """Axis labels naming the origin: metres east and north of it (and the zone)."""
        east, north = self.origin
        zone = f", UTM {self.zone}" if self.zone else ""
        return (
            f"metres east of E {east:,.0f} m (south-west corner{zone})",
            f"metres north of N {north:,.0f} m (south-west corner{zone})",
        )


def map_frame(
    *positions: np.ndarray | None, zone: str = "", margin: float = 0.04, min_margin: float = 2.0
) -> MapFrame:
    """The frame holding every finite (N, 2) position: origin the south-west corner
    (floored to whole metres), limits the bounds widened by ``margin`` of the larger
    side (at least ``min_margin`` metres) and, for a thin strip, to :data:`MAX_ASPECT`."""
    stacked = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in positions if p is not None]
    points = np.concatenate(stacked) if stacked else np.zeros((0, 2))
    points = points[np.all(np.isfinite(points), axis=1)]
    if not len(points):
        return MapFrame((0.0, 0.0), (-1.0, 1.0), (-1.0, 1.0), zone)
    origin = np.floor(points.min(axis=0))
    low, high = points.min(axis=0) - origin, points.max(axis=0) - origin
    span = high - low
    pad = max(min_margin, margin * float(span.max()))
    low, high = low - pad, high + pad
    size = high - low
    for wide, narrow in ((0, 1), (1, 0)):
        if size[wide] > MAX_ASPECT * size[narrow]:
            grow = (size[wide] / MAX_ASPECT - size[narrow]) / 2.0
            low[narrow], high[narrow] = low[narrow] - grow, high[narrow] + grow
    return MapFrame(
        (float(origin[0]), float(origin[1])),
        (float(low[0]), float(high[0])),
        (float(low[1]), float(high[1])),
        zone,
    )


def _figure_size(frame: MapFrame, longest: float = 7.0) -> tuple[float, float]:
    """Figure inches: the map's longer side ``longest`` inches, plus room for title,
    axis labels and the legend below."""
    width = frame.xlim[1] - frame.xlim[0]
    height = frame.ylim[1] - frame.ylim[0]
    scale = longest / max(width, height)
    return max(6.5, width * scale + 1.3), height * scale + 2.4


def _trajectory_figure(
    query_xy: np.ndarray,
    correct: np.ndarray,
    *,
    evaluated: np.ndarray | None = None,
    database_xy: np.ndarray | None = None,
    top1_xy: np.ndarray | None = None,
    estimate_xy: np.ndarray | None = None,
    zone: str = "",
    title: str = "top-1 retrieval along the query trajectory",
    score: str = "Recall@1",
) -> Figure:
    """The map figure of :func:`plot_trajectory_matches` (also for tests)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    xy = np.asarray(query_xy, dtype=np.float64).reshape(-1, 2)
    good = np.asarray(correct, dtype=bool).reshape(-1)
    used = np.ones(len(xy), bool) if evaluated is None else np.asarray(evaluated, bool)
    db = None if database_xy is None else np.asarray(database_xy, dtype=np.float64).reshape(-1, 2)
    est = None if estimate_xy is None else np.asarray(estimate_xy, dtype=np.float64).reshape(-1, 2)
    wrong = used & ~good
    hits = used & good
    links: tuple[np.ndarray, np.ndarray] | None = None
    if est is not None:
        links = (xy, est)
    elif top1_xy is not None:
        top1 = np.asarray(top1_xy, dtype=np.float64).reshape(-1, 2)
        links = (xy[wrong], top1[wrong])
    frame = map_frame(db, xy, None if links is None else links[1], zone=zone)
    origin = np.asarray(frame.origin)

    size = _figure_size(frame)
    figure, axes = plt.subplots(figsize=size, constrained_layout=True)
    if db is not None and len(db):
        axes.scatter(
            *(db - origin).T, s=5, c=DATABASE_COLOUR, linewidths=0, zorder=1,
            label=f"{'map' if est is not None else 'database'} scan ({len(db)})",
        )  # fmt: skip
    if links is not None:
        starts, ends = links
        finite = np.all(np.isfinite(starts), axis=1) & np.all(np.isfinite(ends), axis=1)
        segments = np.stack([starts[finite] - origin, ends[finite] - origin], axis=1)
        if len(segments):
            if est is not None:
                colour, alpha, name = LINK_COLOUR, 0.55, "GPS position to its estimate"
            else:
                colour, alpha, name = WRONG_COLOUR, 0.45, "wrong query to the place retrieved"
            axes.add_collection(
                LineCollection(
                    segments, colors=colour, alpha=alpha, linewidths=0.8, zorder=2,
                    label=f"line: {name} ({len(segments)})",
                )
            )  # fmt: skip
    noun, plural = ("GPS position", "scans") if est is not None else ("query", "queries")
    what = "estimate" if est is not None else "top-1"
    for mask, colour, name in (
        (~used, SKIPPED_COLOUR, f"{noun}, no true match in the map"),
        (wrong, WRONG_COLOUR, f"{noun}, {what} wrong"),
        (hits, CORRECT_COLOUR, f"{noun}, {what} correct"),
    ):
        if mask.any():
            axes.scatter(
                *(xy[mask] - origin).T, s=14, c=colour, linewidths=0, zorder=3,
                label=f"{name}: {int(mask.sum())}",
            )  # fmt: skip
    if est is not None:
        shown = np.all(np.isfinite(est), axis=1)
        if shown.any():
            axes.scatter(
                *(est[shown] - origin).T, s=22, marker="x", c=ESTIMATE_COLOUR, linewidths=0.9,
                zorder=4, label=f"estimated position: {int(shown.sum())}",
            )  # fmt: skip
    xlabel, ylabel = frame.labels()
    axes.set(xlabel=xlabel, ylabel=ylabel, xlim=frame.xlim, ylim=frame.ylim)
    axes.set_aspect("equal", adjustable="box")
    axes.grid(True, alpha=0.25)
    share = 100.0 * hits.sum() / used.sum() if used.any() else float("nan")
    heading = f"{title}\n{score} {share:.1f}% of {int(used.sum())} {plural} with a true match"
    columns = int(size[0] * 72 / (11 * 0.55))  # characters of an 11 pt title line
    axes.set_title("\n".join(textwrap.fill(line, columns) for line in heading.splitlines()))
    figure.legend(loc="outside lower center", ncol=2, fontsize=8, markerscale=1.5, frameon=False)
    return figure


def plot_trajectory_matches(
    query_xy: np.ndarray,
    correct: np.ndarray,
    path: str | Path,
    *,
    evaluated: np.ndarray | None = None,
    database_xy: np.ndarray | None = None,
    top1_xy: np.ndarray | None = None,
    estimate_xy: np.ndarray | None = None,
    zone: str = "",
    title: str = "top-1 retrieval along the query trajectory",
    score: str = "Recall@1",
) -> Path:
    """Save a map of the queries, green where the top-1 is a true match, red where not,
    grey where the query has no true match (skipped); the database is drawn faintly.

    With ``top1_xy``, wrong queries are joined to the place retrieved; with
    ``estimate_xy`` (localisation), every estimate is drawn and joined to its true
    position. ``zone`` (UTM) is named in the axis labels; ``score`` names the share
    of correct evaluated queries in the title.
    """
    import matplotlib.pyplot as plt

    figure = _trajectory_figure(
        query_xy, correct, evaluated=evaluated, database_xy=database_xy, top1_xy=top1_xy,
        estimate_xy=estimate_xy, zone=zone, title=title, score=score,
    )  # fmt: skip
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=120, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target


def plot_pair_trajectory(
    pair: PairEvaluation, path: str | Path, reranked: bool | None = None, zone: str = ""
) -> Path:
    """Trajectory map of one evaluated pair (re-ranked top-1 when available, by default)."""
    use = pair.reranked if (reranked is None or reranked) and pair.reranked else pair.baseline
    top1 = use.ids[:, 0] if use.ids.shape[1] else np.full(len(pair.queries), -1)
    top1_xy = np.full((len(top1), 2), np.nan)
    found = top1 >= 0
    top1_xy[found] = pair.database.positions[top1[found]]
    label = (
        "after re-ranking" if use is pair.reranked and pair.reranked is not None else "retrieval"
    )
    return plot_trajectory_matches(
        pair.queries.positions,
        use.first_rank == 0,
        path,
        evaluated=use.evaluated,
        database_xy=pair.database.positions,
        top1_xy=top1_xy,
        zone=zone,
        title=f"{pair.name}: top-1 {label}, {len(pair.queries)} queries vs "
        f"{len(pair.database)} database scans",
    )
