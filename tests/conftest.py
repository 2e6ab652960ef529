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
