"""The convolutions' CPU matrix products (oneDNN's linear primitive or torch.mm)."""

from __future__ import annotations

import pytest
import torch

from vinelpr.sparse import products
from vinelpr.sparse.products import (
    onednn_linear,
    onednn_mm,
    onednn_products,
    product,
    set_onednn_products,
    uses_onednn,
)


def _operands(m: int, k: int, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(m, k, generator=gen), torch.randn(k, n, generator=gen)


@pytest.mark.parametrize("shape", [(13, 256, 96), (1077, 32, 128), (39, 96, 24), (1, 7, 3)])
def test_products_equal_a_float64_reference(shape: tuple[int, int, int]) -> None:
    a, w = _operands(*shape, seed=0)
    reference = a.double() @ w.double()
    scale = float(reference.abs().max())
    for left, right in ((a, w), (a.t().contiguous().t(), w), (a, w.t().contiguous().t())):
        result = product(left, right)
        assert result.shape == reference.shape and result.dtype == torch.float32
        assert float((result.double() - reference).abs().max()) <= 1e-5 * scale


def test_a_products_rows_do_not_depend_on_how_many_rows_it_has() -> None:
    """The product workers split a product's rows in halves and offsets' rows in blocks:
    given the whole product's row count, each part takes the whole's kernel and every
    row comes out bit for bit as in the whole product."""
    for m, k, n in ((1077, 128, 32), (115, 192, 768), (40, 1024, 256), (2058, 125, 32)):
        a, w = _operands(m, k, n, seed=1)
        whole = product(a, w)
        for cut in (1, m // 3, m // 2):
            parts = [product(a[:cut], w, rows=m), product(a[cut:], w, rows=m)]
            assert torch.equal(torch.cat(parts), whole)


def test_the_kernel_follows_the_products_size() -> None:
    """Small or thin products stay with torch.mm (faster there), large ones use oneDNN."""
    if not onednn_products():
        pytest.skip("this torch has no oneDNN")
    assert not uses_onednn(40, 128, 32)  # small: oneDNN's per-call cost dominates
    assert not uses_onednn(100_000, 8, 32)  # thin inner dimension
    assert uses_onednn(13, 256, 1024) and uses_onednn(1077, 32, 128)
    a, w = _operands(40, 128, 32, seed=5)
    assert torch.equal(product(a, w), torch.mm(a, w))


def test_without_onednn_products_are_torch_mm_and_other_dtypes_always_are() -> None:
    a, w = _operands(37, 24, 10, seed=2)
    previous = set_onednn_products(False)
    try:
        assert not onednn_products()
        assert torch.equal(product(a, w), torch.mm(a, w))
    finally:
        set_onednn_products(previous)
    assert onednn_products() == previous
    assert torch.equal(product(a.double(), w.double()), torch.mm(a.double(), w.double()))
    assert product(a[:0], w).shape == (0, 10)


def test_onednn_is_used_when_this_torch_has_it() -> None:
    """On x86 CPU wheels of torch the probe finds oneDNN's linear primitive; a torch without
    one (or one that computes it wrong) falls back to torch.mm."""
    import platform

    if not torch.backends.mkldnn.is_available() or platform.machine().lower() not in (
        products.ONEDNN_MACHINES
    ):
        pytest.skip("this torch or processor has no oneDNN products")
    assert onednn_linear() is not None and onednn_products()
    a, w = _operands(9, 5, 4, seed=3)
    assert torch.allclose(onednn_mm(a, w, padded=False), a @ w, atol=1e-5)


@pytest.mark.parametrize("missing", ["onednn", "x86"])
def test_a_torch_without_onednn_falls_back(monkeypatch: pytest.MonkeyPatch, missing: str) -> None:
    """No oneDNN in this torch, or a processor it was not measured on (an ARM board)."""
    import platform

    monkeypatch.setattr(products._State, "enabled", None)
    monkeypatch.setattr(products._State, "linear", None)
    if missing == "onednn":
        monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    else:
        monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    assert onednn_linear() is None and not onednn_products()
    assert not set_onednn_products(True) and not onednn_products()  # cannot be turned on
    a, w = _operands(6, 5, 4, seed=4)
    assert torch.equal(product(a, w), torch.mm(a, w))


def test_onednn_products_run_on_a_few_padded_row_counts_without_changing_a_bit() -> None:
    """oneDNN sets up a kernel per row count; its products run on zero-padded rows of a
    few sizes (8 per octave), and the real rows keep the bits of the unpadded product."""
    if not onednn_products():
        pytest.skip("this torch has no oneDNN")
    from vinelpr.sparse.products import padded_rows

    assert [padded_rows(m) for m in (1, 16, 17, 31, 32, 33, 100, 1077)] == [
        16, 16, 18, 32, 32, 36, 104, 1152,
    ]  # fmt: skip
    sizes = {padded_rows(m) for m in range(1025, 2049)}  # one octave
    assert len(sizes) == 8 and all(padded_rows(m) - m < m / 8 for m in range(17, 5000))
    for m, k, n in ((13, 256, 1024), (1077, 32, 128), (2058, 125, 32)):
        a, w = _operands(m, k, n, seed=6)
        assert torch.equal(product(a, w), onednn_mm(a, w, padded=False))
