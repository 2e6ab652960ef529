"""Sparse convolutions with 8-bit integer products, for inference on x86-64 CPUs.

A convolution set to ``torch.int8`` products (:meth:`vinelpr.sparse.Conv3d.set_product_dtype`)
runs its forwards without autograd through FBGEMM, the int8 matrix-product library of
torch's x86 CPU wheel:

- one scale and zero point per input tensor: the range ``[min(x, 0), max(x, 0)]`` of the
  features in 128 levels (:func:`input_quantization`), so that 0.0 is exact;
- the weight of every kernel offset quantized symmetrically per output channel to
  -127..127 and packed for FBGEMM once per weight and version (:func:`int8_weights`);
- every product ``rows @ weight[k]`` by
  ``torch.ops.quantized.linear_with_input_q_dq_qweight_dq_output_fp32``: the float32 rows
  quantized with the tensor's scale, summed in int32, returned as float32;
- the per-offset arithmetic whatever the layer's plan: the centre product over every row,
  then for the other offsets one gather of the input rows, a product per offset and one
  ``index_add_`` into the outputs, in groups of offsets whose products fit
  :data:`GROUP_BYTES`, the products shared over the product workers with the centre
  product first, by the float32 engine's joined pass
  (:func:`~vinelpr.sparse.functional.shared_joined_products`).

Seven bits of input and not eight: FBGEMM's AVX2 kernels add pairs of uint8 x int8
products in 16-bit lanes, which saturate with 8-bit inputs; with 7 bits a pair sums to
at most 2 x 128 x 127 < 2^15, so the sums are exact (tested against the quantized
numbers' exact sums; the self-test checks the kernel on every machine). A row's
result does not depend on the other rows of its product (the scale is the tensor's), so
results do not depend on how the rows are split between threads.

The quantized weights are made through torch's quantized tensors
(``torch._make_per_channel_quantized_tensor``), which torch 2.13 marks deprecated: a
self-test on first use (:func:`int8_available`) checks that they and the product are
there and exact, and :func:`require_int8` raises a clear error where they are not.

Measured on a 2-core AMD EPYC with AVX2 (one torch thread and two product workers,
full-size MinkUNeXt-VINE, simulated fused scans, ``benchmarks/bench_precision.py
--precision int8 --per-layer``): per layer 2.12-2.19x faster for the 256 <-> 1024-channel
k3 convolutions, 1.54-1.59x for 192 <-> 768, 1.17-1.38x for 128 <-> 512 and 1.15-1.47x
for the 1x1 and k2 convolutions of 128 x 256 to 320 x 192 channels, but 0.16-1.15x for
those of 128 x 128 channels and fewer (0.98x at most for the k3 ones; the k2 128 x 128
and 1x1 64 x 128 layers, 0.92-1.15x from run to run, are on the edge), where a product's
fixed cost (about 13 us, against 2.6 us for ``torch.mm``) outweighs the faster
arithmetic; hence the layers chosen by :data:`vinelpr.models.precision.INT8_MIN_MATRIX`.
The same script times the whole model and measures what the quantization does to recall.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from torch.utils.weak import WeakIdKeyDictionary

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.functional import _Sides, shared_joined_products
from vinelpr.sparse.kernel_map import KernelMap

__all__ = [
    "ACTIVATION_LEVELS",
    "WEIGHT_LEVELS",
    "Int8Weights",
    "input_quantization",
    "int8_available",
    "int8_conv",
    "int8_pointwise",
    "int8_weights",
    "require_int8",
]

#: The largest quantized input value: 7 bits (see the module docstring).
ACTIVATION_LEVELS = 127
#: The largest magnitude of a quantized weight (symmetric int8).
WEIGHT_LEVELS = 127
#: Bytes of float32 products one group of offsets writes before its scatter (the products
#: of a group stay in the caches; small maps take all their offsets in one group).
GROUP_BYTES = 1 << 23
#: The quantized engine whose kernels the products use.
ENGINE = "fbgemm"
#: Around the products: torch checks every argument of an operator for
#: ``__torch_function__``, and for the packed weight (a script object) that lookup fails
#: through a C++ exception and a formatted error, about 28 us of every product (13 against
#: 41 us for a 1 x 32 x 32 product on a 2-core AVX2 EPYC). The arguments are plain
#: tensors, so the check is switched off (per thread) where the products run.
_plain_arguments = getattr(torch._C, "DisableTorchFunctionSubclass", contextlib.nullcontext)


class _Probe:
    checked = False
    product: Any = None  # the product operator, once it passed the self-test


def _pack(quantized: Tensor, scales: Tensor) -> Any:
    """FBGEMM's packed weight of ``quantized`` (columns, inner) int8 with per-column
    ``scales``."""
    zero_points = torch.zeros(quantized.shape[0], dtype=torch.long)
    previous = torch.backends.quantized.engine
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch 2.13: quantized tensors deprecated
        weight = torch._make_per_channel_quantized_tensor(
            quantized, scales.double(), zero_points, 0
        )
        try:
            torch.backends.quantized.engine = ENGINE
            return torch.ops.quantized.linear_prepack(weight, None)
        finally:
            torch.backends.quantized.engine = previous


def _probe() -> Any:
    """The product operator when this torch has FBGEMM and it computes the exact sums of a
    small 7-bit example, its largest sums included (float32 rounding aside)."""
    try:
        if ENGINE not in torch.backends.quantized.supported_engines:
            return None
        # the overload itself: its call skips the packet's overload resolution (about 5 us)
        product = torch.ops.quantized.linear_with_input_q_dq_qweight_dq_output_fp32.default
        gen = torch.Generator().manual_seed(0)
        levels = torch.randint(0, ACTIVATION_LEVELS + 1, (20, 40), generator=gen)
        quantized = torch.randint(-WEIGHT_LEVELS, WEIGHT_LEVELS + 1, (24, 40), generator=gen)
        # the largest sums the products meet: a row one level above the top (rounding can
        # reach it) against the largest weights, which a 16-bit pair sum must still hold
        levels[0] = ACTIVATION_LEVELS + 1
        quantized[0] = WEIGHT_LEVELS
        quantized[1] = -WEIGHT_LEVELS
        scales = torch.full((24,), 0.5)
        packed = _pack(quantized.to(torch.int8), scales)
        x = (levels - 64).float() * 0.25  # exactly representable: no rounding at all
        result = product(x, 0.25, 64, packed)
        exact = ((levels - 64) @ quantized.t()).double() * 0.125
        if result.shape != exact.shape or not torch.allclose(result.double(), exact, rtol=1e-6):
            return None
        return product
    except (AttributeError, RuntimeError, NotImplementedError):
        return None


def _product_op() -> Any:
    if not _Probe.checked:
        _Probe.product = _probe()
        _Probe.checked = True
    return _Probe.product


def int8_available() -> bool:
    """Whether this torch runs int8 products (FBGEMM, x86-64 CPUs; probed once)."""
    return _product_op() is not None


def require_int8() -> None:
    """Raise a clear error when int8 products cannot run here."""
    if not int8_available():
        raise SparseTensorError(
            "int8 products need torch's FBGEMM kernels and quantized tensors (x86-64 CPUs), "
            "which this torch build lacks or which failed their self-test; use float32"
        )


def input_quantization(x: Tensor) -> tuple[float, int]:
    """``(scale, zero_point)`` of features ``x``: ``[min(x, 0), max(x, 0)]`` in
    ``ACTIVATION_LEVELS + 1`` levels, ``x ~ (q - zero_point) * scale``."""
    if x.numel() == 0:
        return 1.0, 0
    lo, hi = torch.aminmax(x)
    low, high = min(float(lo), 0.0), max(float(hi), 0.0)
    if not (abs(low) < float("inf") and abs(high) < float("inf")):
        raise SparseTensorError("int8 products got features that are not finite")
    span = high - low
    scale = span / ACTIVATION_LEVELS if span > 0 else 1.0
    return scale, min(max(round(-low / scale), 0), ACTIVATION_LEVELS)


@dataclass(frozen=True)
class Int8Weights:
    """A convolution weight (K, C_in, C_out) quantized per offset and output channel:
    ``weight[k] ~ (integers(k) * scales[k, :, None]).t()``, held only as FBGEMM's packed
    copy ``packed[k]`` of each offset's (C_out, C_in) int8 matrix."""

    scales: Tensor
    packed: tuple[Any, ...]

    @property
    def out_channels(self) -> int:
        return int(self.scales.shape[1])

    def integers(self, k: int) -> Tensor:
        """The (C_out, C_in) int8 matrix of offset ``k`` (unpacked from FBGEMM's copy)."""
        weight, _ = torch.ops.quantized.linear_unpack(self.packed[k])
        return weight.int_repr()

    def dequantized(self) -> Tensor:
        """The float32 weight (K, C_in, C_out) these integers stand for."""
        rows = [self.integers(k).float() * self.scales[k, :, None] for k in range(len(self.packed))]
        return torch.stack(rows).transpose(1, 2)


_CACHE: WeakIdKeyDictionary = WeakIdKeyDictionary()


def quantize_weight(weight: Tensor) -> Int8Weights:
    """``weight`` (K, C_in, C_out) quantized and packed, offset by offset (so that the
    float temporaries stay the size of one offset's matrix; uncached, see
    :func:`int8_weights`)."""
    require_int8()
    scales, packed = [], []
    with torch.no_grad():
        for k in range(weight.shape[0]):
            w = weight[k].detach().float().t()  # (C_out, C_in)
            scale = w.abs().amax(dim=1) / WEIGHT_LEVELS
            scale = torch.where(scale > 0, scale, torch.ones_like(scale))
            levels = torch.round(w / scale.unsqueeze(1)).clamp_(-WEIGHT_LEVELS, WEIGHT_LEVELS)
            packed.append(_pack(levels.to(torch.int8).contiguous(), scale))
            scales.append(scale)
    return Int8Weights(torch.stack(scales) if scales else weight.new_empty((0, 0)), tuple(packed))


def int8_weights(weight: Tensor) -> Int8Weights:
    """The int8 copy of ``weight`` (K, C_in, C_out), made on first use and again after the
    weight changes (its version or its data), kept while the weight lives."""
    if weight.device.type != "cpu":
        raise SparseTensorError(f"int8 products run on the CPU, the weight is on {weight.device}")
    version = None if weight.is_inference() else weight._version
    state = (version, weight.data_ptr(), tuple(weight.shape))
    cached = _CACHE.get(weight)
    if cached is not None and cached[0] == state:
        return cached[1]
    made = quantize_weight(weight)
    _CACHE[weight] = (state, made)
    return made


def _check(x: Tensor, weight: Tensor) -> None:
    if torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad):
        raise SparseTensorError("int8 products run without autograd only (inference)")
    if x.dtype != torch.float32:
        raise SparseTensorError(f"int8 products take float32 features, got {x.dtype}")


def int8_pointwise(x: Tensor, weight: Tensor) -> Tensor:
    """A 1x1 convolution ``x @ weight[0]`` with int8 products (float32 result)."""
    _check(x, weight)
    w = int8_weights(weight)
    if x.shape[0] == 0:
        return x.new_zeros((0, w.out_channels))
    scale, zero_point = input_quantization(x)
    with _plain_arguments():
        return _product_op()(x.contiguous(), scale, zero_point, w.packed[0])


def _groups(counts: Sequence[int], offsets: Sequence[int], columns: int) -> list[list[int]]:
    """Consecutive offsets in groups whose float32 products take at most
    :data:`GROUP_BYTES` (an offset larger than that on its own)."""
    groups: list[list[int]] = []
    size = 0
    for k in offsets:
        size_k = counts[k] * columns * 4
        if groups and size + size_k <= GROUP_BYTES:
            groups[-1].append(k)
            size += size_k
        else:
            groups.append([k])
            size = size_k
    return groups


def int8_conv(x: Tensor, weight: Tensor, kmap: KernelMap, transposed: bool) -> Tensor:
    """Apply ``kmap`` (A -> B, or B -> A when ``transposed``) to float32 features ``x``
    with int8 products of ``weight`` (K, C_in, C_out); float32 outputs, no autograd."""
    _check(x, weight)
    sides = _Sides(kmap, transposed)
    if x.shape[0] != sides.n_in:
        raise SparseTensorError(f"expected {sides.n_in} input rows, got {x.shape[0]}")
    w = int8_weights(weight)
    c_in, c_out = weight.shape[1], weight.shape[2]
    x = x.contiguous()
    scale, zero_point = input_quantization(x)
    product_op = _product_op()
    ident = kmap.identity_offset
    centre = w.packed[ident] if ident is not None and sides.n_in else None

    def product(g: Tensor, s: int, e: int, k: int, out: Tensor) -> None:
        out.copy_(product_op(g[s:e], scale, zero_point, w.packed[k]))

    def lead() -> Tensor:
        return product_op(x, scale, zero_point, centre)

    groups = _groups(kmap.counts, sides.offsets(), c_out)
    # the outputs start as zeros, the centre product alone, or the first group's lead
    if centre is None:
        out = x.new_zeros((sides.n_out, c_out))
    elif not groups:
        with _plain_arguments():
            out = lead()
    for g, group in enumerate(groups):
        # the centre product (the outputs' first value) leads the first group's share-out
        led = lead if g == 0 and centre is not None else None
        centre_out, products, out_idx = shared_joined_products(
            x, sides, group, c_out, c_in * c_out, product, led, _plain_arguments
        )
        if centre_out is not None:
            out = centre_out
        out.index_add_(0, out_idx, products)
    return out
