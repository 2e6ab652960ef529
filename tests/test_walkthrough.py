"""The README's first hour on the tiny preset: `vinelpr demo`, then the walkthrough's
commands exactly as the README writes them, on the demo's own output."""

from __future__ import annotations

import csv
import os
import re
import shlex
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner, Result

from vinelpr.cli import main

REPO = Path(__file__).parents[1]
WALKTHROUGH = re.compile(r"^<!-- walkthrough\b")


def readme_walkthrough(readme: Path = REPO / "README.md") -> list[list[str]]:
    """The `vinelpr` commands of the fenced block after the ``<!-- walkthrough`` marker
    (continuation lines joined, comments dropped), as argument lists without `vinelpr`."""
    lines = readme.read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if WALKTHROUGH.match(line))
    assert lines[start + 1].startswith("```"), "the walkthrough marker must precede a fence"
    end = next(k for k in range(start + 2, len(lines)) if lines[k] == "```")
    text = "\n".join(lines[start + 2 : end]).replace("\\\n", " ")
    commands = []
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        if words and words[0] == "vinelpr":
            commands.append(words[1:])
    return commands


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Result]]:
    """A working folder where `vinelpr demo --scale tiny` has run into runs/demo, as a user
    runs it from the checkout (configs/ beside runs/)."""
    base = tmp_path_factory.mktemp("first-hour")
    (base / "configs").symlink_to(REPO / "configs", target_is_directory=True)
    previous = Path.cwd()
    os.chdir(base)
    try:
        torch.set_num_threads(1)
        result = CliRunner().invoke(main, ["demo", "--scale", "tiny", "--threads", "1"])
        yield base, result
    finally:
        os.chdir(previous)


def test_demo_prints_its_table_kept_epochs_and_next_commands(demo_folder) -> None:
    base, result = demo_folder
    assert result.exit_code == 0, result.output
    output = result.output
    out = base / "runs" / "demo"
    assert "track length" in output and "scan pairs" in output
    table = output[output.rindex("\nsensor ") + 1 :].splitlines()[:4]
    assert table[0].split() == [
        "sensor", "none", "(ours)", "q,", "d", "(ours)", "q,", "d,", "sc", "(ours)"
    ]  # fmt: skip
    assert [line.split()[0] for line in table[1:]] == ["livox", "velodyne", "fused"]
    rows = _read_csv(out / "results.csv")
    rerank = {(r["row"], r["column"]): r for r in rows if r["table"] == "final_rerank"}
    for sensor, line in zip(["livox", "velodyne", "fused"], table[1:], strict=True):
        shown = line.split()
        assert shown[1] == f"{float(rerank[(sensor, 'none')]['recall_at_1']):.2f}"
        assert shown[4] == f"{float(rerank[(sensor, 'q, d')]['recall_at_1']):.2f}"
        assert shown[7] == f"{float(rerank[(sensor, 'q, d, sc')]['recall_at_1']):.2f}"
    # what it printed is in tables/, the files the README's copies are checked against
    printed = (out / "tables" / "demo.txt").read_text(encoding="utf-8")
    assert printed.splitlines()[2:] == table and printed.splitlines()[0] in output
    epochs = (out / "tables" / "epochs.txt").read_text(encoding="utf-8").splitlines()
    assert [line.split()[0] for line in epochs] == ["livox", "velodyne", "fused"]
    for line in epochs:
        # tiny trains one epoch without validation
        assert "kept epoch 1 of 1 (the last; no validation)" in line and line in output
    assert (out / "report.md").is_file() and sorted((out / "data").glob("fusion_*.png"))
    # readable names point at the hashed runs; the next commands use them
    for sensor in ("livox", "velodyne", "fused"):
        link = out / "models" / sensor
        assert link.is_symlink() and (link / "best.pt").is_file()
        for stem in ("rerank_q_d", "rerank_q_d_sc"):
            head = link / f"{stem}.pt"
            assert head.is_symlink() and head.resolve().name.startswith(f"{stem}-")
            assert (link / f"{stem}.pt.sha256").is_file()
    assert "vinelpr evaluate runs/demo --sensor fused" in output
    assert "--rerank runs/demo/models/fused/rerank_q_d_sc.pt" in output
    assert "vinelpr localize runs/demo/site.vlmap --source runs/demo/data/vmd/" in output
    from vinelpr.localize import read_bundle

    mapped = read_bundle(out / "site.vlmap")
    assert mapped.sensor == "fused" and mapped.head is not None and mapped.head.uses_geometry
    assert mapped.database.scan_context is not None
    assert set(mapped.database.run.tolist()) == {"run1", "run3"}


def test_the_readme_walkthrough_runs_as_written_on_the_demo_output(demo_folder) -> None:
    base, demo = demo_folder
    assert demo.exit_code == 0, demo.output
    commands = readme_walkthrough()
    assert len(commands) >= 5
    runner = CliRunner()
    outputs = []
    for args in commands:
        result = runner.invoke(main, args)
        assert result.exit_code == 0, f"vinelpr {shlex.join(args)}\n{result.output}"
        outputs.append((args, result.output))
    # the evaluation the README shows is the one the demo computed and wrote
    first = next(out for args, out in outputs if args[0] == "evaluate" and "--rerank" in args)
    sensor = commands[0][commands[0].index("--sensor") + 1]
    expected = (base / "runs" / "demo" / "tables" / f"evaluate_{sensor}.txt").read_text("utf-8")
    assert expected.strip() in first
    assert (base / "runs" / "demo" / "localize" / "results.csv").is_file()


def test_a_demo_folder_needs_a_sensor_and_names_its_models(demo_folder) -> None:
    _, demo = demo_folder
    assert demo.exit_code == 0, demo.output
    result = CliRunner().invoke(main, ["evaluate", "runs/demo"])
    assert result.exit_code == 1
    assert "holds the models fused, livox, velodyne: choose one with --sensor" in result.output
    result = CliRunner().invoke(main, ["evaluate", "runs/demo", "--sensor", "ouster"])
    assert result.exit_code == 1 and "no model for sensor 'ouster'" in result.output


def test_a_second_demo_only_reprints_and_keeps_the_computing_run_time(demo_folder) -> None:
    base, demo = demo_folder
    assert demo.exit_code == 0, demo.output
    report = (base / "runs" / "demo" / "report.md").read_text(encoding="utf-8")
    first = re.search(r"\*\*run time:\*\* (.*)", report)
    assert first and "simulate" in first[1] and "fuse" in first[1]
    again = CliRunner().invoke(main, ["demo", "--scale", "tiny", "--threads", "1"])
    assert again.exit_code == 0, again.output
    report = (base / "runs" / "demo" / "report.md").read_text(encoding="utf-8")
    assert re.search(r"\*\*run time:\*\* (.*)", report)[1] == first[1]  # type: ignore[index]
    assert "**re-printed:**" in report and "everything was reused" in report
