"""`vinelpr train` -> `vinelpr evaluate` -> `vinelpr rerank train` -> `evaluate --rerank`,
end to end on the small fixture dataset, with every printed number recomputed."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from fixture_dataset import make_fixture_dataset
from vinelpr.cli import main
from vinelpr.training.runs import describe_cached, load_run, load_scans

TINY_MODEL = (
    "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], "
    "decoder_channels: 32, descriptor_dim: 32}"
)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("eval")
    data = make_fixture_dataset(
        base / "data", campaigns={"05": ("2025-06-25", "flowering")}, row_length=40.0
    )
    result = CliRunner().invoke(
        main,
        [
            "train",
            "--config",
            str(Path(__file__).parents[1] / "configs" / "minkunext_vine_demo.yaml"),
            "--set",
            f"data.root={data}",
            "--set",
            f"run.runs_dir={base / 'runs'}",
            "--set",
            "run.threads=1",
            "--set",
            "selection.sensor=livox",
            "--set",
            TINY_MODEL,
            "--set",
            "loss.matryoshka={enabled: true, dims: [8, 16, 32], weights: [1, 0.5, 0.25]}",
            "--set",
            "train.epochs=1",
            "--set",
            "validation.enabled=false",
        ],
    )
    assert result.exit_code == 0, result.output
    return base / "runs" / "minkunext_vine_demo"


def test_evaluate_rerank_and_evaluate_again(trained_run: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    plain = runner.invoke(main, ["evaluate", str(trained_run), "--out", str(tmp_path / "e")])
    assert plain.exit_code == 0, plain.output
    assert "campaign 05" in plain.output and "R@1%" in plain.output
    summary = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    assert (tmp_path / "e" / "recall.png").is_file()

    # Recompute R@1 and R@5 of every pair from the per-query CSV.
    with open(tmp_path / "e" / "per_query.csv", newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["evaluated"] == "1"]
    assert rows, "no evaluated query"
    for pair in summary["pairs"]:
        ranks = np.array([int(r["first_match_rank"]) for r in rows if r["pair"] == pair["name"]])
        ranks = np.where(ranks > 0, ranks, 10**6)
        recall = pair["baseline"]["recall"]
        assert recall[0] == pytest.approx(100.0 * np.mean(ranks <= 1), abs=1e-6)
        assert recall[4] == pytest.approx(100.0 * np.mean(ranks <= 5), abs=1e-6)

    head = tmp_path / "head.pt"
    trained = runner.invoke(
        main, ["rerank", "train", str(trained_run), "--steps", "30", "--out", str(head)]
    )
    assert trained.exit_code == 0, trained.output
    assert head.is_file() and head.with_suffix(".json").is_file()
    reranked = runner.invoke(
        main, ["evaluate", str(trained_run), "--rerank", str(head), "--out", str(tmp_path / "r")]
    )
    assert reranked.exit_code == 0, reranked.output
    assert "rr R@1" in reranked.output


def test_transductive_diagnostic_cli_splits_every_query(trained_run: Path) -> None:
    from vinelpr.experiments.evaluate import transductive_run

    result = CliRunner().invoke(main, ["rerank", "transductive", str(trained_run), "--steps", "20"])
    assert result.exit_code == 0, result.output
    assert "campaign 05:" in result.output and "held out (disjoint zones)" in result.output
    [(name, figures)] = transductive_run(trained_run, steps=20, echo=lambda _: None)
    queries = len(load_scans(load_run(trained_run).config).where(run="run2"))
    assert name == "campaign 05"
    assert figures.fitted_queries + figures.held_queries + figures.dropped_queries == queries
    assert f"{figures.retrieval_held:.2f}" in result.output  # same seed, same figures
    # the diagnostic reads the paper's descriptor inputs only: 'sc' is refused, clearly
    refused = CliRunner().invoke(
        main, ["rerank", "transductive", str(trained_run), "--inputs", "q,d,sc"]
    )
    assert refused.exit_code == 1 and "leave out 'sc'" in refused.output


def test_descriptors_are_cached_and_match_a_fresh_pass(trained_run: Path) -> None:
    loaded = load_run(trained_run)
    manifest = load_scans(loaded.config).where(run="run2")
    first = describe_cached(loaded, manifest)
    cached = describe_cached(loaded, manifest)
    from vinelpr.models import describe_manifest

    np.testing.assert_array_equal(first, cached)
    np.testing.assert_allclose(describe_manifest(loaded.describer, manifest), first, atol=1e-6)


def test_a_described_subset_is_assembled_from_the_cache(
    trained_run: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    loaded = load_run(trained_run)
    manifest = load_scans(loaded.config).where(run="run2")
    whole = describe_cached(loaded, manifest)
    rows = np.arange(len(manifest))[::-2]  # another order, every other scan

    def no_forward(*_args: object, **_kwargs: object) -> np.ndarray:
        raise AssertionError("the subset should come from the cache")

    monkeypatch.setattr("vinelpr.training.runs.describe_manifest", no_forward)
    np.testing.assert_array_equal(describe_cached(loaded, manifest.select(rows)), whole[rows])
    # another checkpoint (here: the same file, modified later) never reuses them
    stat = loaded.checkpoint.stat()
    os.utime(loaded.checkpoint, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    try:
        with pytest.raises(AssertionError, match="from the cache"):
            describe_cached(loaded, manifest.select(rows))
    finally:
        os.utime(loaded.checkpoint, ns=(stat.st_atime_ns, stat.st_mtime_ns))


def test_a_single_run_selection_mines_its_head_on_every_stage(
    trained_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dataclasses

    from vinelpr.training import runs

    data = make_fixture_dataset(
        tmp_path / "data",
        campaigns={"02": ("2025-03-15", "early_growth"), "05": ("2025-06-25", "flowering")},
        row_length=20.0,
        sensors=("livox",),
    )
    loaded = load_run(trained_run)
    selection = loaded.config.selection.model_copy(
        update={"runs": ["run1"], "stages": ["early_growth"]}
    )
    config = loaded.config.model_copy(update={"selection": selection})
    narrowed = dataclasses.replace(loaded, config=config)
    monkeypatch.setattr(runs, "load_run", lambda *_args, **_kwargs: narrowed)
    manifest = load_scans(config, data)
    assert len(runs.training_scans(config, manifest).unique("campaign")) == 1
    said: list[str] = []
    head = runs.train_run_rerank_head(
        trained_run, data_root=data, steps=5, out=tmp_path / "head.pt", echo=said.append
    )
    report = json.loads(head.with_suffix(".json").read_text())
    assert any("mining on the training runs of every stage" in line for line in said)
    # each campaign holds one training run, so the other campaign joins the database
    assert report["across_campaigns"] is True
    wider = runs.training_scans(config, manifest, every_stage=True)
    queries = report["class_balance"]["queries"] + (report["validation_balance"] or {}).get(
        "queries", 0
    )
    assert queries == len(wider)


def test_bad_run_paths_are_clear_errors(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["evaluate", str(tmp_path / "missing")])
    assert result.exit_code == 1 and "not found" in result.output
    empty = tmp_path / "empty"
    empty.mkdir()
    result = CliRunner().invoke(main, ["rerank", "train", str(empty)])
    assert result.exit_code == 1 and "no best.pt" in result.output
