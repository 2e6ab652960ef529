"""Command-line interface: info, errors, cache (the demo is tested with reproduce)."""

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
