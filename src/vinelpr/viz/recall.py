"""Recall@N curves, with and without re-ranking.

Every curve says what it shows: its sensor picks the colour (the same in every
figure) and its re-ranking setting the line style (no re-ranking solid, each head
input set its own dashes). The y axis is fitted to the data and its range is
written in the axis label.
"""

from __future__ import annotations

import math
import textwrap
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vinelpr.utils import atomic_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from vinelpr.retrieval.results import EvaluationResult

__all__ = [
    "NO_RERANK",
    "RERANK_DASHES",
    "SENSOR_COLOURS",
    "RecallCurve",
    "curve_style",
    "evaluation_curves",
    "evaluation_recall_curves",
    "plot_evaluation_recall",
    "plot_recall_curves",
    "recall_ylim",
    "rerank_key",
]

#: the re-ranking setting of a curve without re-ranking
NO_RERANK = "none"
#: one colour per sensor configuration, shared by every figure (and by the fusion
#: pictures: Livox blue, Velodyne red)
SENSOR_COLOURS: dict[str, str] = {
    "livox": "#1f77b4",
    "velodyne": "#d62728",
    "fused": "#2ca02c",
    "ouster": "#9467bd",
}
#: colours of curves of other sensors or of none (per-pair curves, plain mappings)
OTHER_COLOURS = ("#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
#: one line style per re-ranking setting, keyed by :func:`rerank_key`
RERANK_DASHES: dict[str, Any] = {
    NO_RERANK: "solid",
    "q, d": (0, (6, 2)),
    "q, d, q*d": (0, (8, 2, 1.5, 2)),
    "q, d, q-d": (0, (1.5, 1.5)),
    "q, d, q*d, q-d": (0, (8, 2, 1.5, 2, 1.5, 2)),
}
OTHER_DASHES: tuple[Any, ...] = ((0, (3, 3)), (0, (12, 3)), (0, (4, 1, 1, 1)))
_INPUT_ORDER = ("q", "d", "q*d", "q-d")
_METHOD_MARKERS = ("o", "s", "^", "D", "v", "P")


def rerank_key(rerank: str | Sequence[str] | None) -> str:
    """Canonical name of a re-ranking setting: ``"none"`` without re-ranking, else the
    head's input set in a fixed order (``"d, q-d, q"`` -> ``"q, d, q-d"``)."""
    if rerank is None:
        return NO_RERANK
    parts = [p.strip() for p in rerank.split(",")] if isinstance(rerank, str) else list(rerank)
    parts = [p for p in parts if p]
    if not parts or parts == [NO_RERANK]:
        return NO_RERANK
    known = [p for p in _INPUT_ORDER if p in parts]
    return ", ".join(known + sorted(p for p in parts if p not in _INPUT_ORDER))


def _stable_pick(name: str, choices: Sequence[Any]) -> Any:
    return choices[zlib.crc32(name.encode("utf-8")) % len(choices)]


def curve_style(sensor: str = "", rerank: str | Sequence[str] | None = NO_RERANK) -> dict[str, Any]:
    """Matplotlib line keywords of a curve: ``color`` from the sensor, ``linestyle``
    from the re-ranking setting; both the same for the same input in every figure."""
    colour = SENSOR_COLOURS.get(sensor.lower()) if sensor else "#333333"
    key = rerank_key(rerank)
    dashes = RERANK_DASHES.get(key)
    return {
        "color": colour or _stable_pick(sensor.lower(), OTHER_COLOURS),
        "linestyle": dashes if dashes is not None else _stable_pick(key, OTHER_DASHES),
    }


@dataclass(frozen=True)
class RecallCurve:
    """One Recall@N curve (percent, N = 1..len) and what it shows.

    ``sensor`` picks the colour, ``rerank`` (``"none"`` or the head's input set, e.g.
    ``"q, d"``) the line style; ``method`` is named in the legend and, when a figure
    holds several methods, marked. ``label`` replaces the built legend text; ``thin``
    curves (e.g. per-pair curves behind their mean) are drawn thin without markers.
    """

    values: Sequence[float] | np.ndarray
    sensor: str = ""
    rerank: str = NO_RERANK
    method: str = ""
    label: str = ""
    thin: bool = False

    def array(self) -> np.ndarray:
        """The values as a float array."""
        return np.asarray(self.values, dtype=np.float64).reshape(-1)

    def describe(self) -> str:
        """Legend text: the label, or method, sensor and re-ranking setting; with R@1."""
        if self.label:
            text = self.label
        else:
            setting = "no re-ranking" if rerank_key(self.rerank) == NO_RERANK else (
                f"re-ranked ({self.rerank})"
            )  # fmt: skip
            text = ", ".join(p for p in (self.method, self.sensor, setting) if p)
        first = self.array()[:1]
        if len(first) and np.isfinite(first[0]) and not self.thin:
            text += f" (R@1 {first[0]:.1f}%)"
        return text


def recall_ylim(
    curves: Iterable[Sequence[float] | np.ndarray], pad: float = 2.0, step: float = 2.0
) -> tuple[float, float]:
    """A y range (percent) holding every finite value with a margin: the data range
    widened by ``max(pad, 4 % of it)``, rounded out to multiples of ``step`` and
    clipped to 0-100; at least 10 points tall. (0, 100) without finite data."""
    values = [np.asarray(c, dtype=np.float64).reshape(-1) for c in curves]
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.zeros(0)
    if not len(finite):
        return 0.0, 100.0
    low, high = float(finite.min()), float(finite.max())
    margin = max(pad, 0.04 * (high - low))
    bottom = max(0.0, step * math.floor((low - margin) / step))
    top = min(100.0, step * math.ceil((high + margin) / step))
    while top - bottom < 10.0:
        bottom, top = max(0.0, bottom - step), min(100.0, top + step)
    return bottom, top


def _as_curves(
    curves: Mapping[str, Sequence[float] | np.ndarray] | Sequence[RecallCurve],
    dashed: Sequence[str],
) -> list[RecallCurve]:
    if isinstance(curves, Mapping):
        return [RecallCurve(v, label=k, thin=k in dashed) for k, v in curves.items()]
    return list(curves)


def _wrap(title: str, width: int = 84) -> str:
    return "\n".join(textwrap.fill(line, width) for line in title.splitlines() or [""])


def _recall_figure(
    curves: Sequence[RecallCurve], title: str, colour_by_order: bool = False
) -> Figure:
    """The Recall@N figure (for :func:`plot_recall_curves` and tests). Curves without a
    sensor are dark grey, or (thin ones, and all with ``colour_by_order``) take the next
    colour of :data:`OTHER_COLOURS`."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7.0, 4.8), constrained_layout=True)
    methods = list(dict.fromkeys(c.method for c in curves if not c.thin))
    longest, others = 1, 0
    for curve in curves:
        values = curve.array()
        longest = max(longest, len(values))
        style = curve_style(curve.sensor, curve.rerank)
        if not curve.sensor and (curve.thin or colour_by_order):
            style["color"] = OTHER_COLOURS[others % len(OTHER_COLOURS)]
            others += 1
        if curve.thin:
            style.update(linewidth=0.9, alpha=0.85)
        elif rerank_key(curve.rerank) == NO_RERANK:
            # wide and pale under the dashed re-ranked curves, which stay readable on top
            # of it even where re-ranking changes nothing
            marker = _METHOD_MARKERS[methods.index(curve.method) % len(_METHOD_MARKERS)]
            style.update(linewidth=3.0, alpha=0.5, marker=marker, markersize=4.5, zorder=2)
        else:
            style.update(linewidth=1.7, zorder=3)
        n = np.arange(1, len(values) + 1)
        axes.plot(n, values, label=curve.describe(), clip_on=False, **style)
    bottom, top = recall_ylim(c.array() for c in curves)
    axes.set_ylim(bottom, top)
    axes.set_xlim(1, longest)
    axes.set_xlabel("N (top-N candidates)")
    full = (bottom, top) == (0.0, 100.0)
    axes.set_ylabel("Recall@N (%)" if full else f"Recall@N (%), y axis {bottom:g}-{top:g} %")
    axes.grid(True, alpha=0.3)
    axes.set_title(_wrap(title), fontsize=10.5)
    if curves:
        axes.legend(loc="best", fontsize=8, handlelength=3.2)
    return figure


def plot_recall_curves(
    curves: Mapping[str, Sequence[float] | np.ndarray] | Sequence[RecallCurve],
    path: str | Path,
    title: str = "Recall@N",
    dashed: Sequence[str] = (),
) -> Path:
    """Save Recall@N (percent, N = 1..len) curves: :class:`RecallCurve` objects, or a
    label -> values mapping (labels in ``dashed`` drawn thin, e.g. per-pair curves
    behind their mean). The y axis is fitted to the data; the label names its range."""
    import matplotlib.pyplot as plt

    by_order = isinstance(curves, Mapping)
    figure = _recall_figure(_as_curves(curves, dashed), title, colour_by_order=by_order)
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=120, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
    return target


def evaluation_recall_curves(
    result: EvaluationResult, per_pair: bool = True, sensor: str = "", rerank: str = ""
) -> list[RecallCurve]:
    """Curves of an evaluation: each pair (thin, plain retrieval), the mean without
    re-ranking and, with a re-ranker, the re-ranked mean (``rerank`` names the head's
    input set; by default the one recorded in ``result.rerank_info``)."""
    curves: list[RecallCurve] = []
    if per_pair and len(result.pairs) > 1:
        for pair in result.pairs:
            base = pair.baseline.result
            label = f"{pair.name} ({base.num_queries} q), no re-ranking"
            curves.append(RecallCurve(base.recall, label=label, thin=True))
    base_mean = result.mean(reranked=False)
    pairs = f"mean of {base_mean.num_pairs} pairs, {base_mean.num_queries} queries"
    curves.append(RecallCurve(base_mean.recall, sensor=sensor, label=f"{pairs}, no re-ranking"))
    if result.reranked:
        inputs = result.rerank_info.get("inputs")
        head = rerank or (", ".join(inputs) if isinstance(inputs, list) and inputs else "")
        text = f"mean, re-ranked top {result.rerank_k}" + (f" by a ({head}) head" if head else "")
        curves.append(
            RecallCurve(
                result.mean(reranked=True).recall,
                sensor=sensor,
                rerank=head or "re-ranked",
                label=text,
            )
        )
    return curves


def evaluation_curves(
    result: EvaluationResult, per_pair: bool = True
) -> tuple[dict[str, np.ndarray], list[str]]:
    """Curves of an evaluation as a label -> values mapping and the labels of the thin
    per-pair curves, for :func:`plot_recall_curves`."""
    curves = evaluation_recall_curves(result, per_pair)
    return {c.label: np.asarray(c.values) for c in curves}, [c.label for c in curves if c.thin]


def plot_evaluation_recall(
    result: EvaluationResult,
    path: str | Path,
    title: str = "",
    *,
    sensor: str = "",
    rerank: str = "",
    subject: str = "",
) -> Path:
    """Save the Recall@N curves of an :class:`EvaluationResult` (``subject`` names the
    model and data in the title; ``sensor`` and ``rerank`` pick colour and dashes, see
    :func:`evaluation_recall_curves`)."""
    curves = evaluation_recall_curves(result, sensor=sensor, rerank=rerank)
    pairs = ", ".join(p.name for p in result.pairs)
    heading = title or (
        f"{subject + ': ' if subject else ''}Recall@N, true match within {result.radius:g} m"
        f"\nper pair ({pairs}) and their mean"
    )
    return plot_recall_curves(curves, path, title=heading)
