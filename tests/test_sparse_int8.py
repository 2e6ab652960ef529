"""int8 products (vinelpr.sparse.int8) against dense references.

The reference convolves, in float64 with ``F.conv3d``, the numbers the int8 products
stand for: the features rounded to their 128 levels and the weights to their int8 steps.
The products sum those exactly (int32), so the outputs agree up to float32 rounding and
the odd input element that FBGEMM rounds to the neighbouring level; a saturated 16-bit
sum (8-bit inputs on AVX2) would miss by percents.
"""

from __future__ import annotations

import contextlib

import pytest
import torch

from test_sparse_conv import (
    dense_conv,
    dense_conv_transpose,
    random_coords,
    run_with_product_dtype,
)
from vinelpr.sparse import Conv3d, ConvTranspose3d, SparseTensor, SparseTensorError, int8
from vinelpr.sparse.int8 import (
    ACTIVATION_LEVELS,
    input_quantization,
    int8_available,
    int8_conv,
    int8_weights,
)
from vinelpr.sparse.kernel_map import build_kernel_map, kernel_offsets

pytestmark = pytest.mark.skipif(not int8_available(), reason="no FBGEMM int8 products here")


def _levels(x: torch.Tensor) -> torch.Tensor:
    """The features as their quantized levels stand for them, float64."""
    scale, zero_point = input_quantization(x)
    q = torch.round(x.double() / scale).add_(zero_point).clamp_(0, ACTIVATION_LEVELS)
    return (q - zero_point) * scale


def _tolerance(x: torch.Tensor, weight: torch.Tensor, ref: torch.Tensor) -> float:
    """A few inputs one level off (FBGEMM multiplies by the reciprocal of the scale) and
    float32 rounding."""
    scale, _ = input_quantization(x)
    return 4 * scale * float(weight.abs().max()) + 1e-5 * float(ref.abs().max())


def _skewed(n: int, c: int, seed: int) -> torch.Tensor:
    """Features like a GELU's outputs: mostly positive, a long tail, a few negatives."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n, c, generator=gen)
    return torch.nn.functional.gelu(x * 1.5)


@pytest.mark.parametrize(
    ("k", "t", "c_in", "c_out"),
    [(3, 1, 24, 40), (3, 1, 40, 24), (1, 1, 24, 40), (2, 2, 24, 16), (3, 2, 16, 24)],
)
def test_int8_products_match_the_dense_reference_on_quantized_operands(
    k: int, t: int, c_in: int, c_out: int
) -> None:
    coords = random_coords(60 + k + t, (900, 600), extent=12, origin=-6)
    feats = _skewed(coords.shape[0], c_in, k * 10 + t)
    conv = Conv3d(c_in, c_out, k, stride=t)
    full, y = run_with_product_dtype(conv, coords, feats, torch.int8)
    weight = int8_weights(conv.weight).dequantized().double()
    ref = dense_conv(coords, _levels(feats), weight, k, t, 1, y.coords)
    assert float((y.feats.double() - ref).abs().max()) <= _tolerance(feats, weight, ref)
    # against the float32 convolution: the quantization's error, a few percent at most
    error = (y.feats - full.feats).norm() / full.feats.norm()
    assert 0 < float(error) < 3e-2


def test_int8_transposed_products_match_the_dense_reference() -> None:
    fine = random_coords(71, (700, 500), extent=12, origin=-6)
    coarse = Conv3d(1, 1, 2, stride=2)(SparseTensor(fine, torch.ones(fine.shape[0], 1)))
    feats = _skewed(len(coarse), 16, 3)
    up = ConvTranspose3d(16, 8, 2, stride=2)
    up.set_product_dtype(torch.int8)
    with torch.inference_mode():
        y = up(coarse.replace(feats))
    weight = int8_weights(up.weight).dequantized().double()
    ref = dense_conv_transpose(coarse.coords, _levels(feats), weight, 2, 2, 1, fine)
    assert y.feats.dtype == torch.float32
    assert float((y.feats.double() - ref).abs().max()) <= _tolerance(feats, weight, ref)


def test_int8_results_do_not_depend_on_the_product_workers() -> None:
    from vinelpr.sparse import functional, workers

    coords = random_coords(5, (3000, 2000), extent=16)
    x = SparseTensor(coords, _skewed(coords.shape[0], 64, 1))
    conv = Conv3d(64, 96, 3)
    conv.set_product_dtype(torch.int8)
    calls = []
    real = workers.run_split

    def counting(run, items, work):
        calls.append((workers.splits(len(items), work), len(items)))
        return real(run, items, work)

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            serial = conv(x).feats
            workers.set_product_workers(2)
            functional.run_split = counting  # the share-out int8 shares with float32
            split = conv(x).feats
    finally:
        functional.run_split = real
        workers.set_product_workers(1)
        torch.set_num_threads(before)
    assert any(shared for shared, _ in calls)  # the offsets were shared
    # the 26 offsets' products and the centre product, shared too (the first group's lead)
    assert sum(count for _, count in calls) == 27
    assert torch.equal(serial, split)


def _submanifold_case(voxels: int, extent: int, seed: int):
    """Skewed 8-channel features on random voxels, their k3 submanifold map and a random
    (27, 8, 12) weight."""
    coords = random_coords(9, (voxels,), extent=extent)
    x = _skewed(coords.shape[0], 8, seed)
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    return x, kmap, torch.randn(27, 8, 12)


def test_large_maps_scatter_in_groups_of_offsets(monkeypatch) -> None:
    x, kmap, weight = _submanifold_case(1500, 12, 2)
    with torch.no_grad():
        whole = int8_conv(x, weight, kmap, transposed=False)
        monkeypatch.setattr(int8, "GROUP_BYTES", 1)  # every offset on its own
        grouped = int8_conv(x, weight, kmap, transposed=False)
    assert torch.equal(whole, grouped)


def test_the_products_leave_torch_function_dispatch_as_they_found_it() -> None:
    """The products switch torch's __torch_function__ check off only around themselves:
    the same results as with the check on, and a tensor subclass's override still runs
    afterwards on this thread."""
    x, kmap, weight = _submanifold_case(400, 10, 3)
    with torch.no_grad():
        fast = int8_conv(x, weight, kmap, transposed=False)
    assert torch._C._is_torch_function_enabled()

    seen: list[str] = []

    class Tagged(torch.Tensor):
        @classmethod
        def __torch_function__(cls, func, types, args=(), kwargs=None):
            seen.append(getattr(func, "__name__", str(func)))
            return super().__torch_function__(func, types, args, kwargs or {})

    torch.ones(2).as_subclass(Tagged).sum()
    assert "sum" in seen
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(int8, "_plain_arguments", contextlib.nullcontext)
        with torch.no_grad():
            checked = int8_conv(x, weight, kmap, transposed=False)
    assert torch.equal(fast, checked)


def test_the_int8_weights_follow_the_weight() -> None:
    conv = Conv3d(4, 5, 3)
    first = int8_weights(conv.weight)
    assert int8_weights(conv.weight) is first  # cached
    integers = first.integers(26)
    assert integers.dtype == torch.int8 and integers.shape == (5, 4)
    assert int(integers.abs().max()) == int8.WEIGHT_LEVELS  # each column's largest weight
    step = first.scales.unsqueeze(1)  # (K, 1, C_out)
    assert bool(((first.dequantized() - conv.weight.detach()).abs() <= step / 2 + 1e-7).all())
    with torch.no_grad():
        conv.weight.mul_(2.0)  # an in-place change (an optimiser step, a load)
    second = int8_weights(conv.weight)
    assert second is not first
    torch.testing.assert_close(second.scales, 2 * first.scales)


def test_input_quantization_keeps_zero_exact() -> None:
    x = torch.tensor([[-0.5, 0.0, 2.0], [1.0, 0.25, -0.1]])
    scale, zero_point = input_quantization(x)
    assert scale == pytest.approx(2.5 / ACTIVATION_LEVELS)
    assert zero_point == round(0.5 / scale)
    assert input_quantization(torch.full((3, 2), 0.0)) == (1.0, 0)
    assert input_quantization(torch.rand(4, 3))[1] == 0  # non-negative: no negative levels


def test_bad_int8_inputs_raise_clear_errors() -> None:
    coords = random_coords(1, (200,), extent=8)
    kmap = build_kernel_map(coords, coords, 1, kernel_offsets(3), same=True)
    weight = torch.randn(27, 4, 6)
    x = torch.randn(coords.shape[0], 4)
    with torch.no_grad():
        with pytest.raises(SparseTensorError, match="not finite"):
            int8_conv(x.index_fill(0, torch.tensor([3]), float("nan")), weight, kmap, False)
        with pytest.raises(SparseTensorError, match="float32"):
            int8_conv(x.double(), weight, kmap, False)
        with pytest.raises(SparseTensorError, match="input rows"):
            int8_conv(x[:-1], weight, kmap, False)
    with pytest.raises(SparseTensorError, match="inference"):
        int8_conv(x.requires_grad_(True), weight, kmap, False)
    with pytest.raises(SparseTensorError, match="on the CPU"):  # a model moved to a GPU
        int8_weights(torch.empty(27, 4, 6, device="meta"))


def test_int8_products_refuse_clearly_where_fbgemm_is_missing(monkeypatch) -> None:
    monkeypatch.setattr(int8._Probe, "checked", True)
    monkeypatch.setattr(int8._Probe, "product", None)
    with pytest.raises(SparseTensorError, match="FBGEMM"):
        Conv3d(4, 5, 3).set_product_dtype(torch.int8)


def test_int8_precision_picks_the_wide_layers_of_the_full_size_model() -> None:
    """By default int8 takes the convolutions of at least 2^15 weights per kernel offset:
    the full-size model's k3 layers from 128 <-> 512 channels up, its 1x1 layers of
    128 x 256 and 320 x 192, and its k2 transposed layers onto stride 8 and 4."""
    from vinelpr.models import build_model
    from vinelpr.models.precision import INT8_MIN_MATRIX, set_product_precision
    from vinelpr.sparse.conv import _ConvBase

    model = build_model("minkunext_vine").eval()
    assert set_product_precision(model, "int8") == 12
    convs = [m for m in model.modules() if isinstance(m, _ConvBase)]
    chosen = sorted(tuple(m.weight.shape) for m in convs if m.product_dtype == torch.int8)
    assert chosen == [
        (1, 128, 256),
        (1, 128, 256),
        (1, 320, 192),
        (1, 320, 192),
        (8, 192, 192),
        (8, 256, 192),
        (27, 128, 512),
        (27, 192, 768),
        (27, 256, 1024),
        (27, 512, 128),
        (27, 768, 192),
        (27, 1024, 256),
    ]
    kept = [m.weight.shape for m in convs if m.product_dtype is None]
    assert kept and all(shape[1] * shape[2] < INT8_MIN_MATRIX for shape in kept)
    # explicit thresholds replace the default: all weights, then per offset as well
    assert set_product_precision(model, "int8", min_weights=1 << 21) == 4
    assert set_product_precision(model, "int8", min_weights=1 << 20, min_matrix=1 << 16) == 6
    assert set_product_precision(model, "int8", min_weights=0) == len(convs)
    assert set_product_precision(model, "float32") == 0
