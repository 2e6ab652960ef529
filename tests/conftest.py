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


def _with_product_kernel(kernel: str) -> Iterator[str]:
    """The sparse engine's float32 CPU products through ``kernel``, oneDNN (``onednn``;
    skipped where this torch has none) or ``torch.mm`` (``mm``), whatever this processor's
    default; restored afterwards."""
    from vinelpr.sparse import products

    if kernel == "onednn" and products.onednn_linear() is None:
        pytest.skip("this torch or processor has no oneDNN products")
    previous = products.set_onednn_products(kernel == "onednn")
    yield kernel
    products.set_onednn_products(previous)


@pytest.fixture
def onednn_products_on() -> Iterator[str]:
    """oneDNN's products for one test (the default on AVX-512 processors only)."""
    yield from _with_product_kernel("onednn")


@pytest.fixture(params=["onednn", "mm"])
def product_kernel(request: pytest.FixtureRequest) -> Iterator[str]:
    """The test once with oneDNN's products and once with ``torch.mm``'s."""
    yield from _with_product_kernel(request.param)
