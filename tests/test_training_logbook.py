"""Metrics files and learning curves written beside a run."""

from __future__ import annotations

import json
from pathlib import Path

from vinelpr.training.logbook import CURVES_FILE, MetricsLog, plot_learning_curves


def test_metrics_log_writes_csv_json_and_learning_curves(tmp_path: Path) -> None:
    history = [
        {"epoch": 0, "val_recall_at_1": 20.0, "val_recall_at_1pct": 30.0},
        {"epoch": 1, "loss": 0.8, "val_recall_at_1": 40.0, "val_recall_at_1pct": 55.0},
        {"epoch": 2, "loss": 0.6, "val_recall_at_1": float("nan")},
    ]
    log = MetricsLog(tmp_path, tensorboard=False)
    log.write(history)
    log.close()
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == "epoch,val_recall_at_1,val_recall_at_1pct,loss"
    assert lines[3] == "2,,,0.6"
    assert json.loads((tmp_path / "metrics.json").read_text())[2]["val_recall_at_1"] is None
    png = (tmp_path / CURVES_FILE).read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 2000


def test_nothing_to_plot_writes_nothing(tmp_path: Path) -> None:
    assert plot_learning_curves([{"epoch": 1}], tmp_path / "x.png") is None
    assert not (tmp_path / "x.png").exists()
