"""Per-epoch metrics: ``metrics.csv``, ``metrics.json`` and the learning curves
``learning_curves.png`` (loss and validation Recall@1 per epoch) in the run folder,
rewritten atomically from the whole history after every epoch, so a resumed run stays
consistent; TensorBoard scalars when ``tensorboard`` is installed."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vinelpr.utils import atomic_write_bytes, atomic_write_text

__all__ = ["CURVES_FILE", "KeptEpoch", "MetricsLog", "kept_epoch", "plot_learning_curves"]

CURVES_FILE = "learning_curves.png"


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_METRIC_NAMES = {"recall_at_1": "R@1", "recall_at_1pct": "R@1%"}


@dataclass(frozen=True)
class KeptEpoch:
    """Which epoch a run's ``best.pt`` holds, and why (from its metrics history)."""

    epoch: int
    epochs_trained: int
    metric: str
    value: float | None
    """Validation score of the kept epoch (None without validation)."""
    last_value: float | None
    untrained_value: float | None

    def describe(self) -> str:
        """``kept epoch 1 of 3: highest validation R@1 (61.80 %; last epoch 49.87 %, ...)``."""
        name = _METRIC_NAMES.get(self.metric, self.metric)
        head = f"kept epoch {self.epoch} of {self.epochs_trained}"
        if self.value is None:
            return f"{head} (the last; no validation)"
        scores = [f"{self.value:.2f} %"]
        if self.epoch != self.epochs_trained and self.last_value is not None:
            scores.append(f"last epoch {self.last_value:.2f} %")
        if self.untrained_value is not None:
            scores.append(f"untrained {self.untrained_value:.2f} %")
        return f"{head}: highest validation {name} ({'; '.join(scores)})"


def kept_epoch(rows: Sequence[dict[str, Any]], metric: str = "recall_at_1") -> KeptEpoch:
    """The epoch training kept as best, as the trainer chooses it: the first epoch with the
    highest finite validation ``metric``; the last epoch when nothing was validated."""
    key = f"val_{metric}"

    def score(row: dict[str, Any]) -> float | None:
        value = row.get(key)
        return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None

    trained = [row for row in rows if int(row.get("epoch", 0)) >= 1]
    untrained = next((score(row) for row in rows if int(row.get("epoch", 0)) == 0), None)
    if not trained:
        raise ValueError("the metrics history holds no trained epoch")
    scored = [(value, int(row["epoch"])) for row in trained if (value := score(row)) is not None]
    last_epoch = int(trained[-1]["epoch"])
    if not scored:
        return KeptEpoch(last_epoch, last_epoch, metric, None, None, untrained)
    # the first epoch of the highest score (a later tie does not replace it)
    best_value, best_epoch = max(scored, key=lambda item: (item[0], -item[1]))
    return KeptEpoch(best_epoch, last_epoch, metric, best_value, scored[-1][0], untrained)


class MetricsLog:
    """Writes the metrics history of a run; ``tensorboard=True`` adds event files under
    ``<run>/tensorboard`` when the package is importable; ``metric`` (the early-stop
    metric) marks the kept epoch on the learning curves."""

    def __init__(
        self, run_dir: Path, tensorboard: bool = True, metric: str = "recall_at_1"
    ) -> None:
        self.run_dir = Path(run_dir)
        self.metric = metric
        self._writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # optional dependency
                SummaryWriter = None
            if SummaryWriter is not None:
                self._writer = SummaryWriter(str(self.run_dir / "tensorboard"))

    @property
    def tensorboard(self) -> bool:
        """True when TensorBoard event files are written."""
        return self._writer is not None

    def write(self, history: Sequence[dict[str, Any]]) -> None:
        """Rewrite the CSV and JSON files and log the newest row to TensorBoard."""
        rows = [{k: _clean(v) for k, v in row.items()} for row in history]
        columns: list[str] = []
        for row in rows:
            columns += [k for k in row if k not in columns]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in columns})
        atomic_write_text(self.run_dir / "metrics.csv", buffer.getvalue())
        atomic_write_text(self.run_dir / "metrics.json", json.dumps(rows, indent=1) + "\n")
        plot_learning_curves(
            rows, self.run_dir / CURVES_FILE, title=self.run_dir.name, metric=self.metric
        )
        if self._writer is not None and rows:
            last = rows[-1]
            step = int(last.get("epoch", len(rows)))
            for key, value in last.items():
                if key != "epoch" and isinstance(value, (int, float)):
                    self._writer.add_scalar(key, value, step)
            self._writer.flush()

    def close(self) -> None:
        """Close the TensorBoard writer."""
        if self._writer is not None:
            self._writer.close()


def plot_learning_curves(
    rows: Sequence[dict[str, Any]],
    path: Path,
    title: str = "",
    metric: str = "recall_at_1",
) -> Path | None:
    """Training loss and validation Recall@1 / Recall@1% per epoch as a PNG (written
    atomically), with the epoch ``best.pt`` keeps (best validation ``metric``) marked;
    None when matplotlib is missing or there is nothing to plot."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.figure import Figure
        from matplotlib.ticker import MaxNLocator
    except ImportError:  # optional at run time
        return None

    def series(key: str) -> tuple[list[float], list[float]]:
        points = [(row.get("epoch"), row.get(key)) for row in rows]
        kept = [(float(e), float(v)) for e, v in points if e is not None and v is not None]
        return [e for e, _ in kept], [v for _, v in kept]

    epochs, loss = series("loss")
    if not epochs and not series("val_recall_at_1")[0]:
        return None
    try:
        best: KeptEpoch | None = kept_epoch(rows, metric)
    except ValueError:
        best = None
    figure = Figure(figsize=(7.6, 3.5))
    left, right = figure.subplots(1, 2)
    left.plot(epochs, loss, marker="o", color="tab:blue", label="training loss")
    left.set(xlabel="epoch", ylabel="training loss", title="loss (mean over the epoch)")
    for key, label in (("val_recall_at_1", "R@1"), ("val_recall_at_1pct", "R@1%")):
        x, y = series(key)
        if x:
            right.plot(x, y, marker="o", label=label)
    right.set(
        xlabel="epoch (0: untrained)",
        ylabel="validation recall (%)",
        title="validation zones of the training runs",
    )
    if best is not None:
        for axis in (left, right):
            axis.axvline(
                best.epoch, color="0.35", linestyle="--", linewidth=1.0,
                label=f"kept in best.pt: epoch {best.epoch}",
            )  # fmt: skip
    for axis in (left, right):
        axis.grid(alpha=0.3)
        axis.xaxis.set_major_locator(MaxNLocator(integer=True))
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize=8)
    if title:
        figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90)

    return atomic_write_bytes(Path(path), buffer.getvalue())
