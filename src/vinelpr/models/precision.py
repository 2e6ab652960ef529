"""Reduced-precision inference: the sparse convolutions' products in bfloat16.

The features, norms, pooling and every sum stay in float32; only the matrix products of
the sparse convolutions read bfloat16 copies of their inputs and weights (made once per
weight, see :meth:`vinelpr.sparse.Conv3d.set_product_dtype`). On CPUs with native
bfloat16 products (AVX512-BF16 or AMX) those run faster than in float32 (1.2-2x per
product against oneDNN's float32 kernel on the development machine's AVX512-BF16, whose
casts leave the full-size forward 1.02-1.11x faster; ``benchmarks/bench_precision.py``);
elsewhere they may be slower. Forwards that autograd records (training) keep float32.
"""

from __future__ import annotations

import torch
from torch import nn

from vinelpr.sparse.conv import _ConvBase

__all__ = ["PRECISIONS", "native_bfloat16", "set_product_precision"]

#: Product precisions by name (None: the weights' own dtype).
PRECISIONS: dict[str, torch.dtype | None] = {"float32": None, "bfloat16": torch.bfloat16}
#: Convolutions with fewer weights keep float32 products: there the casts and the
#: bfloat16 kernels' set-up cost more than the products save (measured per layer on the
#: full-size MinkUNeXt-VINE, simulated fused scans, 1 torch thread + 2 product workers:
#: 0.66-0.95x for layers of 0.1 M weights or fewer, 1.2-3x from 0.3 M up).
MIN_WEIGHTS = 1 << 18


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices natively (AVX512-BF16 or AMX)."""
    cpu = getattr(torch, "cpu", None)
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def set_product_precision(model: nn.Module, precision: str, min_weights: int | None = None) -> int:
    """Run the products of the sparse convolutions of ``model`` with at least
    ``min_weights`` weights (default :data:`MIN_WEIGHTS`) in ``precision`` (``float32``
    or ``bfloat16``) when no autograd records them; the others, and every one with
    ``float32``, use float32. Returns how many convolutions run in ``precision``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    if min_weights is None:
        min_weights = MIN_WEIGHTS
    count = 0
    for conv in (m for m in model.modules() if isinstance(m, _ConvBase)):
        chosen = PRECISIONS[precision] if conv.weight.numel() >= min_weights else None
        conv.set_product_dtype(chosen)
        count += chosen is not None
    return count
