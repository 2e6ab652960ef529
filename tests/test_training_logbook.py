"""Metrics files and learning curves written beside a run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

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


def test_kept_epoch_is_the_first_best_validation_epoch_as_the_trainer_keeps_it() -> None:
    from vinelpr.training.logbook import kept_epoch

    rows = [
        {"epoch": 0, "val_recall_at_1": 54.72},
        {"epoch": 1, "loss": 1.3, "val_recall_at_1": 61.80},
        {"epoch": 2, "loss": 1.1, "val_recall_at_1": 61.80},  # a tie keeps the earlier
        {"epoch": 3, "loss": 0.9, "val_recall_at_1": 49.87},
    ]
    kept = kept_epoch(rows)
    assert (kept.epoch, kept.epochs_trained, kept.value, kept.last_value) == (1, 3, 61.80, 49.87)
    assert kept.describe() == (
        "kept epoch 1 of 3: highest validation R@1 (61.80 %; last epoch 49.87 %; untrained 54.72 %)"
    )
    best_last = kept_epoch([*rows[:3], {"epoch": 3, "val_recall_at_1pct": 70.0,
                                        "val_recall_at_1": 62.0}], "recall_at_1pct")  # fmt: skip
    assert best_last.describe() == "kept epoch 3 of 3: highest validation R@1% (70.00 %)"
    unvalidated = kept_epoch([{"epoch": 1, "loss": 2.0}, {"epoch": 2, "loss": 1.0}])
    assert unvalidated.describe() == "kept epoch 2 of 2 (the last; no validation)"
    with pytest.raises(ValueError, match="no trained epoch"):
        kept_epoch([{"epoch": 0, "val_recall_at_1": 10.0}])
