"""Which arithmetic runs a convolution: parent slots, gathered offsets, products first or
per-offset pairs."""

from __future__ import annotations

import torch
from torch import Tensor

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.functional import COL2IM, conv_slots, sparse_conv
from vinelpr.sparse.kernel_map import KernelMap, ParentMap, as_kernel_map

ALGORITHMS = ("auto", "pairs", "im2col", "col2im", "slots")
#: ``auto`` gathers (im2col) every offset on inputs with at most this many channels.
IM2COL_MAX_CHANNELS = 4
#: ``auto`` gathers an offset only when at least this fraction of its neighbours exists.
GATHER_MIN_DENSITY = 0.3
#: ``auto`` gathers only when the gathered side has at least this many rows (below, the
#: products are too small to pay for computing on missing neighbours).
GATHER_MIN_ROWS = 1000
#: ``auto`` uses parent slots when at least this fraction of the child cells is active.
SLOT_MIN_OCCUPANCY = 0.2
#: ``auto`` computes a forward products first (col2im) only when at least this fraction
#: of the (output, offset) neighbours exists ...
COL2IM_MIN_DENSITY = 0.5
#: ... and its (inputs x offsets x output channels) products take at most this many bytes
#: (they stay in the caches: beyond, per-offset pairs win).
COL2IM_MAX_BYTES = 1 << 23


def products_first(kmap: KernelMap, c_in: int, c_out: int, transposed: bool, feats: Tensor) -> bool:
    """Whether ``auto`` runs the forward products first (col2im).

    One (n_in, C_in) @ (C_in, K * C_out) product and a gather of the narrow output side
    replace the per-offset gathers of the wide input, their small products and a scatter.
    It pays a little for wide inputs and narrow outputs on dense maps whose products stay
    in the caches, where the one product can use a second torch thread; CPU only.
    Measured on 2 CPU cores, 128 -> 32 channels, k3: MinkUNeXt-VINE's layer on 2,058
    voxels 2.5 against 2.6 ms (the 10k-voxel network 2 % faster, interleaved); 2,000
    vineyard voxels 3.3-3.5 against 3.0-3.9 ms; 5,000 voxels 9.1 against 6.7 ms (so the
    products are capped at :data:`COL2IM_MAX_BYTES`); on one thread 5.6 against 4.3 ms.
    """
    if feats.device.type != "cpu" or torch.get_num_threads() < 2 or c_in <= c_out:
        return False
    kv = kmap.kernel_volume
    n_in, n_out = (kmap.n_b, kmap.n_a) if transposed else (kmap.n_a, kmap.n_b)
    if kv == 1 or n_out < GATHER_MIN_ROWS:
        return False
    if n_in * kv * c_out * feats.element_size() > COL2IM_MAX_BYTES:
        return False
    return kmap.num_pairs >= COL2IM_MIN_DENSITY * n_out * kv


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
    :func:`choose_plans`, with the forward products first where :func:`products_first`
    says so; ``pairs`` and ``im2col`` force one arithmetic for every offset, ``col2im``
    computes the forward products first (and the backward as ``auto`` would).
    """
    if algorithm == "slots" or (
        algorithm == "auto" and isinstance(kmap, ParentMap) and kmap.occupancy >= SLOT_MIN_OCCUPANCY
    ):
        if not isinstance(kmap, ParentMap):
            raise SparseTensorError("algorithm 'slots' needs kernel_size == stride (even)")
        return conv_slots(feats, weight, kmap, transposed)
    pairs = as_kernel_map(kmap)
    if algorithm in ("auto", COL2IM):
        c_in, c_out = weight.shape[1], weight.shape[2]
        forward, backward = choose_plans(pairs, c_in, c_out, transposed)
        if algorithm == COL2IM or products_first(pairs, c_in, c_out, transposed, feats):
            return sparse_conv(feats, weight, pairs, transposed, COL2IM, backward)
        return sparse_conv(feats, weight, pairs, transposed, forward, backward)
    mode = "gather" if algorithm == "im2col" else "pairs"
    return sparse_conv(feats, weight, pairs, transposed, mode, mode)
