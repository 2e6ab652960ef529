"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
REAL_DATA_DIR = TESTS_DIR / "data" / "real"


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """Folder of the real sensor frames shipped with the tests."""
    if not REAL_DATA_DIR.is_dir():
        pytest.fail(f"real sensor frames missing: {REAL_DATA_DIR}")
    return REAL_DATA_DIR


@pytest.fixture(scope="session")
def tiny_sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset simulated once per test session with the ``tiny`` preset (read-only use)."""
    from vinelpr.sim import simulate

    root = tmp_path_factory.mktemp("tiny_sim") / "data"
    simulate(preset="tiny", seed=0, out=root, workers=1, progress=False)
    return root
