"""Learning on the simulator's tiny preset (slow: about a minute on one core)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.config import load_config
from vinelpr.training import TrainingRunConfig, prepare_data, run_training

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny_vineyard(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``tiny`` preset (seed 0), Livox only, with a scan every 2 m instead of 16 m."""
    from vinelpr.sim import get_preset, simulate

    config = get_preset("tiny", seed=0)
    trajectory = config.trajectory.model_copy(update={"scan_spacing_m": 2.0})
    root = tmp_path_factory.mktemp("tiny") / "data"
    simulate(
        config.model_copy(update={"trajectory": trajectory}),
        out=root,
        sensors=["livox"],
        progress=False,
    )
    return root


def test_training_on_the_tiny_preset_beats_untrained_and_random(
    tiny_vineyard: Path, tmp_path: Path
) -> None:
    """Seed 0, 8 epochs of batch 32 at lr 3e-3, 156 training scans, 52 held-out scans in
    two 8 m zones (3 sequences, 50 queries with a true match within 2 m: on a 4-row site
    with rows 2.5 m apart a 5 m radius would count the next row's scans as matches and a
    random ranking would score 70%). Measured validation Recall@1: 6.0 untrained; 28.0,
    30.0, 38.0, 30.0, 34.0, 32.0, 34.0, 32.0 after epochs 1-8; a random ranking scores
    9.5. (Seeds 1 and 2 go from 14.0 to 30.0 and from 22.0 to 28.0: above random by 20
    and 18, above their untrained networks by 16 and only 6.)"""
    overrides = [
        "run.name=tiny",
        f"run.runs_dir={tmp_path}",
        "run.threads=1",
        f"data.root={tiny_vineyard}",
        "data.resample_distance=0",
        "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], "
        "decoder_channels: 32, descriptor_dim: 32}",
        "loss.matryoshka.dims=[8, 16, 32]",
        "train.batch_size=32",
        "train.lr=0.003",
        "train.epochs=8",
        "train.milestones=[100]",
        f"train.cache_dir={tmp_path / 'cache'}",
        "train.progress=false",
        "validation.zones=2",
        "validation.zone_radius=8",
        "validation.max_share=0.25",
        "validation.radius=2",
    ]
    config = load_config(None, overrides, schema=TrainingRunConfig)
    run_dir = run_training(config, echo=lambda _: None)

    import json

    history = json.loads((run_dir / "metrics.json").read_text())
    untrained = history[0]["val_recall_at_1"]
    best = max(row["val_recall_at_1"] for row in history[1:])

    held_out = prepare_data(config).validation
    xy = held_out.positions()
    radius = config.validation.radius
    keys = np.array([f"{c}/{r}" for c, r in zip(held_out.campaign, held_out.run, strict=True)])
    shares = []
    for q in range(len(held_out)):
        d = np.hypot(*(xy[keys != keys[q]] - xy[q]).T)
        if (d <= radius).any():
            shares.append((d <= radius).mean())
    random_ranking = 100.0 * float(np.mean(shares))

    assert random_ranking == pytest.approx(9.5, abs=0.5)
    assert best >= untrained + 10.0, (untrained, best)
    assert best >= random_ranking + 15.0, (random_ranking, best)
