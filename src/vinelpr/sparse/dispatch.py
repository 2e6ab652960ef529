"""Which arithmetic runs a convolution: parent slots, gathered offsets or per-offset pairs."""

from __future__ import annotations

from torch import Tensor

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.functional import conv_slots, sparse_conv
from vinelpr.sparse.kernel_map import KernelMap, ParentMap

ALGORITHMS = ("auto", "pairs", "im2col", "slots")
#: ``auto`` gathers (im2col) every offset on inputs with at most this many channels.
IM2COL_MAX_CHANNELS = 4
#: ``auto`` gathers an offset only when at least this fraction of its neighbours exists.
GATHER_MIN_DENSITY = 0.3
#: ``auto`` gathers only when the gathered side has at least this many rows (below, the
#: products are too small to pay for computing on missing neighbours).
GATHER_MIN_ROWS = 1000
#: ``auto`` uses parent slots when at least this fraction of the child cells is active.
SLOT_MIN_OCCUPANCY = 0.2


def choose_plans(
    kmap: KernelMap, c_in: int, c_out: int, transposed: bool
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Offsets to gather in the forward and in the backward pass (the rest go per offset).

    Gathering moves the gathered side's rows once per (row, offset), missing neighbours
    included, and saves the scatter of the other side; it pays when the gathered side is
    the narrow one (forward: C_in <= C_out, backward: C_out <= C_in), the offset is dense
    enough and there are enough rows for large products. Inputs with a handful of
    channels (the first layer) gather every offset in both passes.
    """
    kv = kmap.kernel_volume
    if kv == 1:
        return (), ()
    ident = kmap.identity_offset
    if c_in <= IM2COL_MAX_CHANNELS:  # gather every offset (the full table, nothing to count)
        every = tuple(k for k in range(kv) if k != ident)
        return every, every
    n_in, n_out = (kmap.n_b, kmap.n_a) if transposed else (kmap.n_a, kmap.n_b)

    def dense(rows: int) -> tuple[int, ...]:
        if rows < GATHER_MIN_ROWS:
            return ()
        counts = kmap.counts
        return tuple(k for k in range(kv) if k != ident and counts[k] >= GATHER_MIN_DENSITY * rows)

    forward = dense(n_out) if c_in <= c_out else ()
    backward = dense(n_in) if c_out <= c_in else ()
    return forward, backward


def convolve(
    feats: Tensor,
    weight: Tensor,
    kmap: KernelMap | ParentMap,
    algorithm: str,
    transposed: bool,
) -> Tensor:
    """One convolution with the arithmetic ``algorithm`` names (``auto``: chosen per map).

    ``auto`` uses parent slots for dense kernel == stride maps and otherwise the plans of
    :func:`choose_plans`; ``pairs`` and ``im2col`` force one arithmetic for every offset.
    """
    if algorithm == "slots" or (
        algorithm == "auto" and isinstance(kmap, ParentMap) and kmap.occupancy >= SLOT_MIN_OCCUPANCY
    ):
        if not isinstance(kmap, ParentMap):
            raise SparseTensorError("algorithm 'slots' needs kernel_size == stride (even)")
        return conv_slots(feats, weight, kmap, transposed)
    pairs = kmap.kernel_map() if isinstance(kmap, ParentMap) else kmap
    if algorithm == "auto":
        plans = choose_plans(pairs, weight.shape[1], weight.shape[2], transposed)
        return sparse_conv(feats, weight, pairs, transposed, *plans)
    mode = "gather" if algorithm == "im2col" else "pairs"
    return sparse_conv(feats, weight, pairs, transposed, mode, mode)
