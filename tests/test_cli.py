"""Command-line interface: info, stubs that say what is missing, errors, demo."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from vinelpr.cli import main


@pytest.fixture()
def runner() -> CliRunner:
    return CliRunner()


def test_info_prints_versions_and_devices(runner: CliRunner) -> None:
    result = runner.invoke(main, ["info"])
    assert result.exit_code == 0, result.output
    for key in ("vinelpr", "torch", "numpy", "torch threads", "cuda"):
        assert key in result.output


@pytest.mark.parametrize(
    ("command", "capability"),
    [
        ("reproduce", "the paper's experiments"),
    ],
)
def test_unavailable_commands_say_what_is_missing(
    runner: CliRunner, command: str, capability: str
) -> None:
    result = runner.invoke(main, [command, "--config", "x.yaml"])
    assert result.exit_code == 2
    assert capability in result.output
    assert "not available" in result.output


def test_demo_rejects_unknown_config_key(runner: CliRunner, tmp_path: Path) -> None:
    result = runner.invoke(
        main, ["demo", "--set", f"run.runs_dir={tmp_path}", "--set", "fusion.x=1"]
    )
    assert result.exit_code == 1
    assert "fusion.x: unknown key" in result.output


def test_dataset_summary_of_missing_folder_is_an_error(runner: CliRunner, tmp_path: Path) -> None:
    result = runner.invoke(main, ["dataset", "summary", str(tmp_path / "nowhere")])
    assert result.exit_code == 1
    assert "error:" in result.output


def test_cache_info_and_clear(runner: CliRunner, tmp_path: Path) -> None:
    import numpy as np

    from vinelpr.preprocess.cache import CloudCache

    source = tmp_path / "scan.bin"
    source.write_bytes(b"0" * 16)
    CloudCache(tmp_path / "cache", {"a": 1}).store(source, {"x": np.zeros(2)})
    info = runner.invoke(main, ["cache", "info", "--dir", str(tmp_path / "cache")])
    assert info.exit_code == 0 and "1 entries" in info.output
    cleared = runner.invoke(main, ["cache", "clear", "--dir", str(tmp_path / "cache"), "--yes"])
    assert cleared.exit_code == 0 and "removed 1 entries" in cleared.output


def test_demo_wiring_on_the_tiny_preset(
    runner: CliRunner, tiny_sim_root: Path, tmp_path: Path
) -> None:
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny_sim_root, data)
    result = runner.invoke(
        main, ["demo", "--data", str(data), "--set", f"run.runs_dir={tmp_path / 'runs'}"]
    )
    assert result.exit_code == 0, result.output
    assert "track length" in result.output and "scan pairs" in result.output
    assert (tmp_path / "runs" / "demo" / "config.yaml").is_file()
    assert sorted(p.name for p in data.glob("fusion_*.png"))
    assert len(list(data.glob("vmd/*/*/pointcloud/fused/*.npz"))) > 0
