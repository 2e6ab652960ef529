"""Shared pytest fixtures."""

from __future__ import annotations

from collections.abc import Iterator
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


def _one_torch_thread() -> Iterator[None]:
    """One torch thread while the tests run (small tensors gain nothing from threads, and
    one thread keeps a busy shared machine from slowing them); restored afterwards."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


#: Use with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")`` (per test) or
#: ``"one_torch_thread_per_module"`` (once for a module, around its module fixtures).
one_torch_thread = pytest.fixture(name="one_torch_thread")(_one_torch_thread)
one_torch_thread_per_module = pytest.fixture(scope="module", name="one_torch_thread_per_module")(
    _one_torch_thread
)
