"""Determinism under load: two tiny trainings of the same configuration, each followed by
a re-ranking head and an evaluation, give bit-identical weights, heads and evaluations,
the second one while another process keeps a CPU core busy."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch
from click.testing import CliRunner

from fixture_dataset import make_fixture_dataset
from vinelpr.cli import main
from vinelpr.models import read_checkpoint

CONFIG = Path(__file__).parents[1] / "configs" / "minkunext_vine_demo.yaml"
SETTINGS = [
    "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], "
    "decoder_channels: 32, descriptor_dim: 32}",
    "loss.matryoshka={enabled: true, dims: [8, 16, 32], weights: [1, 0.5, 0.25]}",
    "selection.sensor=livox",
    "run.threads=1",
    "train.epochs=2",
    "train.batch_size=8",
    "train.max_batches_per_epoch=2",
    "train.milestones=[100]",
    "train.progress=false",
    "train.tensorboard=false",
    "validation.zones=1",
    "validation.zone_radius=5",
    "validation.every=2",
]
BURN = "import time\nend = time.time() + 120\nwhile time.time() < end:\n    pass\n"


def _invoke(*args: object) -> str:
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


def _pipeline(data: Path, runs: Path, name: str) -> dict[str, object]:
    """Train, train a head, evaluate with it; return everything they wrote that must match."""
    args: list[object] = ["train", "--config", CONFIG]
    for item in [f"data.root={data}", f"run.runs_dir={runs}", f"run.name={name}", *SETTINGS]:
        args += ["--set", item]
    args += ["--set", f"train.cache_dir={runs / name / 'cache'}"]
    _invoke(*args)
    run = runs / name
    _invoke("rerank", "train", run, "--steps", "30", "--device", "cpu")
    head = run / "rerank_q_d_sc.pt"  # the default head
    _invoke("evaluate", run, "--rerank", head)
    metrics = json.loads((run / "metrics.json").read_text())
    for row in metrics:  # wall-clock columns differ between runs, everything else may not
        row.pop("time_s", None)
        row.pop("clouds_per_s", None)
    evaluation = json.loads((run / "evaluation_rerank" / "evaluation.json").read_text())
    return {
        "weights": read_checkpoint(run / "last.pt")["state_dict"],
        "best": read_checkpoint(run / "best.pt")["state_dict"],
        "head": torch.load(head, weights_only=True)["state_dict"],
        "metrics": metrics,
        "evaluation": evaluation,
        "per_query": (run / "evaluation_rerank" / "per_query.csv").read_text(),
    }


def _same_tensors(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_trainings_heads_and_evaluations_are_bit_identical_under_load(tmp_path: Path) -> None:
    data = make_fixture_dataset(
        tmp_path / "data", campaigns={"05": ("2025-06-25", "flowering")}, lanes=1, row_length=40.0
    )
    quiet = _pipeline(data, tmp_path / "runs", "quiet")
    burner = subprocess.Popen([sys.executable, "-c", BURN])
    try:
        busy = _pipeline(data, tmp_path / "runs", "busy")
    finally:
        burner.kill()
        burner.wait()
    for key in ("weights", "best", "head"):
        assert _same_tensors(quiet[key], busy[key]), key
    assert quiet["metrics"] == busy["metrics"]
    for entry in (quiet["evaluation"], busy["evaluation"]):
        entry.pop("seconds", None)
    assert quiet["evaluation"] == busy["evaluation"]
    assert quiet["per_query"] == busy["per_query"]
