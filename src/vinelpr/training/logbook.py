"""Per-epoch metrics: ``metrics.csv`` and ``metrics.json`` in the run folder (rewritten
atomically from the whole history after every epoch, so a resumed run stays
consistent), and TensorBoard scalars when ``tensorboard`` is installed."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vinelpr.utils import atomic_write_text

__all__ = ["MetricsLog"]


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class MetricsLog:
    """Writes the metrics history of a run; ``tensorboard=True`` adds event files under
    ``<run>/tensorboard`` when the package is importable."""

    def __init__(self, run_dir: Path, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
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
