"""Generic sequences end to end through the CLI, with no selection settings: train,
evaluate (cross-sequence and loop closure), build a map and localise a sequence."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from fixture_dataset import as_generic_sequences, make_fixture_dataset
from vinelpr.cli import main

CONFIG = """\
run: {name: generic, threads: 1}
model:
  name: minkunext_vine
  options: {stem_channels: 8, encoder_channels: [8, 8, 16, 16], decoder_channels: 16,
            descriptor_dim: 16}
loss:
  matryoshka: {enabled: true, dims: [8, 16], weights: [1.0, 0.5]}
train: {epochs: 1, batch_size: 16, chunk_size: 16, progress: false, tensorboard: false}
validation: {enabled: false}
data: {shared_frame: true}  # the sequences' poses are in one frame (GPS in metres)
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("generic")
    tempo = make_fixture_dataset(
        base / "tempo", campaigns={"05": ("2025-06-25", "flowering")}, row_length=30.0
    )
    # FAST-LIO-like folders: one LiDAR in scans/, poses.csv in metres
    data = as_generic_sequences(tempo, base / "sequences", folders={"livox": "scans"})
    config = base / "generic.yaml"
    config.write_text(CONFIG)
    runner = CliRunner()
    args = ["train", "--config", str(config), "--set", f"data.root={data}",
            "--set", f"run.runs_dir={base / 'runs'}"]  # fmt: skip
    result = runner.invoke(main, args)
    assert result.exit_code == 0, result.output
    return {"base": base, "data": data, "run": base / "runs" / "generic"}


def test_training_follows_the_data(trained: dict[str, Path]) -> None:
    saved = (trained["run"] / "config.yaml").read_text()
    assert "sensor: lidar" in saved and "split: sequences" in saved


def test_evaluate_cross_sequence_and_loop_closure(trained: dict[str, Path]) -> None:
    runner = CliRunner()
    auto = runner.invoke(
        main, ["evaluate", str(trained["run"]), "--out", str(trained["base"] / "e1")]
    )
    assert auto.exit_code == 0, auto.output
    assert "run1_05+run2_05 <- run3_05" in auto.output  # the held-out sequence as queries
    chosen = runner.invoke(
        main,
        ["evaluate", str(trained["run"]), "--database", "run1_05", "--queries", "run2_05",
         "--out", str(trained["base"] / "e2")],
    )  # fmt: skip
    assert chosen.exit_code == 0, chosen.output and "run1_05 <- run2_05" in chosen.output
    loops = runner.invoke(
        main,
        ["evaluate", str(trained["run"]), "--protocol", "loop_closure", "--min-age", "20",
         "--out", str(trained["base"] / "e3")],
    )  # fmt: skip
    assert loops.exit_code == 0, loops.output
    assert "run3_05 loop closure (>= 20 s)" in loops.output
    wrong = runner.invoke(main, ["evaluate", str(trained["run"]), "--queries", "run9"])
    assert wrong.exit_code == 1 and "no sequence named ['run9']" in wrong.output


def test_map_and_localise_a_sequence(trained: dict[str, Path]) -> None:
    runner = CliRunner()
    bundle = trained["base"] / "map.vlmap"
    built = runner.invoke(
        main,
        ["map", "build", "--model", str(trained["run"]), "--runs", "run1_05,run2_05",
         "--out", str(bundle)],
    )  # fmt: skip
    assert built.exit_code == 0, built.output
    out = trained["base"] / "localised.csv"
    source = trained["data"] / "run3_05"
    result = runner.invoke(
        main, ["localize", str(bundle), "--source", str(source), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    with open(out, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows and all(row["run"] == "run3_05" for row in rows)
    assert "1970" not in result.output
