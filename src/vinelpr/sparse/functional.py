"""Sparse convolution arithmetic as autograd functions over kernel maps.

A convolution over a :class:`KernelMap` splits its kernel offsets in two groups, chosen
separately for the forward and the backward pass (a *plan*):

- gathered offsets (im2col): for a block of output rows, the neighbours at those offsets
  are gathered into one (rows, |S| * C_in) matrix (missing neighbours read a zero row)
  and multiplied in a single product. No scatter and large products, at the price of
  computing on missing neighbours: best for dense offsets and a narrow gathered side.
- the other offsets, per offset: gather the paired input rows -> matrix product ->
  ``index_add_`` into the outputs. Exact work, one scatter per offset; the passes run
  block by block over the outputs (block-major) so the rows they touch stay in cache.

A third forward design computes products first (*col2im*): every input row times the
weights of every offset in one (n_in, C_in) @ (C_in, K * C_out) product, then each output
row sums the product rows of its neighbours, gathered through the output side's table.
Like im2col it computes on missing neighbours, but it gathers the narrow output side,
needs no scatter and runs one large product: best for wide inputs and narrow outputs on
dense maps, where the per-offset products are too small to use a second thread.

The backward pass mirrors this: output gradients are gathered per input row for the
gathered offsets, which yields the input and the weight gradient from one matrix; when
only the weight gradient is wanted and C_in < C_out, the forward columns are gathered
again instead. The centre of a submanifold map is always a plain dense product.

Kernel == stride maps (k2 s2) use parent *slots*: every fine voxel owns one slot of its
parent's (K * C_in) row, so the convolution is a copy and a single product.

On CPUs, maps whose per-offset rows are small (the coarse levels of a network) gather
and scatter all their offsets at once, one product per offset in between: the cost of
an operation, not its work, dominates there.

A weight in another floating dtype than the features (bfloat16, see
:meth:`vinelpr.sparse.Conv3d.set_product_dtype`) runs the products in that dtype, without
autograd: the input is cast once, the rows are gathered and multiplied in that dtype and
every result is added into float32 outputs.

Weights are (K, C_in, C_out). The backward passes are hand-written and memory-lean: only
the input features and the weight are saved. Results do not depend on thread scheduling
or on atomics: on CUDA every scatter writes each row at most once per call, and the
joined CPU scatter adds colliding rows in index order. Scratch buffers are allocated
once per call and reused block by block; on CPUs they have room for the row padding of
the float32 products (:func:`~vinelpr.sparse.products.onednn_rows`), so gathered rows
are multiplied where they lie.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor
from torch.autograd import Function
from torch.autograd.function import once_differentiable

from vinelpr.sparse.kernel_map import DENSE_LIMIT, KernelMap, ParentMap
from vinelpr.sparse.products import (
    OffsetProducts,
    add_rows_product,
    padded_rows,
    product,
    rows_product,
    takes_onednn,
)
from vinelpr.sparse.workers import product_workers, run_split, sharing, splits

#: Target size in bytes of one block of gathered rows per CPU thread (stays in the caches;
#: with more threads the blocks grow, so each parallel operation has enough work).
BLOCK_BYTES = 1 << 21
#: Fewest rows per block.
MIN_BLOCK_ROWS = 128
#: Most voxels per block (per CPU thread) in the per-offset passes.
PAIR_BLOCK_MAX_ROWS = 4096
#: Size budget in bytes of one block of the per-offset passes (per CPU thread), larger
#: than ``BLOCK_BYTES``: measured faster for 128-channel rows. Up to 128 float32 channels
#: the row cap above decides.
PAIR_BLOCK_BYTES = 1 << 23
#: On CPUs, the per-offset passes gather and scatter the rows of all their offsets at once
#: (one operation instead of one per offset) when those rows take at most this many
#: bytes per thread: small maps, where the per-operation cost dominates.
JOINED_MAX_BYTES = 1 << 22

Plan = tuple[int, ...]
#: The forward plan that computes every offset products first.
COL2IM = "col2im"


def _parallelism(device: torch.device) -> int:
    """How many times larger blocks get: the CPU thread count (8 on accelerators)."""
    return torch.get_num_threads() if device.type == "cpu" else 8


def _block_rows(row_bytes: int, n: int, device: torch.device) -> int:
    rows = BLOCK_BYTES * _parallelism(device) // max(row_bytes, 1)
    return max(1, min(n, max(MIN_BLOCK_ROWS, rows)))


def _padded(x: Tensor) -> Tensor:
    """x with one zero row appended (the target of missing neighbours)."""
    return torch.cat([x, x.new_zeros((1, x.shape[1]))], 0)


def _gather(src: Tensor, index: Tensor, out: Tensor) -> Tensor:
    """``src[index]`` written into ``out`` (a flat gather when rows hold one value)."""
    if src.shape[1] == 1:
        torch.index_select(src.view(-1), 0, index, out=out.view(-1))
        return out
    return torch.index_select(src, 0, index, out=out)


#: Reduced-precision products run on row counts rounded up to a multiple of this (zero
#: rows added): their kernels are set up once per shape (about 0.4 ms for bfloat16 on the
#: CPU), and every scan brings new row counts.
PRODUCT_ROW_BUCKET = 32


def forward_mm(a: Tensor, b: Tensor, out: Tensor | None = None) -> Tensor:
    """``a @ b`` (into ``out`` when given) for a forward product (float32:
    :func:`~vinelpr.sparse.products.product`); reduced-precision operands run on rows
    padded to a multiple of :data:`PRODUCT_ROW_BUCKET`."""
    if a.dtype == torch.float32:
        return product(a, b, out=out)
    m = a.shape[0]
    pad = -m % PRODUCT_ROW_BUCKET
    if a.dtype == torch.float64 or pad == 0 or a.device.type != "cpu":
        return torch.mm(a, b, out=out)
    padded = torch.cat([a, a.new_zeros((pad, a.shape[1]))])
    result = torch.mm(padded, b)[:m]
    return result if out is None else out.copy_(result)


def forward_rows(
    source: Tensor,
    start: int,
    stop: int,
    b: Tensor,
    out: Tensor | None = None,
    rows: int | None = None,
) -> Tensor:
    """``source[start:stop] @ b`` as :func:`forward_mm` computes it; float32 products pad
    their rows with the neighbouring rows of ``source`` where it has them and take the
    kernel of ``rows`` rows (:func:`~vinelpr.sparse.products.rows_product`)."""
    if source.dtype == torch.float32:
        return rows_product(source, start, stop, b, out=out, rows=rows)
    return forward_mm(source[start:stop], b, out)


def _offset_products(weight: Tensor, x: Tensor) -> Callable[..., Tensor]:
    """``(source, start, stop, k, rows=None, out=None) -> source[start:stop] @ weight[k]``
    for a forward's per-offset products, as :func:`forward_rows` computes them
    (:class:`~vinelpr.sparse.products.OffsetProducts` unless the products run in reduced
    precision)."""
    if x.dtype in (torch.float32, torch.float64):
        return OffsetProducts(weight, x)

    def reduced(
        source: Tensor,
        start: int,
        stop: int,
        k: int,
        rows: int | None = None,
        out: Tensor | None = None,
    ) -> Tensor:
        return forward_rows(source, start, stop, weight[k], out, rows)

    return reduced


def _product_scratch(x: Tensor, rows: int, width: int) -> Tensor:
    """A scratch buffer for up to ``rows`` rows of ``width`` to multiply, with room for
    the row padding of float32 CPU products (:func:`~vinelpr.sparse.products.padded_rows`
    rows; see :func:`_clear_padding`)."""
    if x.dtype == torch.float32 and x.device.type == "cpu":
        rows = padded_rows(rows)
    return x.new_empty((rows, width))


def _clear_padding(buf: Tensor, rows: int) -> None:
    """Zero the rows after the first ``rows`` of a :func:`_product_scratch` buffer that a
    padded product of them reads (they may hold no numbers yet; their results are
    dropped)."""
    end = min(padded_rows(rows), buf.shape[0])
    if end > rows and buf.dtype == torch.float32:
        buf[rows:end].zero_()


def _accumulate(out: Tensor, products: Tensor) -> Tensor:
    """``products`` in the outputs' dtype (a view when they already are)."""
    return products if products.dtype == out.dtype else products.to(out.dtype)


class _Sides:
    """Index views of a kernel map used forwards (A -> B) or transposed (B -> A)."""

    def __init__(self, kmap: KernelMap, transposed: bool) -> None:
        self.kmap = kmap
        self.transposed = transposed
        self.n_in, self.n_out = (kmap.n_b, kmap.n_a) if transposed else (kmap.n_a, kmap.n_b)
        self.in_side, self.out_side = ("b", "a") if transposed else ("a", "b")

    def pair(self, k: int) -> tuple[Tensor, Tensor] | None:
        """(in_idx, out_idx) of offset k, None when empty or the identity."""
        p = self.kmap.pairs(k)
        if p is None:
            return None
        return (p[1], p[0]) if self.transposed else p

    def joined(self, offsets: tuple[int, ...]) -> tuple[Tensor, Tensor, list[int]]:
        """(in_idx, out_idx, bounds) of ``offsets`` one after another."""
        a, b, bounds = self.kmap.joined_pairs(offsets)
        return (b, a, bounds) if self.transposed else (a, b, bounds)

    def offsets(self) -> list[int]:
        """Offsets with at least one pair, the identity excluded."""
        ident = self.kmap.identity_offset
        return [k for k, c in enumerate(self.kmap.counts) if c and k != ident]


def _weights(weight: Tensor, plan: Plan) -> Tensor:
    """The weights of the planned offsets, (|S|, C_in, C_out), a view when contiguous."""
    if plan == tuple(range(plan[0], plan[0] + len(plan))):
        return weight[plan[0] : plan[0] + len(plan)]
    return weight.index_select(0, torch.tensor(plan, device=weight.device))


# --------------------------------------------------------------------------- pairs


def _pair_slices(
    sides: _Sides, offsets: list[int], block_side: str, rows: int, min_blocks: int = 1
) -> tuple[list[list], int]:
    """(offset, in_idx, out_idx) slices of at most ``rows`` pairs, grouped by block, and
    the longest slice.

    Block-major when the map allows it: all offsets of one block of ``rows`` consecutive
    ``block_side`` voxels before the next block, so the rows they touch stay in cache;
    the slices of distinct blocks touch distinct ``block_side`` rows. Few blocks are
    merged into one (fewer, larger operations beat cache locality), but into no fewer
    than ``min_blocks``. Without block order (unsorted coordinates) all slices form one
    group, offset by offset.
    """
    n = sides.kmap.n_b if block_side == "b" else sides.kmap.n_a
    if n <= 4 * rows:
        rows = max(-(-n // max(min_blocks, 1)), 1)
    splits = sides.kmap.blocks(block_side, rows)
    groups: list[list] = []
    if splits is None:
        serial = []
        for k in offsets:
            i, o = sides.pair(k)
            for s in range(0, i.numel(), rows):
                serial.append((k, i[s : s + rows], o[s : s + rows]))
        groups.append(serial)
    else:
        for j in range(len(splits[0]) - 1):
            block = []
            for k in offsets:
                lo, hi = splits[k][j], splits[k][j + 1]
                if lo < hi:
                    i, o = sides.pair(k)
                    block.append((k, i[lo:hi], o[lo:hi]))
            if block:
                groups.append(block)
    longest = max((sl[1].numel() for group in groups for sl in group), default=0)
    return groups, longest


def _pair_rows(channels: int, x: Tensor) -> int:
    """Voxels per block in the per-offset passes (their input rows fit in the caches)."""
    scale = _parallelism(x.device)
    rows = PAIR_BLOCK_BYTES * scale // (4 * channels * x.element_size())
    return max(MIN_BLOCK_ROWS, min(PAIR_BLOCK_MAX_ROWS * scale, rows))


def _add_weight_grad(gw: Tensor, done: list[bool], k: int, xi: Tensor, go: Tensor) -> None:
    """gw[k] += xi^T @ go (written on the first contribution, no zeroing)."""
    if done[k]:
        gw[k].addmm_(xi.t(), go)
    else:
        torch.mm(xi.t(), go, out=gw[k])
        done[k] = True


def _joined(sides: _Sides, offsets: list[int], channels: int, x: Tensor) -> bool:
    """Whether the per-offset passes gather and scatter all offsets at once (the budget
    grows with the threads that share the products: torch's, or the product workers)."""
    if x.device.type != "cpu":  # CUDA adds colliding rows with atomics: keep one per offset
        return False
    counts = sides.kmap.counts
    rows = sum(counts[k] for k in offsets)
    threads = _parallelism(x.device)
    if threads == 1:
        threads = product_workers()
    return rows * channels * x.element_size() <= JOINED_MAX_BYTES * threads


def _joined_products(
    x: Tensor, weight: Tensor, sides: _Sides, offsets: list[int], centre: Tensor | None = None
) -> tuple[Tensor | None, Tensor, Tensor]:
    """The joined pass's products (:func:`shared_joined_products`): each offset's rows
    padded with its neighbours', no copy, led by ``x @ centre`` when given; returns that
    centre product (or None), the buffer and the outputs its rows add to."""
    _, c_in, c_out = weight.shape
    multiply = _offset_products(weight, x)
    lead = None if centre is None else (lambda: forward_rows(x, 0, x.shape[0], centre))
    return shared_joined_products(x, sides, offsets, c_out, c_in * c_out, multiply, lead)


def shared_joined_products(
    x: Tensor,
    sides: _Sides,
    offsets: Sequence[int],
    c_out: int,
    work_per_row: int,
    product: Callable[..., object],
    lead: Callable[[], Tensor] | None = None,
    context: Callable[[], Any] | None = None,
) -> tuple[Tensor | None, Tensor, Tensor]:
    """One gather of the input rows of ``offsets``, then ``product(gathered, start, stop,
    k, out=rows)`` per offset writing its rows of one buffer, shared over the product workers
    (``work_per_row`` multiply-adds per row), led by the item ``lead()`` when given (the
    centre product: the calling thread starts on it while the helper wakes up and takes
    offsets); each thread runs its items inside ``context()`` when given. Returns the lead's
    result (or None), the buffer and the outputs its rows add to."""
    in_idx, out_idx, bounds = sides.joined(tuple(offsets))
    n = in_idx.numel()
    g = _gather(x, in_idx, x.new_empty((n, x.shape[1])))
    joined = g.new_empty((n, c_out))  # the products, offset after offset (no cat)
    first = 0 if lead is None else 1  # the item of the first offset
    found: list[Tensor | None] = [None]

    def run(items: Sequence[int]) -> None:
        for j in items:
            if j < first:
                assert lead is not None
                found[0] = lead()
                continue
            s, e = bounds[j - first], bounds[j - first + 1]
            product(g, s, e, offsets[j - first], out=joined[s:e])

    def products(items: Sequence[int]) -> None:
        if context is None:
            run(items)
            return
        with context():
            run(items)

    rows = n + (x.shape[0] if first else 0)
    run_split(products, range(first + len(offsets)), rows * work_per_row)
    return found[0], joined, out_idx


def _pairs_forward_joined(
    out: Tensor, x: Tensor, weight: Tensor, sides: _Sides, offsets: list[int]
) -> None:
    """One gather, a product per offset and one scatter (:func:`_joined_products`; CPU
    ``index_add_`` adds colliding rows one after another in index order:
    deterministic)."""
    _, joined, out_idx = _joined_products(x, weight, sides, offsets)
    out.index_add_(0, out_idx, _accumulate(out, joined))


def _centre_and_pairs_joined(
    x: Tensor, weight: Tensor, sides: _Sides, ident: int, offsets: list[int], dtype: torch.dtype
) -> Tensor:
    """The outputs of a submanifold map whose other offsets take the joined pass, with the
    product workers on: the centre product (``x @ weight[ident]``, the outputs' first
    value) is the first item of the same split as the offsets' products, so the calling
    thread starts on it while the helper wakes up and takes offsets (in halves of their
    own, the helper, about 0.15 ms late, kept the caller waiting 1.5 ms per demo scan);
    then one scatter of the offsets' products. The same bits as the centre product in
    halves followed by :func:`_pairs_forward_joined` (a product's rows do not depend on
    how many rows it has): forward 0.956x-0.958x on distinct demo scans."""
    centre, joined, out_idx = _joined_products(x, weight, sides, offsets, centre=weight[ident])
    assert centre is not None
    out = _accumulate_as(centre, dtype)
    out.index_add_(0, out_idx, _accumulate(out, joined))
    return out


def _pairs_backward_joined(
    gx: Tensor | None,
    gw: Tensor | None,
    done: list[bool],
    x: Tensor,
    weight: Tensor,
    grad: Tensor,
    sides: _Sides,
    offsets: list[int],
) -> None:
    _, c_in, c_out = weight.shape
    in_idx, out_idx, bounds = sides.joined(tuple(offsets))
    n = in_idx.numel()
    go = _gather(grad, out_idx, x.new_empty((n, c_out)))
    yx = x.new_empty((n, c_in)) if gx is not None else None
    xi = _gather(x, in_idx, x.new_empty((n, c_in))) if gw is not None else None
    multiply = OffsetProducts(weight.transpose(1, 2), go)  # dL/dx = dL/dy W^T
    for j, k in enumerate(offsets):
        s, e = bounds[j], bounds[j + 1]
        if yx is not None:
            multiply(go, s, e, k, out=yx[s:e])
        if gw is not None and xi is not None:
            _add_weight_grad(gw, done, k, xi[s:e], go[s:e])
    if gx is not None and yx is not None:
        gx.index_add_(0, in_idx, yx)


def _pairs_forward(
    out: Tensor, x: Tensor, weight: Tensor, sides: _Sides, offsets: list[int]
) -> None:
    _, c_in, c_out = weight.shape
    if _joined(sides, offsets, max(c_in, c_out), x):
        _pairs_forward_joined(out, x, weight, sides, offsets)
        return
    rows = _pair_rows(c_in, x)
    # with product workers on, at least two blocks of outputs: one per worker
    halves = 2 if sharing() else 1
    groups, longest = _pair_slices(sides, offsets, sides.out_side, rows, halves)

    counts = sides.kmap.counts
    multiply = _offset_products(weight, x)

    def blocks(items: Sequence[int]) -> None:
        gbuf = _product_scratch(x, longest, c_in)  # scratch buffers per thread
        # float32 products come back as new tensors (oneDNN): no product buffer
        ybuf = None if x.dtype == torch.float32 else x.new_empty((longest, c_out))
        for j in items:
            for k, i, o in groups[j]:
                n = i.numel()
                _gather(x, i, gbuf[:n])
                _clear_padding(gbuf, n)
                # the kernel of the offset's whole product
                y = multiply(gbuf, 0, n, k, counts[k], None if ybuf is None else ybuf[:n])
                out.index_add_(0, o, _accumulate(out, y))

    # groups of distinct blocks write distinct output rows (one group when unordered) and
    # each row adds its offsets in the serial order: no race, nothing depends on timing
    pairs = sum(sides.kmap.counts[k] for k in offsets)
    run_split(blocks, range(len(groups)), pairs * c_in * c_out)


def _pairs_backward(
    gx: Tensor | None,
    gw: Tensor | None,
    done: list[bool],
    x: Tensor,
    weight: Tensor,
    grad: Tensor,
    sides: _Sides,
    offsets: list[int],
) -> None:
    _, c_in, c_out = weight.shape
    if _joined(sides, offsets, c_in + c_out, x):
        _pairs_backward_joined(gx, gw, done, x, weight, grad, sides, offsets)
        return
    rows = _pair_rows(c_out, x)
    groups, longest = _pair_slices(sides, offsets, sides.in_side, rows)
    slices = [sl for group in groups for sl in group]
    gobuf = _product_scratch(x, longest, c_out)
    xbuf = x.new_empty((longest, c_in))
    counts = sides.kmap.counts
    multiply = OffsetProducts(weight.transpose(1, 2), grad)  # dL/dx = dL/dy W^T
    for k, i, o in slices:
        n = i.numel()
        go = _gather(grad, o, gobuf[:n])
        if gx is not None:
            _clear_padding(gobuf, n)
            gx.index_add_(0, i, multiply(gobuf, 0, n, k, counts[k]))
        if gw is not None:
            _add_weight_grad(gw, done, k, _gather(x, i, xbuf[:n]), go)


# --------------------------------------------------------------------------- gathered


def _with_centre(sides: _Sides, plan: Plan) -> Plan:
    """Every offset when the plan gathers all but the centre (the full table, no copy)."""
    kv = sides.kmap.kernel_volume
    ident = sides.kmap.identity_offset
    if ident is not None and len(plan) == kv - 1:
        return tuple(range(kv))
    return plan


def _rest(sides: _Sides, plan: Plan) -> list[int]:
    """The offsets with pairs that a plan leaves to the per-offset pass."""
    if len(plan) == sides.kmap.kernel_volume:
        return []
    return [k for k in sides.offsets() if k not in plan]


def _neighbour_source(x: Tensor, sides: _Sides, plan: Plan) -> tuple[Tensor, Any]:
    """Rows to gather the planned neighbours from, and ``index(s, e)``: their rows for the
    outputs ``s:e`` (offset-minor). A forward over every offset of a map whose dense
    lookup was not turned into a table yet reads a volume of features, and the table is
    never built; otherwise the table's rows of ``x`` with a zero row for the missing."""
    kmap = sides.kmap
    lookup = kmap.lookup
    if (
        lookup is not None
        and not sides.transposed
        and len(plan) == kmap.kernel_volume
        and lookup.volume * x.shape[1] <= DENSE_LIMIT
    ):
        return lookup.feature_volume(x), lookup.queries
    m = len(plan)
    table = kmap.columns(sides.out_side, plan).reshape(-1)
    return _padded(x), lambda s, e: table[s * m : e * m]


def _gather_forward(
    out: Tensor | None, x: Tensor, weight: Tensor, sides: _Sides, plan: Plan, dtype: torch.dtype
) -> Tensor:
    """The planned offsets' products added to ``out``, or written into new outputs (in
    ``dtype``) when ``out`` is None; returns the outputs."""
    m = len(plan)
    _, c_in, c_out = weight.shape
    source, index = _neighbour_source(x, sides, plan)
    w = _weights(weight, plan).reshape(m * c_in, c_out)
    n_out = sides.n_out
    rows = _block_rows(m * c_in * x.element_size(), n_out, x.device)
    starts = range(0, n_out, rows)
    if out is None and len(starts) == 1:  # one block: its product is the outputs
        cols = _product_scratch(x, n_out, m * c_in)
        _gather(source, index(0, n_out), cols.view(-1, c_in)[: n_out * m])
        _clear_padding(cols, n_out)
        return _accumulate_as(forward_rows(cols, 0, n_out, w), dtype)
    target = x.new_empty((n_out, c_out), dtype=dtype) if out is None else out

    def blocks(items: Sequence[int]) -> None:
        buf = _product_scratch(x, rows, m * c_in)  # one scratch buffer per thread
        flat = buf.view(-1, c_in)
        for s in items:
            e = min(n_out, s + rows)
            _gather(source, index(s, e), flat[: (e - s) * m])
            _clear_padding(buf, e - s)
            if buf.dtype != target.dtype:  # reduced-precision products
                products = forward_rows(buf, 0, e - s, w, rows=n_out)
                if out is None:
                    target[s:e].copy_(products)
                else:
                    target[s:e].add_(products)
            elif out is None:
                forward_rows(buf, 0, e - s, w, target[s:e], n_out)
            else:
                add_rows_product(target[s:e], buf, 0, e - s, w, n_out)

    run_split(blocks, starts, n_out * m * c_in * c_out)
    return target


def _accumulate_as(products: Tensor, dtype: torch.dtype) -> Tensor:
    """``products`` in ``dtype`` (themselves when they are)."""
    return products if products.dtype == dtype else products.to(dtype)


def _halved_product(x: Tensor, weight: Tensor, dtype: torch.dtype) -> Tensor:
    """``x @ weight`` as new rows in ``dtype`` (the products in ``x``'s), in two row halves
    over the product workers when they share: the identity offset of a submanifold map,
    or every offset of a products-first forward."""
    n = x.shape[0]
    work = n * weight.shape[0] * weight.shape[1]
    if n < 2 or not splits(2, work):
        return _accumulate_as(forward_mm(x, weight), dtype)
    out = x.new_empty((n, weight.shape[1]), dtype=dtype)
    halves = [(0, n // 2), (n // 2, n)]

    def products(items: Sequence[int]) -> None:
        for j in items:
            s, e = halves[j]  # each half padded with rows of the other (no copy)
            out[s:e].copy_(forward_rows(x, s, e, weight, rows=n))

    run_split(products, range(2), work)
    return out


def _col2im_forward(out: Tensor, x: Tensor, weight: Tensor, sides: _Sides) -> None:
    """Every offset products first: ``y = x @ [W_0 ... W_K-1]`` in one product (in two row
    halves over the product workers), then ``out[b] = sum_k y[in(b, k), k]`` block by block
    over the outputs, missing neighbours reading a zero row."""
    kv, c_in, c_out = weight.shape
    n_in, n_out = sides.n_in, sides.n_out
    w = weight.permute(1, 0, 2).reshape(c_in, kv * c_out)
    # a zero input row appended: its products are the zero rows of the missing neighbours
    y = _halved_product(_padded(x), w, x.dtype).view((n_in + 1) * kv, c_out)
    table = sides.kmap.table(sides.out_side)
    index = table.long() * kv + torch.arange(kv, device=x.device, dtype=torch.long)
    rows = _block_rows(kv * c_out * x.element_size(), n_out, x.device)
    starts = range(0, n_out, rows)

    def gather_sums(items: Sequence[int]) -> None:
        buf = x.new_empty((rows * kv, c_out))  # one scratch buffer per thread
        for s in items:
            e = min(n_out, s + rows)
            near = _gather(y, index[s:e].reshape(-1), buf[: (e - s) * kv])
            torch.sum(near.view(e - s, kv, c_out), dim=1, dtype=out.dtype, out=out[s:e])

    run_split(gather_sums, starts, n_out * kv * c_out)


def _gather_weight_grad_from_columns(
    gw: Tensor, x: Tensor, grad: Tensor, sides: _Sides, plan: Plan
) -> None:
    """gw[plan] = columns^T @ grad, the forward columns gathered again block by block."""
    m = len(plan)
    _, c_in, c_out = gw.shape
    table = sides.kmap.columns(sides.out_side, plan).reshape(-1)
    xp = _padded(x)
    n_out = sides.n_out
    acc = x.new_zeros((m * c_in, c_out))
    rows = _block_rows(m * c_in * x.element_size(), n_out, x.device)
    buf = x.new_empty((rows * m, c_in))
    for s in range(0, n_out, rows):
        e = min(n_out, s + rows)
        cols = _gather(xp, table[s * m : e * m], buf[: (e - s) * m])
        acc.addmm_(cols.view(e - s, m * c_in).t(), grad[s:e])
    gw[list(plan)] = acc.view(m, c_in, c_out)


def _gather_backward(
    gx: Tensor | None,
    gw: Tensor | None,
    x: Tensor,
    weight: Tensor,
    grad: Tensor,
    sides: _Sides,
    plan: Plan,
) -> None:
    """Gradients of the planned offsets from output gradients gathered per input row."""
    m = len(plan)
    _, c_in, c_out = weight.shape
    table = sides.kmap.columns(sides.in_side, plan).reshape(-1)
    gp = _padded(grad)
    n_in = sides.n_in
    rows = _block_rows(m * c_out * x.element_size(), n_in, x.device)
    if n_in <= rows:  # one block: per-offset products, no reshuffled copy of the weight
        g = _gather(gp, table, x.new_empty((n_in * m, c_out))).view(n_in, m, c_out)
        for j, k in enumerate(plan):
            if gx is not None:
                add_rows_product(gx, g[:, j], 0, n_in, weight[k].t())
            if gw is not None:
                torch.mm(x.t(), g[:, j], out=gw[k])
        return
    w_t = _weights(weight, plan).transpose(1, 2).reshape(m * c_out, c_in)  # block j: W^T
    acc = x.new_zeros((c_in, m * c_out)) if gw is not None else None
    blocks = _product_scratch(x, rows, m * c_out)
    for s in range(0, n_in, rows):
        e = min(n_in, s + rows)
        _gather(gp, table[s * m : e * m], blocks.view(-1, c_out)[: (e - s) * m])
        if gx is not None:
            _clear_padding(blocks, e - s)
            add_rows_product(gx[s:e], blocks, 0, e - s, w_t, n_in)
        if acc is not None:
            acc.addmm_(x[s:e].t(), blocks[: e - s])
    if gw is not None and acc is not None:
        gw[list(plan)] = acc.view(c_in, m, c_out).permute(1, 0, 2)


# --------------------------------------------------------------------------- function


def check_products(x: Tensor, weight: Tensor) -> None:
    """Raise when the weight's dtype differs from the features' and autograd would record
    the products: reduced-precision products are for inference only."""
    if x.dtype == weight.dtype:
        return
    if not weight.is_floating_point():
        raise ValueError(f"weights must be floating point, got {weight.dtype}")
    if torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad):
        raise ValueError(
            f"products in {weight.dtype} on {x.dtype} features run without autograd only "
            "(inference); train with weights in the features' dtype"
        )


def product_input(x: Tensor, weight: Tensor) -> Tensor:
    """``x`` in the dtype of the products (the weight's): itself, or a copy."""
    return x if x.dtype == weight.dtype else x.to(weight.dtype)


class SparseConv(Function):
    """Convolution over a :class:`KernelMap` with separate forward and backward plans."""

    @staticmethod
    def forward(
        ctx: Any,
        x: Tensor,
        weight: Tensor,
        kmap: KernelMap,
        transposed: bool,
        forward_plan: Plan | str,
        backward_plan: Plan,
    ) -> Tensor:
        sides = _Sides(kmap, transposed)
        if x.shape[0] != sides.n_in:
            raise ValueError(f"expected {sides.n_in} input rows, got {x.shape[0]}")
        x = x.contiguous()
        weight = weight.contiguous()
        ctx.save_for_backward(x, weight)
        ctx.sides = sides
        ctx.backward_plan = backward_plan
        dtype = x.dtype
        x = product_input(x, weight)
        if forward_plan == COL2IM:
            result = x.new_empty((sides.n_out, weight.shape[2]), dtype=dtype)
            _col2im_forward(result, x, weight, sides)
            return result
        ident = kmap.identity_offset
        plan = _with_centre(sides, forward_plan)
        if ident is not None and not plan and sharing():
            rest = _rest(sides, plan)
            if rest and _joined(sides, rest, max(weight.shape[1], weight.shape[2]), x):
                return _centre_and_pairs_joined(x, weight, sides, ident, rest, dtype)
        out = None
        if ident is not None and ident not in plan:
            out = _halved_product(x, weight[ident], dtype)
        if plan:
            out = _gather_forward(out, x, weight, sides, plan, dtype)
        if out is None:
            out = x.new_zeros((sides.n_out, weight.shape[2]), dtype=dtype)
        rest = _rest(sides, plan)
        if rest:
            _pairs_forward(out, x, weight, sides, rest)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        x, weight = ctx.saved_tensors
        sides: _Sides = ctx.sides
        plan = _with_centre(sides, ctx.backward_plan)
        need_x, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad = grad.contiguous()
        kv, c_in, c_out = weight.shape
        ident = sides.kmap.identity_offset
        centre = ident is not None and ident not in plan
        gx = gw = None
        done = [False] * kv
        if need_x:
            gx = product(grad, weight[ident].t()) if centre else x.new_zeros(x.shape)
        if need_w:
            gw = torch.empty_like(weight)
            if centre:
                torch.mm(x.t(), grad, out=gw[ident])
                done[ident] = True
        if plan and (need_x or need_w):
            if need_w and not need_x and c_in < c_out:
                _gather_weight_grad_from_columns(gw, x, grad, sides, plan)
            else:
                _gather_backward(gx, gw, x, weight, grad, sides, plan)
            for k in plan:
                done[k] = need_w
        rest = _rest(sides, plan)
        if rest and (need_x or need_w):
            _pairs_backward(gx, gw, done, x, weight, grad, sides, rest)
        if gw is not None:
            for k in range(kv):
                if not done[k]:
                    gw[k].zero_()
        return gx, gw, None, None, None, None


def sparse_conv(
    x: Tensor,
    weight: Tensor,
    kmap: KernelMap,
    transposed: bool = False,
    forward_plan: Sequence[int] | str = (),
    backward_plan: Sequence[int] | str = (),
) -> Tensor:
    """Apply ``kmap`` (A -> B, or B -> A when ``transposed``) with weight (K, C_in, C_out).

    A plan lists the offsets computed by gathering (the others go per offset); ``"gather"``
    means every offset, ``"pairs"`` (or empty) none; the forward plan ``"col2im"`` computes
    every offset products first. Results do not depend on the plans.
    """
    kv, ident = kmap.kernel_volume, kmap.identity_offset
    every = [k for k in range(kv) if k != ident]
    plans: list[Plan | str] = []
    for j, plan in enumerate((forward_plan, backward_plan)):
        if plan == COL2IM and j == 0:
            plans.append(COL2IM)
            continue
        if plan == "gather":
            plan = every
        elif plan == "pairs":
            plan = ()
        elif isinstance(plan, str):
            allowed = "'gather', 'pairs', 'col2im' (forward only)"
            raise ValueError(f"plan must be {allowed} or a list of offsets, got {plan!r}")
        plans.append(tuple(sorted({k for k in plan if 0 <= k < kv and k != ident})))
    check_products(x, weight)
    return SparseConv.apply(x, weight, kmap, transposed, plans[0], plans[1])


class PointwiseProduct(Function):
    """``x @ w`` (a 1x1 convolution) with the same product kernel whether autograd
    records it or not (multistage training recomputes a forward with autograd and needs
    the bits of the one without)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, w: Tensor) -> Tensor:
        ctx.save_for_backward(x, w)
        return forward_mm(x, w)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None]:
        x, w = ctx.saved_tensors
        gx = product(grad, w.t()) if ctx.needs_input_grad[0] else None
        gw = torch.mm(x.t(), grad) if ctx.needs_input_grad[1] else None
        return gx, gw


def pointwise_product(x: Tensor, w: Tensor) -> Tensor:
    """A 1x1 convolution's product ``x @ w`` (see :class:`PointwiseProduct`)."""
    check_products(x, w)
    return PointwiseProduct.apply(product_input(x, w), w)


# --------------------------------------------------------------------------- slots


def _slot_rows(x: Tensor, pmap: ParentMap) -> Tensor:
    """(rows, K * C) rows of parents with the fine voxel features written to their slots
    (zeros elsewhere), and zero rows after the ``n_coarse`` parents for the row padding of
    products (:func:`_product_scratch`)."""
    kv, c = pmap.kernel_volume, x.shape[1]
    rows = _product_scratch(x, pmap.n_coarse, kv * c).zero_()
    src = x if pmap.fine_idx is None else x.index_select(0, pmap.fine_idx)
    rows.view(-1, c).index_copy_(0, pmap.slot, src)
    return rows


def _slot_read(buf: Tensor, pmap: ParentMap) -> Tensor:
    """Inverse of :func:`_slot_rows`: fine voxel rows from the (n_coarse * K, C) slots of
    ``buf`` (zeros without one)."""
    return _rows_read(buf, pmap.slot, pmap)


def _rows_read(buf: Tensor, rows: Tensor, pmap: ParentMap) -> Tensor:
    """Fine voxel rows from ``buf`` at ``rows`` (one per paired fine voxel; zeros for the
    fine voxels without a parent)."""
    picked = buf.index_select(0, rows)
    if pmap.fine_idx is None:
        return picked
    out = buf.new_zeros((pmap.n_fine, buf.shape[1]))
    return out.index_copy_(0, pmap.fine_idx, picked)


class SlotConv(Function):
    """Kernel == stride convolution (fine -> coarse) through parent slots."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, weight: Tensor, pmap: ParentMap) -> Tensor:
        kv, c_in, c_out = weight.shape
        ctx.save_for_backward(x, weight)
        ctx.pmap = pmap
        buf = _slot_rows(product_input(x, weight), pmap)
        return _accumulate(x, forward_rows(buf, 0, pmap.n_coarse, weight.reshape(kv * c_in, c_out)))

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        x, weight = ctx.saved_tensors
        pmap: ParentMap = ctx.pmap
        kv, c_in, c_out = weight.shape
        grad = grad.contiguous()
        gx = gw = None
        if ctx.needs_input_grad[0]:
            g_buf = product(grad, weight.reshape(kv * c_in, c_out).t())
            gx = _slot_read(g_buf.view(-1, c_in), pmap)
        if ctx.needs_input_grad[1]:
            buf = _slot_rows(x, pmap)[: pmap.n_coarse]
            gw = torch.mm(buf.t(), grad).view(kv, c_in, c_out)
        return gx, gw, None


def _batched_offsets(x: Tensor, weight: Tensor) -> Tensor:
    """``x @ weight[k]`` for every offset ``k``, (K, rows, columns): one batched product,
    or with the product workers sharing, one ``torch.mm`` per offset into its slice, split
    between them (the same bits as the batched product: it multiplies each offset's
    matrix on its own, tested)."""
    kv, c_in, c_out = weight.shape
    work = kv * x.shape[0] * c_in * c_out
    if x.device.type != "cpu" or not splits(kv, work):
        return torch.bmm(x.expand(kv, *x.shape), weight)
    out = x.new_empty((kv, x.shape[0], c_out))

    def products(items: Sequence[int]) -> None:
        for k in items:
            torch.mm(x, weight[k], out=out[k])

    run_split(products, range(kv), work)
    return out


class SlotConvTranspose(Function):
    """Kernel == stride transposed convolution (coarse -> fine) through parent slots."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, weight: Tensor, pmap: ParentMap) -> Tensor:
        kv, c_in, c_out = weight.shape
        ctx.save_for_backward(x, weight)
        ctx.pmap = pmap
        # oneDNN: one product of every child offset, faster despite the weight's reshuffled
        # copy; torch.mm: a product per child offset (batched, or shared over the product
        # workers), without a copy of the weight
        if x.dtype == weight.dtype and not takes_onednn(x, kv * c_out):
            y = _batched_offsets(x.contiguous(), weight).view(-1, c_out)  # (K * n_coarse)
            rows = pmap.kidx * pmap.n_coarse + pmap.coarse_idx
            return _rows_read(y, rows, pmap)
        w = weight.permute(1, 0, 2).reshape(c_in, kv * c_out)
        y = forward_mm(product_input(x.contiguous(), weight), w).view(-1, c_out)  # (n_coarse * K)
        return _accumulate(x, _slot_read(y, pmap))

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        x, weight = ctx.saved_tensors
        pmap: ParentMap = ctx.pmap
        kv, c_in, c_out = weight.shape
        n = pmap.n_coarse
        g_rows = _slot_rows(grad.contiguous(), pmap)
        gx = gw = None
        if ctx.needs_input_grad[0]:
            w = weight.permute(1, 0, 2).reshape(c_in, kv * c_out)
            gx = rows_product(g_rows, 0, n, w.t())
        if ctx.needs_input_grad[1]:
            gw = torch.mm(x.t(), g_rows[:n]).view(c_in, kv, c_out).permute(1, 0, 2).contiguous()
        return gx, gw, None


def conv_slots(x: Tensor, weight: Tensor, pmap: ParentMap, transposed: bool = False) -> Tensor:
    """Apply a kernel == stride map through parent slots."""
    check_products(x, weight)
    if transposed:
        return SlotConvTranspose.apply(x, weight, pmap)
    return SlotConv.apply(x, weight, pmap)
