"""The convolutions' matrix products on the CPU: oneDNN's linear primitive, or torch.mm.

torch's CPU wheel carries two float32 matrix-product kernels: MKL's sgemm, behind
``torch.mm``, and oneDNN's linear primitive (``torch.ops.mkldnn._linear_pointwise``, the
kernel torch's own compiler uses for linear layers). On the development machine (AMD
EPYC, AVX-512), where MKL takes a slower path, oneDNN computed this engine's products
1.35x-2.4x faster than ``torch.mm``: 13 x 256 @ 256 x 1024 in 0.074 against 0.157 ms,
2,058 x 832 @ 832 x 128 in 2.19 against 5.12 ms (one thread; ``bench_sparse.py``
measures both). It reads the weight in place (``w.t()``, a view) and returns a new
tensor; its rows do not depend on how many rows a call has (tested), so products split
over the product workers keep their bits, and its products run on rows zero-padded to a
few sizes (:func:`padded_rows`): it sets up a kernel for every new row count (about
0.5 ms), and every scan brings new ones. On 76 distinct scans of the demo site (the
full-size model, one forward each, one torch thread with two product workers) the
forward took 0.88x the time of ``torch.mm`` with the padding and 1.21x without it.
Where the rows to multiply lie in a larger buffer (the gathered rows of every offset, the
halves of a product, scratch buffers with room), :func:`onednn_rows` pads them with their
neighbouring rows instead of copying them next to zero rows: the same bits, no copy.

:func:`product` (and :func:`rows_product`, :func:`add_rows_product` for rows inside a
larger buffer, :class:`OffsetProducts` for the per-offset products of a convolution) uses
oneDNN for float32 CPU products large enough and not too thin
(:func:`uses_onednn`) when this torch has it, the processor is x86-64 and it passes a
small self-test on first use, and ``torch.mm`` otherwise (small or thin products, CUDA,
other dtypes, other builds and processors). The weight gradients of the backward passes
(``x^T @ grad``, a long inner dimension) stay with ``torch.mm``, which ran them faster in
most measured shapes.

oneDNN is the default only where the processor's vector instructions are among
:data:`ONEDNN_DEFAULT_CAPABILITIES` (AVX-512). On an AMD EPYC with AVX2 and no AVX-512,
MKL's sgemm ran near that core's peak (up to 88 GFLOP/s at one thread) and oneDNN took
0.94x-1.37x its time per product (median 1.08x over 12 of the full-size model's shapes,
``bench_sparse.py --kernels``), and the full-size forward 1.12x-1.19x (six runs over 39
distinct simulated scan pairs, ``bench_localize.py --compare-products``); there
``torch.mm`` is the default. :func:`set_onednn_products` chooses either kernel (the
comparisons of the benchmarks); the two give the same results up to float32 rounding,
not the same bits.

In inference mode, the per-offset products of a convolution (:class:`OffsetProducts`)
read oneDNN's packed copies of the weights (:func:`packed_weights`), made once per
weight and version and kept while the weight lives, instead of the plain weights, which
oneDNN repacks for every product: the same bits (tested), and on 200 distinct demo scans
the full-size model's forward took 0.94x the time (one torch thread with two product
workers, alternated in one process). They cost memory the size of those weights (107 MB
for the full-size model); :func:`set_packed_weights` turns them off.
"""

from __future__ import annotations

import platform
from collections.abc import Iterable
from typing import Any

import torch
from torch import Tensor
from torch.utils.weak import WeakIdKeyDictionary

__all__ = [
    "OffsetProducts",
    "add_rows_product",
    "cpu_capability",
    "mm_rows",
    "onednn_by_default",
    "onednn_linear",
    "onednn_mm",
    "onednn_products",
    "onednn_rows",
    "pack_weights",
    "packed_weights",
    "packed_weights_on",
    "product",
    "rows_product",
    "set_onednn_products",
    "set_packed_weights",
    "takes_onednn",
    "uses_onednn",
]


class _State:
    enabled: bool | None = None  # None: not probed yet
    linear: Any = None


#: Processors on which oneDNN's products were measured faster (x86-64); elsewhere (ARM
#: boards, for one) ``torch.mm`` stays the kernel until someone measures them.
ONEDNN_MACHINES = ("x86_64", "amd64")


def _probe() -> Any:
    """oneDNN's linear operator when this torch has one that computes ``a @ w`` right, on
    an x86-64 processor (:data:`ONEDNN_MACHINES`)."""
    try:
        if platform.machine().lower() not in ONEDNN_MACHINES:
            return None
        if not torch.backends.mkldnn.is_available():
            return None
        linear = torch.ops.mkldnn._linear_pointwise
        gen = torch.Generator().manual_seed(0)
        a = torch.randn(5, 7, generator=gen)
        w = torch.randn(7, 3, generator=gen)
        result = linear(a, w.t(), None, "none", [], "")
        if result.shape != (5, 3) or not torch.allclose(result, a @ w, atol=1e-5, rtol=1e-5):
            return None
        return linear
    except (AttributeError, RuntimeError, NotImplementedError):
        return None


def onednn_linear() -> Any:
    """oneDNN's linear operator (:func:`onednn_mm` calls it), or None when this torch
    lacks it (probed once)."""
    if _State.enabled is None:
        _State.linear = _probe()
        _State.enabled = _State.linear is not None and onednn_by_default()
    return _State.linear


#: The vector capabilities of the processor (as ``torch.backends.cpu.get_cpu_capability()``
#: names them; a name that starts with one of these) on which oneDNN is the default kernel
#: of the float32 products, because it was measured faster there than ``torch.mm``: AVX-512
#: (an AMD EPYC, 1.35x-2.4x per product). On AVX2 alone ``torch.mm`` was faster (see the
#: module docstring); other capabilities are unmeasured and keep ``torch.mm``.
ONEDNN_DEFAULT_CAPABILITIES = ("AVX512",)


def cpu_capability() -> str:
    """The vector instructions torch's CPU kernels use on this processor (``AVX512``,
    ``AVX2``, ``DEFAULT``, ...), or an empty string when this torch does not say."""
    try:
        return str(torch.backends.cpu.get_cpu_capability())
    except (AttributeError, RuntimeError):
        return ""


def onednn_by_default() -> bool:
    """Whether this processor's capability (:func:`cpu_capability`) makes oneDNN the
    default product kernel (:data:`ONEDNN_DEFAULT_CAPABILITIES`) where it is available."""
    capability = cpu_capability().upper()
    return any(capability.startswith(name) for name in ONEDNN_DEFAULT_CAPABILITIES)


def onednn_products() -> bool:
    """Whether :func:`product` runs float32 CPU products through oneDNN."""
    onednn_linear()
    assert _State.enabled is not None
    return _State.enabled


#: The row count oneDNN lays a packed weight out for. Its kernels take a packed weight at
#: any row count, with the bits of the plain weight's (tested); hints of 16, 64 and 256
#: rows made the full-size forward equally fast (0.94x, 0.94x, 0.95x the plain weights').
PACKED_ROWS_HINT = 64


class _Packing:
    enabled = True
    reorder: Any = None  # oneDNN's weight packing, once probed
    probed = False
    #: weights -> ((version, address), the packed (columns, inner) weight of each offset)
    cache: WeakIdKeyDictionary = WeakIdKeyDictionary()


def _probe_packing() -> Any:
    """oneDNN's weight packing when this torch has it and its products keep the plain
    weight's bits (on the probe's sizes)."""
    linear = onednn_linear()
    if linear is None:
        return None
    try:
        reorder = torch.ops.mkldnn._reorder_linear_weight
        gen = torch.Generator().manual_seed(0)
        a = torch.randn(24, 40, generator=gen)
        w = torch.randn(40, 48, generator=gen)
        packed = reorder(w.t().contiguous(), PACKED_ROWS_HINT)
        plain = linear(a, w.t(), None, "none", [], "")
        if not torch.equal(linear(a, packed, None, "none", [], ""), plain):
            return None
        return reorder
    except (AttributeError, RuntimeError, NotImplementedError):
        return None


def set_packed_weights(enabled: bool) -> bool:
    """Let the per-offset products of inference-mode forwards read oneDNN's packed copies
    of the weights (:func:`packed_weights`); returns the previous setting. Off, oneDNN
    reads the plain weights and no copy is made (those made before stay with their
    weights, for when it is turned on again)."""
    previous = _Packing.enabled
    _Packing.enabled = bool(enabled)
    return previous


def packed_weights_on() -> bool:
    """Whether :func:`packed_weights` packs (on, and this torch can)."""
    if not _Packing.probed:
        _Packing.reorder = _probe_packing()
        _Packing.probed = True
    return _Packing.enabled and _Packing.reorder is not None


def packed_weights(weights: Tensor) -> tuple[Tensor, ...] | None:
    """oneDNN's packed copy of ``weights[k].t()`` for every offset ``k`` of ``weights``
    (K, inner, columns), float32 on the CPU, for the products of an inference-mode
    forward: made on first use and again after the weights change (their version or their
    data), kept while they live. None outside inference mode (a backward's weights are new
    views every pass), for weights made in inference mode (they have no version), when
    packing is off or this torch cannot pack."""
    if (
        not torch.is_inference_mode_enabled()
        or weights.dtype != torch.float32
        or weights.device.type != "cpu"
        or weights.is_inference()
        or not packed_weights_on()
    ):
        return None
    # a weight written in place has a new version; one given new data (``.data =``) a new
    # address
    state = (weights._version, weights.data_ptr())
    cached = _Packing.cache.get(weights)
    if cached is not None and cached[0] == state:
        return cached[1]
    reorder = _Packing.reorder
    packed = tuple(
        reorder(weights[k].t().contiguous(), PACKED_ROWS_HINT) for k in range(weights.shape[0])
    )
    _Packing.cache[weights] = (state, packed)
    return packed


def pack_weights(weights: Iterable[Tensor]) -> int:
    """Make :func:`packed_weights`' copies of the (K, inner, columns) ``weights`` whose
    per-offset products take oneDNN (an inner dimension of at least
    :data:`ONEDNN_MIN_INNER`) now, so that the first inference-mode forward does not (the
    full-size model's take about 0.2 s); returns how many were packed."""
    if not onednn_products():
        return 0
    count = 0
    with torch.inference_mode():
        for weight in weights:
            if weight.dim() == 3 and weight.shape[1] >= ONEDNN_MIN_INNER:
                count += packed_weights(weight) is not None
    return count


def set_onednn_products(enabled: bool) -> bool:
    """Run float32 CPU products through oneDNN (when available) or ``torch.mm``, whatever
    the processor's default (:func:`onednn_by_default`); returns the previous setting."""
    previous = onednn_products()
    _State.enabled = bool(enabled) and onednn_linear() is not None
    return previous


#: oneDNN runs products of at least this many multiply-adds ...
ONEDNN_MIN_WORK = 1 << 21
#: ... and at least this long an inner dimension; below, its per-call cost or its thin
#: kernels lose to ``torch.mm`` (measured on 2 cores: a 40 x 128 @ 128 x 32 product at
#: 0.24-0.32x of ``torch.mm``'s speed, 100,000 x 8 @ 8 x 32 at 0.80x with 2 threads; from
#: 1,000 x 32 @ 32 x 128 up, 1.3-4.3x faster).
ONEDNN_MIN_INNER = 32


#: oneDNN sets up a kernel for every new row count (about 0.5 ms measured), and every scan
#: brings new ones: its products run on rows padded with zeros up to one of 8 sizes per
#: octave (at most 12.5 % more rows; no fewer than this), so that the kernels of a few
#: sizes serve them all. Padding changes no bit of the real rows (tested).
ONEDNN_MIN_ROWS = 16


def _row_step(rows: int) -> int:
    """The spacing of the padded row counts around ``rows`` (8 per octave)."""
    return 1 << max(rows.bit_length() - 4, 0)


def padded_rows(rows: int) -> int:
    """The row count oneDNN computes ``rows`` rows with (see :data:`ONEDNN_MIN_ROWS`)."""
    if rows <= ONEDNN_MIN_ROWS:
        return ONEDNN_MIN_ROWS
    step = _row_step(rows)
    return -(-rows // step) * step


def padded_rows_below(rows: int) -> int:
    """The largest of :func:`padded_rows`' row counts that is at most ``rows`` (``rows >=
    ONEDNN_MIN_ROWS``)."""
    step = _row_step(rows)
    return rows // step * step


def uses_onednn(rows: int, inner: int, columns: int) -> bool:
    """Whether :func:`product` runs a float32 CPU product of these sizes through oneDNN."""
    return (
        inner >= ONEDNN_MIN_INNER
        and columns > 0
        and rows * inner * columns >= ONEDNN_MIN_WORK
        and onednn_products()
    )


def takes_onednn(a: Tensor, columns: int, rows: int | None = None) -> bool:
    """Whether :func:`product` runs ``a @ w`` (``w``: ``columns`` wide, ``a``'s dtype)
    through oneDNN: float32 CPU rows of :func:`uses_onednn` sizes. ``rows`` are the rows
    of the whole product when ``a`` holds a part of them (a block, a half), so that every
    part takes the kernel of the whole and the result keeps its bits however it is
    split."""
    return (
        a.dtype == torch.float32
        and a.device.type == "cpu"
        and a.shape[0] > 0
        and uses_onednn(a.shape[0] if rows is None else rows, a.shape[1], columns)
    )


def onednn_mm(a: Tensor, w: Tensor, padded: bool = True) -> Tensor:
    """``a @ w`` as a new tensor through oneDNN's linear primitive whatever the sizes (it
    must be there: :func:`onednn_linear`), on rows zero-padded to :func:`padded_rows`
    unless ``padded`` is False (the bare kernel, as the benchmarks time it)."""
    return _linear(a, w.t(), padded)


def _linear(a: Tensor, linear_weight: Tensor, padded: bool = True) -> Tensor:
    """:func:`onednn_mm` with the weight as oneDNN reads it, (columns, inner): ``w.t()``."""
    m = a.shape[0]
    pad = padded_rows(m) - m if padded else 0
    if pad:
        a = torch.cat([a, a.new_zeros((pad, a.shape[1]))])
    result = _State.linear(a, linear_weight, None, "none", [], "")
    return result[:m] if pad else result


def _takes(source: Tensor, w: Tensor, rows: int) -> bool:
    """Whether ``source``'s rows times ``w`` (``rows`` of the whole product) take oneDNN."""
    return w.dtype == torch.float32 and takes_onednn(source, w.shape[1], rows)


def product(a: Tensor, w: Tensor, rows: int | None = None, *, out: Tensor | None = None) -> Tensor:
    """``a @ w``: oneDNN where :func:`takes_onednn` says so (see the module docstring),
    ``torch.mm`` otherwise; ``rows`` as there; written into ``out`` when given."""
    return rows_product(a, 0, a.shape[0], w, out=out, rows=rows)


def rows_product(
    source: Tensor,
    start: int,
    stop: int,
    w: Tensor,
    *,
    out: Tensor | None = None,
    rows: int | None = None,
) -> Tensor:
    """``source[start:stop] @ w`` as :func:`product` computes it, oneDNN's row padding read
    from the rows of ``source`` around them where it has them (:func:`onednn_rows`);
    written into ``out`` when given (``torch.mm`` straight into it when that is the
    kernel)."""
    if _takes(source, w, stop - start if rows is None else rows):
        result = onednn_rows(source, start, stop, w)
        return result if out is None else out.copy_(result)
    return mm_rows(source, start, stop, w, out)


def add_rows_product(
    out: Tensor, source: Tensor, start: int, stop: int, w: Tensor, rows: int | None = None
) -> Tensor:
    """``out += source[start:stop] @ w`` with :func:`rows_product`'s kernel (``addmm_``
    when it is ``torch.mm``)."""
    if _takes(source, w, stop - start if rows is None else rows):
        return out.add_(onednn_rows(source, start, stop, w))
    first = _mm_window(source, start, stop)
    if first is None:
        return out.addmm_(source[start:stop], w)
    window = out.new_zeros((MM_MIN_ROWS, out.shape[1]))
    window[start - first : stop - first] = out
    window.addmm_(source[first : first + MM_MIN_ROWS], w)
    return out.copy_(window[start - first : stop - first])


#: ``torch.mm`` on the CPU (MKL) computes products of 1-3 rows on another path than longer
#: ones, with other bits; from 4 rows up a row's result does not depend on the call's
#: other rows (measured on 13 shapes at one thread, float32 and float64). The products of
#: fewer rows that a convolution splits off a larger one (a block's or a half's share of an
#: offset, over the product workers) run on a window of this many rows of their source
#: instead (the neighbouring rows' results dropped), so that they keep the bits of the
#: whole product.
MM_MIN_ROWS = 4


def _mm_window(source: Tensor, start: int, stop: int) -> int | None:
    """The first row of the :data:`MM_MIN_ROWS`-row window of ``source`` that
    ``torch.mm`` multiplies for the rows ``start:stop``, or None when they need none (at
    least that many rows, none, a source without room, or not on the CPU)."""
    rows, available = stop - start, source.shape[0]
    if not 0 < rows < MM_MIN_ROWS or available < MM_MIN_ROWS or source.device.type != "cpu":
        return None
    return min(start, available - MM_MIN_ROWS)


def mm_rows(source: Tensor, start: int, stop: int, w: Tensor, out: Tensor | None = None) -> Tensor:
    """``source[start:stop] @ w`` through ``torch.mm``, on a window of
    :data:`MM_MIN_ROWS` rows of ``source`` when there are fewer (see there); into ``out``
    when given."""
    first = _mm_window(source, start, stop)
    if first is None:
        return torch.mm(source[start:stop], w, out=out)
    result = torch.mm(source[first : first + MM_MIN_ROWS], w)[start - first : stop - first]
    return result if out is None else out.copy_(result)


def onednn_rows(source: Tensor, start: int, stop: int, w: Tensor) -> Tensor:
    """``source[start:stop] @ w`` through :func:`onednn_mm`'s padded kernel, without the
    copy of the row padding where ``source`` (contiguous) has the rows: oneDNN then
    multiplies a window of :func:`padded_rows` rows of ``source`` around them and this
    returns their rows of it. A product's rows do not depend on the other rows (tested),
    so neighbouring rows pad as zero rows would, bit for bit; their results are dropped."""
    return _linear_rows(source, start, stop, w.t())


def _linear_rows(source: Tensor, start: int, stop: int, linear_weight: Tensor) -> Tensor:
    """:func:`onednn_rows` with the weight as oneDNN reads it, (columns, inner)."""
    m = stop - start
    size = padded_rows(m)
    available = source.shape[0]
    if size > available or not source.is_contiguous():
        return _linear(source[start:stop], linear_weight)
    first = min(start, available - size)
    result = _State.linear(source[first : first + size], linear_weight, None, "none", [], "")
    return result[start - first : stop - first]


class OffsetProducts:
    """``source[start:stop] @ weights[k]`` for the offsets ``k`` of one convolution, with
    the kernel and the row padding of :func:`rows_product`, bit for bit; the kernel's
    conditions are checked once for all the offsets instead of once per product (a
    forward runs a few hundred of them; those checks and ``weights[k].t()`` took 3-7 us
    of each, measured on 600 x 128 @ 128 x 32 at one thread; the forward took 0.98x-0.99x
    the time, alternated in one process).

    ``weights`` (K, inner, columns) may be any view (``weight.transpose(1, 2)`` for the
    products of the backward pass); ``like`` is a tensor of the sources' dtype and device.
    """

    __slots__ = ("linear_weights", "min_rows", "weights")

    def __init__(self, weights: Tensor, like: Tensor) -> None:
        inner, columns = weights.shape[1], weights.shape[2]
        #: the fewest rows of a whole product that take oneDNN: :func:`uses_onednn`'s
        #: :data:`ONEDNN_MIN_WORK` multiply-adds
        self.min_rows = -(-ONEDNN_MIN_WORK // max(inner * columns, 1))
        # rows_product's rule (_takes) for a product of that many rows
        onednn = weights.dtype == torch.float32 and takes_onednn(like, columns, self.min_rows)
        self.weights = weights
        #: oneDNN's (columns, inner) weights, when it is the kernel of some products: the
        #: packed copies in inference mode (:func:`packed_weights`), else views
        self.linear_weights: Tensor | tuple[Tensor, ...] | None = None
        if onednn:
            packed = packed_weights(weights)
            self.linear_weights = weights.transpose(1, 2) if packed is None else packed

    def __call__(
        self,
        source: Tensor,
        start: int,
        stop: int,
        k: int,
        rows: int | None = None,
        out: Tensor | None = None,
    ) -> Tensor:
        """``source[start:stop] @ weights[k]`` (into ``out`` when given); ``rows`` as in
        :func:`rows_product`."""
        linear_weights = self.linear_weights
        if (
            linear_weights is not None
            and (stop - start if rows is None else rows) >= self.min_rows
            and source.shape[0] > 0
        ):
            result = _linear_rows(source, start, stop, linear_weights[k])
            return result if out is None else out.copy_(result)
        return mm_rows(source, start, stop, self.weights[k], out)
