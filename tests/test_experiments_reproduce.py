"""`vinelpr reproduce` and `vinelpr demo` end to end at the tiny scale: the report's
structure, every number recomputed from the saved per-query CSVs, reuse and resume."""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from click.testing import CliRunner

from vinelpr.cli import main
from vinelpr.errors import ConfigError
from vinelpr.experiments.catalog import EXPERIMENTS as EXPERIMENT_FUNCTIONS
from vinelpr.experiments.paper import PAPER_RESULTS
from vinelpr.experiments.report import format_result_table
from vinelpr.experiments.reproduce import reproduce
from vinelpr.experiments.spec import (
    PACKAGED_EXPERIMENTS,
    available_experiments,
    experiment_kinds,
    experiments_folder,
    load_common,
    load_experiment,
)
from vinelpr.experiments.tables import Cell, ResultTable
from vinelpr.experiments.workspace import recall_from_per_query

EXPERIMENTS = Path(__file__).parents[1] / "configs" / "experiments"
PAPER_EXPERIMENTS = {
    "fusion-ablation",
    "cross-sensor",
    "rerank-ablation",
    "blt-rerank",
    "compute",
    "cross-season",
    "final",
}


def test_every_experiment_file_loads_and_all_includes_every_paper_experiment() -> None:
    names = set(available_experiments(EXPERIMENTS))
    assert PAPER_EXPERIMENTS | {"all", "demo"} <= names
    for name in names:
        spec = load_experiment(name, EXPERIMENTS)
        assert spec.name == name
    assert set(load_experiment("all", EXPERIMENTS).include) == PAPER_EXPERIMENTS
    common = load_common(EXPERIMENTS)
    for scale in ("full", "demo", "tiny"):
        common.scale(scale)
    for method in common.methods:
        assert common.method_config(method).is_file()


def test_unknown_experiment_key_and_name_are_clear_errors(tmp_path: Path) -> None:
    (tmp_path / "x.yaml").write_text("name: x\ntitle: t\nkind: final\nsensorz: [livox]\n")
    with pytest.raises(ConfigError, match="sensorz"):
        load_experiment("x", tmp_path)
    with pytest.raises(ConfigError, match="known: x"):
        load_experiment("nope", tmp_path)
    (tmp_path / "y.yaml").write_text("name: z\ntitle: t\nkind: final\n")
    with pytest.raises(ConfigError, match="differs from the file name"):
        load_experiment("y", tmp_path)
    with pytest.raises(ConfigError, match="unknown scale"):
        load_common(EXPERIMENTS).scale("huge")


def test_experiment_kinds_are_the_catalog_and_suite(tmp_path: Path) -> None:
    assert experiment_kinds() == (*EXPERIMENT_FUNCTIONS, "suite")
    (tmp_path / "x.yaml").write_text("name: x\ntitle: t\nkind: table9\n")
    with pytest.raises(ConfigError, match=r"unknown experiment kind 'table9'; known: .*final"):
        load_experiment("x", tmp_path)


def test_experiments_folder_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--experiments first, then ./configs/experiments with a common.yaml, then the
    packaged copy; the checkout's configs/ is a link to the packaged copy."""
    assert EXPERIMENTS.resolve() == PACKAGED_EXPERIMENTS.resolve()
    monkeypatch.chdir(tmp_path)
    assert experiments_folder() == PACKAGED_EXPERIMENTS
    assert "demo" in available_experiments()
    assert load_experiment("demo").folder == PACKAGED_EXPERIMENTS.resolve()
    local = tmp_path / "configs" / "experiments"
    local.mkdir(parents=True)
    assert experiments_folder() == PACKAGED_EXPERIMENTS  # no common.yaml: not a folder
    (local / "common.yaml").write_text("methods: {}\nscales: {}\n")
    assert experiments_folder() == Path("configs") / "experiments"
    assert experiments_folder(tmp_path) == tmp_path
    result = CliRunner().invoke(main, ["reproduce", "--list"])
    assert result.exit_code == 0 and "configs/experiments" in result.output
    result = CliRunner().invoke(main, ["reproduce", "--list", "--experiments", str(EXPERIMENTS)])
    assert result.exit_code == 0, result.output
    assert result.output.split()[3:] == available_experiments(EXPERIMENTS)


def test_recall_from_per_query_matches_a_hand_computed_example(tmp_path: Path) -> None:
    rows = [
        # pair, evaluated, first rank, re-ranked first rank
        ("a", "1", "1", "1"),
        ("a", "1", "3", "1"),
        ("a", "0", "", ""),
        ("b", "1", "", "2"),
        ("b", "1", "1", "1"),
    ]
    path = tmp_path / "per_query.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["pair", "evaluated", "first_match_rank", "rr_first_match_rank"])
        writer.writerows(rows)
    # pair a: 1 of 2 at rank 1, 2 of 2 within 3; pair b: 1 of 2 at rank 1
    assert recall_from_per_query(path, 1) == pytest.approx((50.0 + 50.0) / 2)
    assert recall_from_per_query(path, 3) == pytest.approx((100.0 + 50.0) / 2)
    assert recall_from_per_query(path, 1, reranked=True) == pytest.approx((100.0 + 50.0) / 2)


def test_result_table_puts_the_quoted_paper_figures_in_their_own_column(tmp_path: Path) -> None:
    table = ResultTable("t", "T", "method", ["fused"])
    table.add("A", "fused", Cell(50.0, 75.5, 10, tmp_path, paper_recall_at_1=61.41,
                                 paper_recall_at_1pct=96.28))  # fmt: skip
    table.add("B", "fused", Cell(12.345, 20.0, 10, tmp_path))
    text = format_result_table(table)
    lines = text.splitlines()
    assert lines[0] == "| method | fused (ours) | fused (paper) |"
    assert lines[2] == "| A | 50.00 / 75.50 | 61.41 / 96.28 |"
    assert lines[3] == "| B | 12.35 / 20.00 | - |"


def _mini_experiments(folder: Path) -> Path:
    """A copy of configs/experiments with the paper's experiments cut to a few models."""
    folder.mkdir()
    shutil.copy(EXPERIMENTS / "common.yaml", folder / "common.yaml")
    common = yaml.safe_load((folder / "common.yaml").read_text())
    for method in common["methods"].values():
        method["config"] = str((EXPERIMENTS / method["config"]).resolve())
    (folder / "common.yaml").write_text(yaml.safe_dump(common))
    specs = {
        "fusion-ablation": {"methods": ["minkunext_vine"], "sensors": ["livox", "fused"]},
        "cross-sensor": {"cross_sensor": [["fused", "livox"], ["livox", "livox"]]},
        "rerank-ablation": {"stages": ["flowering"], "sensors": ["fused"]},
        "cross-season": {"stages": ["flowering", "pre_harvest"]},
        "compute": {"methods": ["minkunext_vine"], "rerank_inputs": [["q", "d"]]},
    }
    for name, changes in specs.items():
        data = yaml.safe_load((EXPERIMENTS / f"{name}.yaml").read_text())
        data.update(changes)
        if name == "rerank-ablation":
            data["rerank_inputs"] = data["rerank_inputs"][:2]
        (folder / f"{name}.yaml").write_text(yaml.safe_dump(data))
    suite = {"name": "mini", "title": "Mini suite", "kind": "suite", "include": list(specs)}
    (folder / "mini.yaml").write_text(yaml.safe_dump(suite))
    return folder


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory: pytest.TempPathFactory):
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("reproduce")
    folder = _mini_experiments(base / "experiments")
    messages: list[str] = []
    result = reproduce(
        "mini",
        scale="tiny",
        out=base / "out",
        experiments_dir=folder,
        threads=1,
        progress=False,
        echo=messages.append,
    )
    return result, messages


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_report_structure_and_every_cell_recomputed_from_its_per_query_csv(reproduced) -> None:
    result, _ = reproduced
    out = result.out
    report = (out / "report.md").read_text()
    for title in ("Fusion ablation", "Cross-sensor", "Re-ranking ablation", "Cross-season",
                  "Compute cost"):  # fmt: skip
        assert f"## {title}" in report
    assert "not the real TEMPO-VINE data" in report
    assert "(paper)" in report and "(ours)" in report
    # every measured cell of the report links to the per-query CSV it was computed from
    links = re.findall(r"\| \[([0-9.]+ / [0-9.-]+)\]\(([^)]+per_query\.csv)\)", report)
    assert links and all((out / target).is_file() for _, target in links)
    rows = _read_csv(out / "results.csv")
    experiments = {row["experiment"] for row in rows}
    assert {"fusion-ablation", "cross-sensor", "rerank-ablation", "cross-season"} <= experiments
    for row in rows:
        source = out / row["source"]
        assert source.is_file(), row
        reranked = row["reranked"] == "True"
        recomputed = recall_from_per_query(source, 1, reranked=reranked)
        assert float(row["recall_at_1"]) == pytest.approx(recomputed, abs=1e-3), row
    # the heatmaps have every cell of the 2 x 2 stage grid, in both variants
    season = [r for r in rows if r["experiment"] == "cross-season"]
    assert len(season) == 2 * 2 * 2
    figures = {p.name for p in (out / "figures").iterdir()}
    assert any("heatmap" in n or "cross_season" in n for n in figures)
    assert any(n.startswith("fusion-ablation_fusion_") for n in figures)
    assert any("trajectory" in n for n in figures)
    data = json.loads((out / "results.json").read_text())
    kinds = {e["kind"] for e in data["experiments"]}
    assert kinds == {"fusion_ablation", "cross_sensor", "rerank_ablation", "cross_season",
                     "compute"}  # fmt: skip


def test_paper_numbers_are_quoted_where_the_paper_has_them_and_never_elsewhere(
    reproduced,
) -> None:
    result, _ = reproduced
    rows = _read_csv(result.out / "results.csv")
    fusion = {(r["row"], r["column"]): r for r in rows if r["table"] == "fusion_ablation"}
    vine_fused = fusion[("MinkUNeXt-VINE", "fused")]
    quoted = PAPER_RESULTS["fusion_ablation"][("MinkUNeXt-VINE", "fused")]
    assert float(vine_fused["paper_recall_at_1pct"]) == quoted[0]
    assert float(vine_fused["paper_recall_at_1"]) == quoted[1]
    assert float(vine_fused["recall_at_1"]) != quoted[1]
    cross = {(r["row"], r["column"]): r for r in rows if r["table"] == "cross_sensor"}
    assert cross[("livox", "livox")]["paper_recall_at_1"] == ""


def test_compute_table_counts_head_parameters_as_the_paper(reproduced) -> None:
    result, _ = reproduced
    compute = next(e for e in result.results if e.spec.kind == "compute")
    heads = next(t for t in compute.tables if t.key == "compute_heads")
    row = heads.rows[0]
    assert row["inputs"] == "q, d"
    assert row["parameters"] == row["paper parameters"] == 115_073
    assert row["MACs"] == row["paper FLOPs"] == 384 * 256 + 256 * 64 + 64
    backbones = next(t for t in compute.tables if t.key == "compute_backbones")
    assert {r["size"] for r in backbones.rows} == {"full", "tiny"}


def _rerun(out: Path, messages: list[str]):
    """The mini reproduction again, into the folder ``out`` of the first run."""
    return reproduce(
        "mini",
        scale="tiny",
        out=out,
        experiments_dir=out.parent / "experiments",
        threads=1,
        progress=False,
        echo=messages.append,
    )


def test_second_run_reuses_everything_and_resumes_an_unfinished_model(reproduced) -> None:
    result, _ = reproduced
    before = (result.out / "results.csv").read_text()
    models = sorted((result.out / "models").iterdir())
    assert models
    # an interrupted training: the model folder lost its completion mark
    (models[0] / "done.json").unlink()
    messages: list[str] = []
    again = _rerun(result.out, messages)
    assert any(m.startswith("resuming") for m in messages)
    assert not any(m.startswith("training") for m in messages)
    assert (models[0] / "done.json").is_file()
    assert (again.out / "results.csv").read_text() == before
    # the context still gives the training time of every model used, reused ones included
    used = len(list((result.out / "models").iterdir()))
    assert f"the {used} backbones it uses took" in (again.out / "report.md").read_text()
    # a run that computes nothing keeps the run time of the one that did, and says so
    computed = json.loads((again.out / "results.json").read_text())["context"]
    assert "train" in computed["run time"]
    reprint = _rerun(result.out, messages)
    context = json.loads((reprint.out / "results.json").read_text())["context"]
    assert context["run time"] == computed["run time"] and context["date"] == computed["date"]
    assert "everything was reused" in context["re-printed"]
    assert "**re-printed:**" in (reprint.out / "report.md").read_text()


def test_reproduce_cli_errors_name_the_problem(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(
        main, ["reproduce", "nope", "--experiments", str(EXPERIMENTS), "--out", str(tmp_path)]
    )
    assert result.exit_code == 1
    assert "fusion-ablation" in result.output
    result = runner.invoke(
        main,
        ["reproduce", "final", "--experiments", str(EXPERIMENTS), "--scale", "huge",
         "--out", str(tmp_path)],
    )  # fmt: skip
    assert result.exit_code == 1 and "unknown scale" in result.output
