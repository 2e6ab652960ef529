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
def test_products_equal_a_float64_reference(
    shape: tuple[int, int, int], product_kernel: str
) -> None:
    a, w = _operands(*shape, seed=0)
    reference = a.double() @ w.double()
    scale = float(reference.abs().max())
    for left, right in ((a, w), (a.t().contiguous().t(), w), (a, w.t().contiguous().t())):
        result = product(left, right)
        assert result.shape == reference.shape and result.dtype == torch.float32
        assert float((result.double() - reference).abs().max()) <= 1e-5 * scale


def test_a_products_rows_do_not_depend_on_how_many_rows_it_has(product_kernel: str) -> None:
    """The product workers split a product's rows in halves and offsets' rows in blocks:
    given the whole product's row count, each part of the rows of a buffer takes the
    whole's kernel and every row comes out bit for bit as in the whole product, parts of
    1-3 rows included (torch.mm multiplies a window of 4 rows for them; oneDNN pads), with
    and without a given output and when added to one."""
    from vinelpr.sparse.products import add_rows_product, rows_product

    for m, k, n in ((1077, 128, 32), (115, 192, 768), (40, 1024, 256), (2058, 125, 32)):
        a, w = _operands(m, k, n, seed=1)
        whole = product(a, w)
        base = torch.randn(m, n, generator=torch.Generator().manual_seed(2))
        added = add_rows_product(base.clone(), a, 0, m, w)
        for cut in (1, 2, 3, m // 3, m // 2, m - 3, m - 1):
            parts = [rows_product(a, 0, cut, w, rows=m), rows_product(a, cut, m, w, rows=m)]
            assert torch.equal(torch.cat(parts), whole)
            into = torch.full_like(whole, float("nan"))
            rows_product(a, 0, cut, w, rows=m, out=into[:cut])
            rows_product(a, cut, m, w, rows=m, out=into[cut:])
            assert torch.equal(into, whole)
            sums = base.clone()
            add_rows_product(sums[:cut], a, 0, cut, w, m)
            add_rows_product(sums[cut:], a, cut, m, w, m)
            assert torch.equal(sums, added)
            if product_kernel == "onednn":  # its padding needs no neighbouring rows
                parts = [product(a[:cut], w, rows=m), product(a[cut:], w, rows=m)]
                assert torch.equal(torch.cat(parts), whole)


def test_the_kernel_follows_the_products_size(onednn_products_on: str) -> None:
    """Small or thin products stay with torch.mm (faster there), large ones use oneDNN."""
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


def test_onednn_is_found_when_this_torch_has_it() -> None:
    """On x86 CPU wheels of torch the probe finds oneDNN's linear primitive; a torch without
    one (or one that computes it wrong) falls back to torch.mm."""
    import platform

    if not torch.backends.mkldnn.is_available() or platform.machine().lower() not in (
        products.ONEDNN_MACHINES
    ):
        pytest.skip("this torch or processor has no oneDNN products")
    assert onednn_linear() is not None
    assert onednn_products() == products.onednn_by_default()
    a, w = _operands(9, 5, 4, seed=3)
    assert torch.allclose(onednn_mm(a, w, padded=False), a @ w, atol=1e-5)


@pytest.mark.parametrize(
    ("capability", "default"),
    [("AVX512", True), ("avx512", True), ("AVX2", False), ("DEFAULT", False), ("", False)],
)
def test_onednn_is_the_default_only_on_processors_it_was_measured_faster_on(
    monkeypatch: pytest.MonkeyPatch, capability: str, default: bool
) -> None:
    """oneDNN is the default kernel with AVX-512 (faster there than torch.mm), torch.mm
    with AVX2 alone (faster there) and elsewhere (unmeasured); either can be chosen."""
    if onednn_linear() is None:
        pytest.skip("this torch or processor has no oneDNN products")
    monkeypatch.setattr(products._State, "enabled", None)
    monkeypatch.setattr(products._State, "linear", None)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    assert products.cpu_capability() == capability
    assert products.onednn_by_default() is default
    assert onednn_linear() is not None  # found either way
    assert onednn_products() is default
    a, w = _operands(600, 64, 96, seed=8)
    assert uses_onednn(600, 64, 96) is default
    assert set_onednn_products(not default) is default
    assert onednn_products() is not default and uses_onednn(600, 64, 96) is not default
    torch.testing.assert_close(product(a, w), a @ w, rtol=1e-4, atol=1e-4)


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


def test_onednn_products_run_on_a_few_padded_row_counts_without_changing_a_bit(
    onednn_products_on: str,
) -> None:
    """oneDNN sets up a kernel per row count; its products run on zero-padded rows of a
    few sizes (8 per octave), and the real rows keep the bits of the unpadded product."""
    from vinelpr.sparse.products import padded_rows

    assert [padded_rows(m) for m in (1, 16, 17, 31, 32, 33, 100, 1077)] == [
        16, 16, 18, 32, 32, 36, 104, 1152,
    ]  # fmt: skip
    sizes = {padded_rows(m) for m in range(1025, 2049)}  # one octave
    assert len(sizes) == 8 and all(padded_rows(m) - m < m / 8 for m in range(17, 5000))
    for m, k, n in ((13, 256, 1024), (1077, 32, 128), (2058, 125, 32)):
        a, w = _operands(m, k, n, seed=6)
        assert torch.equal(product(a, w), onednn_mm(a, w, padded=False))


def test_rows_of_a_larger_buffer_pad_with_their_neighbours_bit_for_bit(
    onednn_products_on: str,
) -> None:
    """onednn_rows multiplies a padded window of the buffer around the rows (forwards, or
    backwards at the buffer's end) instead of copying them next to zero rows: the rows
    come out bit for bit as the zero-padded product's, whatever the neighbours hold
    (NaN included), and a buffer without room falls back to the copy."""
    from vinelpr.sparse.products import onednn_linear, onednn_rows, padded_rows

    calls: list[tuple[int, int]] = []
    linear = onednn_linear()

    def counting(a: torch.Tensor, *args: object) -> torch.Tensor:
        calls.append((a.shape[0], a.data_ptr()))
        return linear(a, *args)

    for m, k, n in ((13, 256, 1024), (1077, 32, 128), (150, 96, 40)):
        rows_and_more, w = _operands(m + 300, k, n, seed=7)
        for start in (0, 5, 300):  # the last start pads backwards
            stop = start + m
            buf = torch.full_like(rows_and_more, float("nan"))  # neighbours: NaN
            buf[start:stop] = rows_and_more[start:stop]
            expected = onednn_mm(buf[start:stop].clone(), w)
            products._State.linear = counting
            try:
                got = onednn_rows(buf, start, stop, w)
            finally:
                products._State.linear = linear
            assert torch.equal(got, expected) and got.shape == (m, n)
            assert not bool(got.isnan().any())
            rows, pointer = calls[-1]
            assert rows == padded_rows(m)  # a window of the buffer, not a copy
            first = (pointer - buf.data_ptr()) // (k * buf.element_size())
            assert 0 <= first <= start and first + rows >= stop
        whole = onednn_rows(rows_and_more[:m], 0, m, w)  # no room around the rows: a copy
        assert torch.equal(whole, onednn_mm(rows_and_more[:m], w))


def test_engine_scratch_rows_keep_the_products_bits(product_kernel: str) -> None:
    """The convolutions gather rows into scratch buffers with room for the row padding;
    the rows after the gathered ones are zeroed before a product reads them (they may hold
    NaN), and the product of the gathered rows has the bits of theirs alone."""
    from vinelpr.sparse.functional import _clear_padding, _product_scratch, forward_rows

    x = torch.randn(40, 8)
    buf = _product_scratch(x, 100, 64)
    assert buf.shape[0] >= 100 and buf.shape[1] == 64
    buf.fill_(float("nan"))
    rows = torch.randn(37, 64)
    buf[:37] = rows
    _clear_padding(buf, 37)
    assert not bool(buf[: min(buf.shape[0], products.padded_rows(37))].isnan().any())
    w = torch.randn(64, 1024)
    assert torch.equal(forward_rows(buf, 0, 37, w), product(rows, w))


@pytest.mark.parametrize("onednn", [True, False])
def test_rows_products_write_and_add_the_bits_of_product(onednn: bool) -> None:
    """rows_product (into a given tensor or a new one) and add_rows_product compute the
    rows of a larger buffer with product's kernel and bits: oneDNN's for large float32
    products when on, torch.mm's (and addmm_'s) otherwise; a small product and a float64
    one stay with torch.mm either way."""
    from vinelpr.sparse.products import add_rows_product, rows_product

    previous = set_onednn_products(onednn)
    try:
        for (m, k, n), dtype in (((600, 64, 96), torch.float32), ((9, 8, 5), torch.float32),
                                 ((600, 64, 96), torch.float64)):  # fmt: skip
            buf, w = _operands(m + 50, k, n, seed=3)
            buf, w = buf.to(dtype), w.to(dtype)
            start, stop = 20, 20 + m
            expected = product(buf[start:stop].clone(), w)
            assert torch.allclose(expected, buf[start:stop] @ w, rtol=1e-4, atol=1e-4)
            assert torch.equal(rows_product(buf, start, stop, w), expected)
            out = torch.full((m, n), float("nan"), dtype=dtype)
            assert rows_product(buf, start, stop, w, out=out) is out
            assert torch.equal(out, expected)
            base = torch.randn(m, n, dtype=dtype)
            added = add_rows_product(base.clone(), buf, start, stop, w)
            if products.uses_onednn(m, k, n) and dtype == torch.float32:
                assert torch.equal(added, base + expected)
            else:
                assert torch.equal(added, base.clone().addmm_(buf[start:stop], w))
            assert torch.allclose(added, base + buf[start:stop] @ w, rtol=1e-4, atol=1e-4)
    finally:
        set_onednn_products(previous)


@pytest.mark.parametrize("onednn", [True, False])
def test_offset_products_keep_the_bits_of_rows_product(onednn: bool) -> None:
    """OffsetProducts (the kernel decided once per convolution) gives every offset the
    bits of rows_product on that offset's weight, with the kernel of the whole product's
    rows, into a given tensor or a new one; for the weights as stored and for their
    transposes (the backward's dL/dy W^T), in float32 (oneDNN for the large offsets when
    on, torch.mm for the small ones) and float64."""
    from vinelpr.sparse.products import OffsetProducts, rows_product

    previous = set_onednn_products(onednn)
    try:
        for dtype in (torch.float32, torch.float64):
            gen = torch.Generator().manual_seed(5)
            weight = torch.randn(4, 64, 96, generator=gen, dtype=dtype)
            for weights in (weight, weight.transpose(1, 2)):
                inner = weights.shape[1]
                buf = torch.randn(700, inner, generator=gen, dtype=dtype)
                multiply = OffsetProducts(weights, buf)
                # a large product, a small one, and a small block of a large one
                for k, (start, stop, rows) in enumerate(
                    ((20, 620, None), (3, 12, None), (30, 40, 600))
                ):
                    expected = rows_product(buf, start, stop, weights[k], rows=rows)
                    assert torch.allclose(
                        expected, buf[start:stop] @ weights[k], rtol=1e-4, atol=1e-4
                    )
                    assert torch.equal(multiply(buf, start, stop, k, rows), expected)
                    out = torch.full_like(expected, float("nan"))
                    assert multiply(buf, start, stop, k, rows, out) is out
                    assert torch.equal(out, expected)
                whole = products.takes_onednn(buf, weights.shape[2], 600)
                assert (multiply.linear_weights is not None) == (whole and dtype == torch.float32)
    finally:
        set_onednn_products(previous)


def _packing_or_skip() -> None:
    if not products.packed_weights_on():
        pytest.skip("this torch cannot pack oneDNN weights")


def test_inference_products_read_packed_weights_with_the_bits_of_the_plain_ones(
    onednn_products_on: str,
) -> None:
    """In inference mode OffsetProducts reads oneDNN's packed weights (made once, kept for
    the next forward) and gives every offset, at every row count, the bits of the plain
    weights' products; outside inference mode (the backward's views) it reads views."""
    from vinelpr.sparse.products import OffsetProducts

    _packing_or_skip()
    gen = torch.Generator().manual_seed(11)
    weight = torch.nn.Parameter(torch.randn(3, 96, 256, generator=gen))
    buf = torch.randn(900, 96, generator=gen)
    expected = {}
    with torch.no_grad():
        plain = OffsetProducts(weight, buf)
        assert isinstance(plain.linear_weights, torch.Tensor)  # views
        for k, (start, stop, rows) in enumerate(((0, 900, None), (17, 100, None), (5, 41, 800))):
            expected[k] = (start, stop, rows, plain(buf, start, stop, k, rows))
    with torch.inference_mode():
        packed = OffsetProducts(weight, buf)
        assert isinstance(packed.linear_weights, tuple)
        assert all(w.is_mkldnn for w in packed.linear_weights)
        for k, (start, stop, rows, want) in expected.items():
            assert torch.equal(packed(buf, start, stop, k, rows), want)
        again = OffsetProducts(weight, buf)
        assert all(a is b for a, b in zip(again.linear_weights, packed.linear_weights, strict=True))
        assert torch.equal(
            again(buf, 0, 900, 0),
            torch.ops.mkldnn._linear_pointwise(buf, weight[0].t(), None, "none", [], ""),
        )


def test_packed_weights_follow_the_weights_and_can_be_turned_off(
    onednn_products_on: str,
) -> None:
    """A weight changed in place (an optimizer step, a loaded checkpoint) is packed again
    before its next inference-mode product; off, the products read the plain weights."""
    from vinelpr.sparse.products import OffsetProducts, packed_weights, set_packed_weights

    _packing_or_skip()
    gen = torch.Generator().manual_seed(12)
    weight = torch.nn.Parameter(torch.randn(2, 64, 128, generator=gen))
    buf = torch.randn(300, 64, generator=gen)
    with torch.inference_mode():
        before = OffsetProducts(weight, buf)(buf, 0, 300, 1)
        first = packed_weights(weight)
    with torch.no_grad():
        weight.mul_(-2.0)
    with torch.inference_mode():
        after = OffsetProducts(weight, buf)(buf, 0, 300, 1)
        second = packed_weights(weight)
        assert second is not first
        torch.testing.assert_close(after, -2.0 * before)
        torch.testing.assert_close(after, buf @ weight[1].detach(), rtol=1e-4, atol=1e-4)
    weight.data = torch.randn(2, 64, 128, generator=gen)  # new data, the same version
    with torch.inference_mode():
        assert packed_weights(weight) is not second
        torch.testing.assert_close(
            OffsetProducts(weight, buf)(buf, 0, 300, 1),
            buf @ weight[1].detach(),
            rtol=1e-4,
            atol=1e-4,
        )
        after = OffsetProducts(weight, buf)(buf, 0, 300, 1)
        # weights made in inference mode have no version to follow: never packed
        assert packed_weights(torch.randn(2, 64, 128)) is None
    previous = set_packed_weights(False)
    try:
        with torch.inference_mode():
            assert packed_weights(weight) is None
            off = OffsetProducts(weight, buf)
            assert isinstance(off.linear_weights, torch.Tensor)
            assert torch.equal(off(buf, 0, 300, 1), after)
    finally:
        set_packed_weights(previous)
