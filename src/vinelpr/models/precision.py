"""Reduced-precision inference: the sparse convolutions' products in bfloat16 or int8.

The features, norms, pooling and every sum stay in float32; only the matrix products of
the large sparse convolutions run in reduced precision (see
:meth:`vinelpr.sparse.Conv3d.set_product_dtype`); forwards that autograd records
(training) keep float32.

- ``bfloat16``: bfloat16 copies of the inputs and weights (made once per weight). On CPUs
  with native bfloat16 products (AVX512-BF16 or AMX) those run faster than in float32
  (1.2-2x per product against oneDNN's float32 kernel on the development machine's
  AVX512-BF16, whose casts leave the full-size forward 1.02-1.11x faster); elsewhere
  they may be slower.
- ``int8``: 7-bit inputs and int8 weights through FBGEMM on x86-64 CPUs
  (:mod:`vinelpr.sparse.int8`), for the wide layers only (:data:`INT8_MIN_MATRIX`).

``benchmarks/bench_precision.py`` measures the speed and the recall of both.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from vinelpr.sparse.conv import _ConvBase
from vinelpr.sparse.int8 import int8_weights, require_int8

__all__ = [
    "DEFAULT_CHOICE",
    "INT8_MIN_MATRIX",
    "PRECISIONS",
    "LayerChoice",
    "layer_choice",
    "native_bfloat16",
    "set_product_precision",
]

#: Product precisions by name (None: the weights' own dtype).
PRECISIONS: dict[str, torch.dtype | None] = {
    "float32": None,
    "bfloat16": torch.bfloat16,
    "int8": torch.int8,
}
#: Convolutions with fewer weights keep float32 products: there the casts and the
#: bfloat16 kernels' set-up cost more than the products save (measured per layer on the
#: full-size MinkUNeXt-VINE, simulated fused scans, 1 torch thread + 2 product workers:
#: 0.66-0.95x for layers of 0.1 M weights or fewer, 1.2-3x from 0.3 M up).
MIN_WEIGHTS = 1 << 18
#: int8 products only for convolutions whose matrix per kernel offset (C_in x C_out) has at
#: least this many weights. Measured per layer on the full-size MinkUNeXt-VINE (2-core AVX2
#: EPYC, simulated fused scans, 1 torch thread + 2 product workers, ``bench_precision.py
#: --precision int8 --per-layer``), int8 against float32: 2.12-2.19x for 256 <-> 1024
#: channels, 1.54-1.59x for 192 <-> 768, 1.17-1.38x for 128 <-> 512, 1.15-1.47x for the
#: 1x1 and k2 convolutions of 128 x 256 to 320 x 192, but 0.16-1.15x for 128 x 128 and
#: narrower (the k2 128 x 128 and 1x1 64 x 128 layers 0.92-1.15x from run to run, on the
#: edge), where each product's fixed cost (about 13 us, 2.6 us with ``torch.mm``)
#: outweighs its faster arithmetic (:mod:`vinelpr.sparse.int8`).
INT8_MIN_MATRIX = 1 << 15


@dataclass(frozen=True)
class LayerChoice:
    """Which convolutions take a reduced precision: those with at least ``min_weights``
    weights in all and at least ``min_matrix`` in each kernel offset's (C_in, C_out)
    matrix."""

    min_weights: int = 0
    min_matrix: int = 0

    def takes(self, weight: torch.Tensor) -> bool:
        """Whether a convolution of ``weight`` (K, C_in, C_out) takes the precision."""
        matrix = int(weight.shape[1]) * int(weight.shape[2])
        return weight.numel() >= self.min_weights and matrix >= self.min_matrix

    def __str__(self) -> str:
        parts = []
        if self.min_weights:
            parts.append(f"at least {self.min_weights:,} weights")
        if self.min_matrix:
            parts.append(f"at least {self.min_matrix:,} weights per kernel offset")
        return " and ".join(parts) or "every convolution"


#: The default choice of convolutions of each reduced precision.
DEFAULT_CHOICE = {
    "bfloat16": LayerChoice(min_weights=MIN_WEIGHTS),
    "int8": LayerChoice(min_matrix=INT8_MIN_MATRIX),
}


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices natively (AVX512-BF16 or AMX)."""
    cpu = getattr(torch, "cpu", None)
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def set_product_precision(
    model: nn.Module,
    precision: str,
    min_weights: int | None = None,
    min_matrix: int | None = None,
) -> int:
    """Run the products of the sparse convolutions of ``model`` with at least
    ``min_weights`` weights and ``min_matrix`` weights per kernel offset (both None: the
    precision's :data:`DEFAULT_CHOICE`) in ``precision`` (``float32``, ``bfloat16`` or
    ``int8``) when no autograd records them; the others, and every one with ``float32``,
    use float32. int8 weights are quantized here, not in the first forward. Returns how
    many convolutions run in ``precision``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    choice = layer_choice(precision, min_weights, min_matrix)
    dtype = PRECISIONS[precision]
    if dtype == torch.int8:
        require_int8()
    count = 0
    for conv in (m for m in model.modules() if isinstance(m, _ConvBase)):
        chosen = dtype if choice.takes(conv.weight) else None
        conv.set_product_dtype(chosen)
        if chosen == torch.int8:
            int8_weights(conv.weight)
        count += chosen is not None
    return count


def layer_choice(
    precision: str, min_weights: int | None = None, min_matrix: int | None = None
) -> LayerChoice:
    """The convolutions ``precision`` takes: the given thresholds, or its default."""
    if min_weights is None and min_matrix is None:
        return DEFAULT_CHOICE.get(precision, LayerChoice())
    return LayerChoice(min_weights or 0, min_matrix or 0)
