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
  (:mod:`vinelpr.sparse.int8`), for the widest layers only (:data:`INT8_MIN_WEIGHTS`).

``benchmarks/bench_precision.py`` measures the speed and the recall of both.
"""

from __future__ import annotations

import torch
from torch import nn

from vinelpr.sparse.conv import _ConvBase
from vinelpr.sparse.int8 import int8_weights, require_int8

__all__ = [
    "DEFAULT_MIN_WEIGHTS",
    "INT8_MIN_WEIGHTS",
    "PRECISIONS",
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
#: int8 products only for convolutions with at least this many weights: MinkUNeXt-VINE's
#: k3 convolutions of 192 <-> 768 and 256 <-> 1024 channels (4.0 M and 7.1 M weights),
#: 1.18-1.61x faster per layer on a 2-core AVX2 EPYC, and not those of 128 <-> 512 (1.8 M,
#: 0.86-0.92x) or fewer channels (:mod:`vinelpr.sparse.int8`).
INT8_MIN_WEIGHTS = 1 << 21
#: The default ``min_weights`` of each reduced precision.
DEFAULT_MIN_WEIGHTS = {"bfloat16": MIN_WEIGHTS, "int8": INT8_MIN_WEIGHTS}


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices natively (AVX512-BF16 or AMX)."""
    cpu = getattr(torch, "cpu", None)
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def set_product_precision(model: nn.Module, precision: str, min_weights: int | None = None) -> int:
    """Run the products of the sparse convolutions of ``model`` with at least
    ``min_weights`` weights (default: :data:`DEFAULT_MIN_WEIGHTS` of the precision) in
    ``precision`` (``float32``, ``bfloat16`` or ``int8``) when no autograd records them;
    the others, and every one with ``float32``, use float32. int8 weights are quantized
    here, not in the first forward. Returns how many convolutions run in ``precision``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    if min_weights is None:
        min_weights = DEFAULT_MIN_WEIGHTS.get(precision, MIN_WEIGHTS)
    dtype = PRECISIONS[precision]
    if dtype == torch.int8:
        require_int8()
    count = 0
    for conv in (m for m in model.modules() if isinstance(m, _ConvBase)):
        chosen = dtype if conv.weight.numel() >= min_weights else None
        conv.set_product_dtype(chosen)
        if chosen == torch.int8:
            int8_weights(conv.weight)
        count += chosen is not None
    return count
