"""Speed of vinelpr.sparse against spconv (CPU) and a straightforward reference.

Everything is measured in one run, on vineyard-like voxel sets (undulating ground plus
canopy walls every 2.5 m, quantised at 0.6, 0.3 and 0.15 m and cropped to the N voxels
nearest the sensor): kernel-map build (its neighbour table included), forward
(inference, no autograd) and forward + backward (input and weight gradients; weight only
for the 1-channel input layer, whose features are constant ones) of single submanifold
layers. The implementations are timed
round-robin within every round, so they see the same machine load, and medians over the
rounds are reported. The whole per-layer table is measured in ``--runs`` passes (3 by
default), one after the other, and each ratio is the median of the passes' medians,
printed with the passes' spread, so that the noise of the small layers shows rather than
decides.
Ours runs at 1 and 2 threads; spconv is correct only at 1 thread
(its CPU scatter races with more, so its 2-thread figures are marked with the error
measured in this run); the reference is the obvious implementation (every offset
searched with searchsorted, autograd through index_select -> mm -> index_add_). Last, a
network of MinkUNeXt-VINE's shape on a 10k-voxel cloud, kernel maps built inside every
call (first, as in the library's models), with its exact work (multiply-adds of its
convolution products) and this machine's dense
matrix-product rate measured in the same run: the time the products alone would need,
and the network against the bare products of its convolutions (the floor: per layer the
faster design, per offset or gathered, run the faster way, at 2 torch threads or shared
by two single-threaded product workers), timed back to back in every round, with the
ratio's median and spread over the rounds (goals: forward <= 1.5x, forward+backward <= 2x
the floor); the forward at 2 threads and at 1 thread with 2 product workers. Last, where
the forward's time goes: its operators' time by class under the torch profiler (matrix
products, gathers, scatters, feature-wise modules, the rest), the time outside operators,
and the kernel maps timed apart.

    python benchmarks/bench_sparse.py            # full table, 3 passes (about 11 minutes)
    python benchmarks/bench_sparse.py --runs 1   # one pass (about 4 minutes)
    python benchmarks/bench_sparse.py --quick    # 3 rounds, sizes up to 20k
    python benchmarks/bench_sparse.py --kernels  # torch.mm against oneDNN per product shape
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from bench_common import add_malloc_option, apply_malloc_option, malloc_setting
from vinelpr.sparse import (
    GELU,
    BatchNorm,
    Conv3d,
    ConvTranspose3d,
    GeM,
    LayerNorm,
    MapPlan,
    ParentMap,
    ReLU,
    SparseTensor,
    cat,
    kernel_offsets,
    sparse_quantize,
)
from vinelpr.sparse.products import (
    PACKED_ROWS_HINT,
    cpu_capability,
    onednn_linear,
    onednn_mm,
    onednn_products,
    set_onednn_products,
)
from vinelpr.sparse.workers import run_split, set_product_workers

SIZES = {5_000: 0.6, 20_000: 0.3, 80_000: 0.15}
LAYERS = [(32, 32, 3), (32, 128, 3), (128, 32, 3), (1, 32, 5)]
NETWORK_VOXELS = 10_000


# --------------------------------------------------------------------------- data


def vineyard_points(seed: int = 0, radius: float = 30.0) -> np.ndarray:
    """A trellis vineyard: undulating ground, canopy walls every 2.5 m, trunks and posts."""
    rng = np.random.default_rng(seed)
    n_ground = int(400 * math.pi * radius**2)
    r = radius * np.sqrt(rng.random(n_ground))
    a = rng.random(n_ground) * 2 * math.pi
    gx, gy = r * np.cos(a), r * np.sin(a)
    gz = 0.3 * np.sin(gx / 15) + 0.2 * np.cos(gy / 11) + rng.normal(0, 0.03, n_ground)
    parts = [np.stack([gx, gy, gz], 1)]
    for row_y in np.arange(-radius, radius, 2.5) + 0.7:
        half = math.sqrt(max(radius**2 - row_y**2, 0.0))
        if half < 1:
            continue
        n = int(1500 * 2 * half)
        x = rng.uniform(-half, half, n)
        z = rng.uniform(0.6, 2.0, n)
        density = 0.5 + 0.5 * np.sin(x * 1.7 + row_y) * np.cos(z * 3.0)
        keep = rng.random(n) < 0.35 + 0.65 * density  # leafy gaps
        y = row_y + np.clip(rng.normal(0, 0.15, n), -0.3, 0.3)
        parts.append(np.stack([x[keep], y[keep], z[keep] + 0.2], 1))
        trunks = np.arange(-half, half, 1.0)
        tz = rng.uniform(0, 0.8, (trunks.size, 20))
        parts.append(
            np.stack([np.repeat(trunks, 20), np.full(trunks.size * 20, row_y), tz.ravel()], 1)
        )
        posts = np.arange(-half, half, 5.0)
        pz = rng.uniform(0, 2.3, (posts.size, 60))
        parts.append(
            np.stack([np.repeat(posts, 60), np.full(posts.size * 60, row_y), pz.ravel()], 1)
        )
    return np.concatenate(parts).astype(np.float32)


def vineyard_coords(n: int, voxel: float, points: np.ndarray) -> Tensor:
    """The ``n`` voxels (batch 0) nearest to the sensor of the quantised vineyard."""
    vox, _ = sparse_quantize(points, voxel)
    centre = (vox[:, :2].astype(np.float64) + 0.5) * voxel
    order = np.argsort(np.hypot(centre[:, 0], centre[:, 1]), kind="stable")
    if vox.shape[0] < n:
        raise SystemExit(f"only {vox.shape[0]} voxels at {voxel} m, {n} asked")
    keep = np.sort(order[:n])
    coords = np.concatenate([np.zeros((n, 1), np.int32), vox[keep]], 1)
    return torch.from_numpy(coords)


# --------------------------------------------------------------------------- timing


@dataclass
class Impl:
    """One implementation of one layer: callables for each measured phase."""

    name: str
    threads: int
    phases: dict[str, Callable[[], object]]
    note: str = ""
    workers: int = 1  # product workers (vinelpr.sparse.workers); they share at 1 thread
    #: the engine's float32 products through the other kernel than this processor's
    #: default: "mm" (torch.mm) or "onednn"; "" for the default
    other_kernel: str = ""


#: Untimed pause after 2-thread work before a 1-thread measurement, in which the OpenMP
#: threads of the 2-thread team stop spinning on the core that a product worker needs.
SETTLE_S = 0.02


def configure(threads: int, workers: int = 1) -> None:
    """Torch intra-op threads and product workers for the next measurement."""
    if threads < torch.get_num_threads():
        time.sleep(SETTLE_S)
    torch.set_num_threads(threads)
    set_product_workers(workers)


PHASES = ("map", "fwd", "fwdbwd")


#: Per-round times (ms) of the last :func:`interleaved` call: impl -> phase -> samples.
Samples = dict[str, dict[str, list[float]]]


def interleaved(
    impls: list[Impl], phases: tuple[str, ...], repeats: int, samples_out: Samples | None = None
) -> dict[str, dict]:
    """Median ms of every (impl, phase), the impls timed round-robin within each round so
    that they see the same machine load; ``samples_out`` receives the per-round times."""
    out: dict[str, dict[str, float]] = {i.name: {} for i in impls}
    for phase in phases:
        runners = [i for i in impls if phase in i.phases]
        for impl in runners:  # warm-up
            configure(impl.threads, impl.workers)
            impl.phases[phase]()
        samples: dict[str, list[float]] = {i.name: [] for i in runners}
        for r in range(repeats):
            order = runners[r % len(runners) :] + runners[: r % len(runners)]
            for impl in order:
                configure(impl.threads, impl.workers)
                t0 = time.perf_counter()
                impl.phases[phase]()
                samples[impl.name].append(time.perf_counter() - t0)
        for name, values in samples.items():
            out[name][phase] = 1e3 * statistics.median(values)
            if samples_out is not None:
                samples_out.setdefault(name, {})[phase] = [1e3 * v for v in values]
    return out


def round_ratio(samples: Samples, slow: str, fast: str, phase: str) -> tuple[float, float, float]:
    """Median, min and max over the rounds of ``slow`` / ``fast`` timed in the same round."""
    ratios = [
        a / b for a, b in zip(samples[slow][phase], samples[fast][phase], strict=True) if b > 0
    ]
    return statistics.median(ratios), min(ratios), max(ratios)


# --------------------------------------------------------------------------- ours


def ours_impl(coords: Tensor, layer: tuple[int, int, int], weight: Tensor, threads: int) -> Impl:
    c_in, c_out, k = layer
    conv = Conv3d(c_in, c_out, k)
    with torch.no_grad():
        conv.weight.copy_(weight)
    feats = torch.randn(coords.shape[0], c_in, generator=torch.Generator().manual_seed(1))

    def build() -> None:  # the map with its neighbour table, as spconv builds its indices
        SparseTensor(coords, feats).manager.kernel_map(1, 1, k).table("b")

    x = SparseTensor(coords, feats)
    x.manager.kernel_map(1, 1, k)

    def forward() -> None:
        with torch.no_grad():
            conv(x)

    xg = x.replace(feats.clone().requires_grad_(c_in > 1))

    def forward_backward() -> None:
        conv.weight.grad = None
        conv(xg).feats.sum().backward()

    return Impl(
        f"ours-{threads}t", threads, {"map": build, "fwd": forward, "fwdbwd": forward_backward}
    )


def ours_output(coords: Tensor, feats: Tensor, weight: Tensor, k: int) -> Tensor:
    conv = Conv3d(weight.shape[1], weight.shape[2], k)
    with torch.no_grad():
        conv.weight.copy_(weight)
        return conv(SparseTensor(coords, feats)).feats


# --------------------------------------------------------------------------- reference


class ReferenceConv:
    """The straightforward implementation: every offset searched with sort + searchsorted,
    then autograd through index_select -> mm -> index_add per offset."""

    def __init__(self, coords: Tensor, k: int) -> None:
        c = coords.long()
        lo = c[:, 1:].min(0).values - k
        ext = c[:, 1:].max(0).values - lo + k + 1
        ex, ey, ez = (int(v) for v in ext)
        keys = ((c[:, 0] * ex + c[:, 1] - lo[0]) * ey + c[:, 2] - lo[1]) * ez + c[:, 3] - lo[2]
        sorted_keys, perm = torch.sort(keys)
        self.pairs = []
        for o in kernel_offsets(k).tolist():
            q = keys + (o[0] * ey + o[1]) * ez + o[2]
            pos = torch.searchsorted(sorted_keys, q).clamp_(max=keys.numel() - 1)
            hit = sorted_keys[pos] == q
            self.pairs.append((perm[pos[hit]], hit.nonzero().squeeze(1)))
        self.n = keys.numel()

    def __call__(self, x: Tensor, weight: Tensor) -> Tensor:
        out = x.new_zeros((self.n, weight.shape[2]))
        for w, (i, o) in zip(weight, self.pairs, strict=True):
            out.index_add_(0, o, x.index_select(0, i) @ w)
        return out


def reference_impl(
    coords: Tensor, layer: tuple[int, int, int], weight: Tensor, threads: int
) -> Impl:
    c_in, _, k = layer
    feats = torch.randn(coords.shape[0], c_in, generator=torch.Generator().manual_seed(1))
    conv = ReferenceConv(coords, k)

    def forward() -> None:
        with torch.no_grad():
            conv(feats, weight)

    wg = weight.clone().requires_grad_(True)
    fg = feats.clone().requires_grad_(c_in > 1)

    def forward_backward() -> None:
        wg.grad = None
        conv(fg, wg).sum().backward()

    phases = {"map": lambda: ReferenceConv(coords, k), "fwd": forward, "fwdbwd": forward_backward}
    return Impl(f"reference-{threads}t", threads, phases)


# --------------------------------------------------------------------------- spconv


def load_spconv():
    """spconv.pytorch with its CUDA stream lookup patched for a CPU-only torch, or None."""
    try:
        import spconv.pytorch as sp
        import spconv.pytorch.ops as sp_ops
    except Exception as err:  # not installed, or its native build does not load
        return None, f"{type(err).__name__}: {err}"
    if not torch.cuda.is_available():
        sp_ops.get_current_stream = lambda: 0  # only here, for this benchmark
    return sp, ""


class SpconvLayer:
    """A spconv SubMConv3d with our weight, its indices cached after the first call."""

    def __init__(self, sp, coords: Tensor, layer: tuple[int, int, int], weight: Tensor) -> None:
        c_in, c_out, k = layer
        self.sp, self.k = sp, k
        idx = coords.clone()
        idx[:, 1:] -= idx[:, 1:].min(0).values
        self.indices = idx.int().contiguous()
        self.shape = [int(v) + 1 for v in idx[:, 1:].max(0).values]
        self.conv = sp.SubMConv3d(c_in, c_out, k, bias=False, indice_key="bench")
        with torch.no_grad():  # spconv weight layout (C_out, kx, ky, kz, C_in)
            self.conv.weight.copy_(weight.reshape(k, k, k, c_in, c_out).permute(4, 0, 1, 2, 3))
        self._cached = None

    def build_map(self) -> None:
        import spconv.pytorch.ops as sp_ops
        from spconv.core import ConvAlgo

        k = self.k
        sp_ops.get_indice_pairs(
            self.indices, 1, self.shape, ConvAlgo.Native, [k] * 3, [1] * 3, [k // 2] * 3,
            [1] * 3, [0] * 3, True, False,
        )  # fmt: skip

    def forward(self, feats: Tensor) -> Tensor:
        indice_dict = None if self._cached is None else self._cached.indice_dict
        x = self.sp.SparseConvTensor(feats, self.indices, self.shape, 1, indice_dict=indice_dict)
        y = self.conv(x)
        if self._cached is None:
            self._cached = y
        return y.features


def spconv_impl(
    sp, coords: Tensor, layer: tuple[int, int, int], weight: Tensor, threads: int
) -> Impl:
    c_in, _, k = layer
    feats = torch.randn(coords.shape[0], c_in, generator=torch.Generator().manual_seed(1))
    layer_sp = SpconvLayer(sp, coords, layer, weight)
    torch.set_num_threads(threads)
    ours = ours_output(coords, feats, weight, k)
    scale = float(ours.abs().max().clamp(min=1e-12))
    with torch.no_grad():
        err = max(float((layer_sp.forward(feats) - ours).abs().max()) / scale for _ in range(3))

    def forward() -> None:
        with torch.no_grad():
            layer_sp.forward(feats)

    fg = feats.clone().requires_grad_(c_in > 1)

    def forward_backward() -> None:
        layer_sp.conv.weight.grad = None
        layer_sp.forward(fg).sum().backward()

    note = "ok" if err < 1e-4 else f"INCORRECT (max rel. error {err:.1e})"
    phases = {"map": layer_sp.build_map, "fwd": forward, "fwdbwd": forward_backward}
    return Impl(f"spconv-{threads}t", threads, phases, note)


# --------------------------------------------------------------------------- network


class MinkNeXtBlock(nn.Module):
    """1x1 in->p, LN, GELU; k3 p->4p, LN, GELU; k3 4p->p, LN; + residual; GELU."""

    def __init__(self, c_in: int, p: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            Conv3d(c_in, p, 1), LayerNorm(p), GELU(),
            Conv3d(p, 4 * p, 3), LayerNorm(4 * p), GELU(),
            Conv3d(4 * p, p, 3), LayerNorm(p),
        )  # fmt: skip
        self.shortcut = None if c_in == p else nn.Sequential(Conv3d(c_in, p, 1), BatchNorm(p))
        self.act = GELU()

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = self.body(x)
        res = x if self.shortcut is None else self.shortcut(x)
        return self.act(out.replace(out.feats + res.feats))


def _down(c_in: int, c_out: int, block_out: int) -> nn.Sequential:
    return nn.Sequential(
        Conv3d(c_in, c_out, 2, stride=2), BatchNorm(c_out), ReLU(), MinkNeXtBlock(c_out, block_out)
    )


class MinkUNeXtVineShape(nn.Module):
    """A network of MinkUNeXt-VINE's shape (METHOD.md section 3), 192-d GeM output; like
    the library's sparse models it builds its last forward's kernel maps first."""

    def __init__(self) -> None:
        super().__init__()
        self.map_plan: MapPlan | None = None
        self.conv0 = nn.Sequential(Conv3d(1, 32, 5), BatchNorm(32), ReLU())
        self.down1 = _down(32, 32, 32)
        self.down2 = _down(32, 32, 64)
        self.down3 = _down(64, 64, 128)
        self.down4 = _down(128, 128, 256)
        self.up4 = ConvTranspose3d(256, 192, 2, stride=2)
        self.up4_post = nn.Sequential(BatchNorm(192), ReLU())
        self.block5 = MinkNeXtBlock(320, 192)
        self.up5 = ConvTranspose3d(192, 192, 2, stride=2)
        self.pool = GeM()

    def forward(self, inputs: SparseTensor) -> Tensor:
        if self.map_plan is not None:
            inputs.manager.build_maps(self.map_plan)
        x = self.conv0(inputs)
        x = self.down1(x)
        x = self.down2(x)
        d3 = self.down3(x)
        x = self.down4(d3)
        x = self.up4_post(self.up4(x, d3))
        x = self.block5(cat(x, d3))
        out = self.pool(self.up5(x))
        self.map_plan = inputs.manager.map_plan()
        return out


Product = tuple[int, int, int]  # (rows, inner, columns) of one matrix product


@dataclass
class ConvProducts:
    """The matrix products of one convolution's forward, in two arithmetic designs."""

    per_offset: list[Product]  # exact pairs: one product per kernel offset
    gathered: list[Product]  # im2col: every offset gathered, missing neighbours included
    first: bool  # reads the network input (no input gradient in the backward)

    @property
    def multiply_adds(self) -> int:
        return sum(m * k * n for m, k, n in self.per_offset)


def network_products(net: nn.Module, coords: Tensor) -> list[ConvProducts]:
    """The products of every convolution of one forward, from the kernel maps it builds."""
    found: list[ConvProducts] = []

    def record(module: nn.Module, inputs: tuple, output: SparseTensor) -> None:
        x, c_in, c_out = inputs[0], module.in_channels, module.out_channels
        first = not found
        if module.kernel_size == 1 and module.stride == 1:
            found.append(ConvProducts([(len(x), c_in, c_out)], [(len(x), c_in, c_out)], first))
            return
        fine, coarse = sorted((x.stride, output.stride))
        kmap = x.manager.kernel_map(fine, coarse, module.kernel_size)
        if isinstance(kmap, ParentMap):  # one product over parent slots
            kv = kmap.kernel_volume
            if isinstance(module, ConvTranspose3d):
                slots = [(kmap.n_coarse, c_in, kv * c_out)]
            else:
                slots = [(kmap.n_coarse, kv * c_in, c_out)]
            children = torch.bincount(kmap.kidx, minlength=kv).tolist()
            per_child = [(count, c_in, c_out) for count in children if count]
            found.append(ConvProducts(per_child, slots, first))
            return
        per_offset = [(count, c_in, c_out) for count in kmap.counts if count]
        gathered = [(len(output), kmap.kernel_volume * c_in, c_out)]
        found.append(ConvProducts(per_offset, gathered, first))

    convs = [m for m in net.modules() if isinstance(m, Conv3d | ConvTranspose3d)]
    hooks = [m.register_forward_hook(record) for m in convs]
    try:
        with torch.no_grad():
            net(SparseTensor(coords, torch.ones(coords.shape[0], 1)))
    finally:
        for hook in hooks:
            hook.remove()
    return found


def synchronize(device: str) -> None:
    """Wait for the device's queued work (CUDA); nothing on the CPU."""
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def median_ms(run: Callable[[], object], repeats: int, device: str = "cpu") -> float:
    """Median ms of ``run`` over ``repeats`` calls, after one warm-up call."""
    run()
    samples = []
    for _ in range(repeats):
        synchronize(device)
        t0 = time.perf_counter()
        run()
        synchronize(device)
        samples.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(samples)


@dataclass
class Design:
    """A convolution's fastest bare products: which design, how run, and their ms."""

    conv: ConvProducts
    products: list[Product]
    shared: bool  # over two single-threaded product workers (else at 2 torch threads)
    kernel: str  # "mm" (torch.mm, MKL) or "onednn" (oneDNN's linear primitive)
    ms: float
    two_threads: Design | None = None  # the fastest at 2 torch threads


def faster_designs(convs: list[ConvProducts], repeats: int, device: str = "cpu") -> list[Design]:
    """Each convolution's fastest design (per offset or all offsets gathered) with its
    forward time in ms; their times sum to the forward's bare-products floor. On the CPU
    each design is timed at 2 torch threads and shared by two single-threaded product
    workers (one split per convolution, as a layer of the network waits for its products
    before the next starts), each with both of torch's float32 product kernels (MKL's
    ``torch.mm`` and oneDNN's linear primitive, when this torch has it), and the fastest
    counts: 2-thread products of a few dozen rows run far below twice their 1-thread
    rate."""
    kernels = KERNELS if device == "cpu" and onednn_linear() is not None else ("mm",)
    designs = []
    for conv in convs:
        timed = []
        for products in (conv.per_offset, conv.gathered):
            for shared in (False, True) if device == "cpu" else (False,):
                for kernel in kernels:
                    if shared:
                        configure(1, 2)
                    else:
                        configure(2)
                    run = products_runner(products, device, shared, kernel)
                    timed.append(
                        Design(conv, products, shared, kernel, median_ms(run, repeats, device))
                    )
        best = min(timed, key=lambda d: d.ms)
        best.two_threads = min((d for d in timed if not d.shared), key=lambda d: d.ms)
        designs.append(best)
    configure(2)
    return designs


def _halved(products: list[Product]) -> list[Product]:
    """One product as two row halves (items for two workers); several stay as they are."""
    if len(products) != 1 or products[0][0] < 2:
        return products
    m, k, n = products[0]
    return [(m // 2, k, n), (m - m // 2, k, n)]


#: torch's float32 product kernels on the CPU: MKL's ``torch.mm``, oneDNN's linear.
KERNELS = ("mm", "onednn")


def products_runner(
    products: list[Product], device: str = "cpu", shared: bool = False, kernel: str = "mm"
) -> Callable[[], None]:
    """A callable that runs the bare products one after another, or, with ``shared``,
    hands them out (a single product as two row halves) to the product workers in one
    split, as the engine does (needs 1 torch thread and 2 product workers); ``kernel``
    from :data:`KERNELS` (oneDNN returns a new tensor, as the engine uses it).

    Every product has its own right-hand side (as the weights of distinct offsets and
    layers), while the left-hand sides share one scratch buffer, as freshly gathered rows
    would be in the caches: a lower bound for the products of a real convolution.
    """
    if shared:
        products = _halved(products)
    gen = torch.Generator().manual_seed(0)
    lhs = torch.randn(max(m * k for m, k, _ in products), generator=gen).to(device)
    out = torch.empty(max(m * n for m, _, n in products), device=device)
    operands = [
        (
            lhs[: m * k].view(m, k),
            torch.randn(k, n, generator=gen).to(device),
            out[: m * n].view(m, n),
        )
        for m, k, n in products
    ]

    work = sum(m * k * n for m, k, n in products)

    def multiply(items: Sequence[int]) -> None:
        for i in items:
            a, b, dst = operands[i]
            if kernel == "onednn":
                onednn_mm(a, b, padded=False)
            else:
                torch.mm(a, b, out=dst)

    def run() -> None:
        if shared:
            run_split(multiply, range(len(operands)), work)
        else:
            multiply(range(len(operands)))
        synchronize(device)

    return run


def floor_products(design: Design, backward: bool) -> list[Product]:
    """The products of one convolution's part of the floor: its faster design, plus, with
    ``backward``, the input-gradient and weight-gradient products (no input gradient for
    the layer reading the network input)."""
    conv, products = design.conv, list(design.products)
    if backward:
        if not conv.first:
            products += [(m, n, k) for m, k, n in design.products]  # dL/dx = dL/dy W^T
        products += [(k, m, n) for m, k, n in design.products]  # dL/dW = x^T dL/dy
    return products


def floor_runner(designs: list[Design], backward: bool, device: str = "cpu") -> Callable[[], None]:
    """The floor of a forward (or forward+backward): the products of every convolution in
    its fastest design, way and kernel; the shared ones first (one split per
    convolution), then the 2-thread ones, so that the threads change once (in the other
    order the spinning OpenMP threads slow the shared products down)."""
    two = [
        products_runner(
            [
                p
                for d in designs
                if not d.shared and d.kernel == kernel
                for p in floor_products(d, backward)
            ],
            device,
            kernel=kernel,
        )
        for kernel in KERNELS
        if any(not d.shared and d.kernel == kernel for d in designs)
    ]
    shared = [
        products_runner(floor_products(d, backward), device, shared=True, kernel=d.kernel)
        for d in designs
        if d.shared
    ]

    def run() -> None:  # threads set directly: configure's settle would be timed
        if shared:
            torch.set_num_threads(1)
            set_product_workers(2)
            for products in shared:
                products()
            torch.set_num_threads(2)
        for products in two:
            products()

    return run


def network_against_floor(
    nets: list[Impl], designs: list[Design], repeats: int, device: str = "cpu"
) -> dict[str, dict[str, tuple[float, float, list[float]]]]:
    """Per phase (fwd, fwdbwd) and network configuration: median network ms, median floor
    ms and the per-round ratios; every configuration and the floor are timed back to back
    (rotating order) in every round so that they see the same machine load."""
    floors = {
        "fwd": floor_runner(designs, backward=False, device=device),
        "fwdbwd": floor_runner(designs, backward=True, device=device),
    }
    out: dict[str, dict[str, tuple[float, float, list[float]]]] = {}
    for phase, floor in floors.items():
        nets_now = [net for net in nets if phase in net.phases]
        calls = [("floor", 2, 1, floor)] + [
            (net.name, net.threads, net.workers, net.phases[phase]) for net in nets_now
        ]
        times: dict[str, list[float]] = {name: [] for name, *_ in calls}
        for _, threads, workers, call in calls:  # warm-up
            configure(threads, workers)
            call()
        for r in range(repeats):
            for name, threads, workers, call in calls[r % len(calls) :] + calls[: r % len(calls)]:
                configure(threads, workers)  # the floor sets its own as it goes (untimed)
                t0 = time.perf_counter()
                call()
                times[name].append(1e3 * (time.perf_counter() - t0))
        floor_ms = statistics.median(times["floor"])
        out[phase] = {
            net.name: (
                statistics.median(times[net.name]),
                floor_ms,
                [a / b for a, b in zip(times[net.name], times["floor"], strict=True)],
            )
            for net in nets_now
        }
    configure(2)
    return out


#: Operator names of the forward's breakdown (:func:`forward_breakdown`), by what they do;
#: every other operator counts as "other operators".
OP_CLASSES = {
    "products": (
        "aten::mm",
        "aten::addmm",
        "aten::addmm_",
        "aten::bmm",
        "mkldnn::_linear_pointwise",
    ),
    "gathers": ("aten::index_select", "aten::index", "aten::gather", "aten::embedding_bag"),
    "scatters": ("aten::index_add_", "aten::scatter_add_", "aten::index_copy_", "aten::scatter_"),
    "feature-wise": (
        "aten::gelu",
        "aten::native_layer_norm",
        "aten::native_batch_norm",
        "aten::clamp_min",
        "aten::relu",
        "aten::pow",
        "aten::cat",
    ),
}


@dataclass
class Breakdown:
    """Where one CPU forward's time goes (ms per forward, see :func:`forward_breakdown`)."""

    classes: dict[str, float]  # operators' self time by class, and the time outside them
    largest_other: list[tuple[str, float]]  # the largest "other operators"
    profiled_ms: float  # mean wall time of the profiled forwards
    plain_ms: float  # median wall time of as many forwards without the profiler
    maps_ms: float  # building the forward's kernel maps
    floor_ms: float  # the forward's bare-products floor
    two_threads_floor_ms: float  # the same with every layer at 2 torch threads


def forward_breakdown(coords: Tensor, designs: list[Design], rounds: int) -> Breakdown:
    """Where the CPU forward's time goes at 2 torch threads: the self time of its
    operators by class (:data:`OP_CLASSES`, torch profiler; an operator's time is wall
    time on the calling thread, its intra-op threads included) and the rest of the
    profiled wall time (Python, the autograd functions' own code, dispatch, the
    profiler's bookkeeping); the wall time of as many unprofiled forwards; building the
    kernel maps, which the forwards find built; and the floor of ``designs`` (as run
    against the network, and with every layer at 2 torch threads). All are timed one after
    the other in every round, so that they see the same machine load."""
    from torch.profiler import ProfilerActivity, profile

    configure(2)
    torch.manual_seed(0)
    net = MinkUNeXtVineShape().eval()
    ones = torch.ones(coords.shape[0], 1)
    with torch.no_grad():
        net(SparseTensor(coords, ones))  # records the map plan
        plan = net.map_plan
        assert plan is not None

        def prepared() -> SparseTensor:
            inputs = SparseTensor(coords, ones)
            inputs.manager.build_maps(plan)
            return inputs

        def build() -> None:
            SparseTensor(coords, ones).manager.build_maps(plan)

        alongside = {
            "floor": floor_runner(designs, backward=False),
            "two": floor_runner([d.two_threads or d for d in designs], backward=False),
            "maps": build,
        }
        net(prepared())  # warm-up
        for run in alongside.values():
            run()
        plain, profiled = [], []
        apart: dict[str, list[float]] = {name: [] for name in alongside}
        self_us: dict[str, float] = {}
        for _ in range(rounds):
            for name, run in alongside.items():
                configure(2)
                t0 = time.perf_counter()
                run()
                apart[name].append(time.perf_counter() - t0)
            configure(2)
            inputs = prepared()
            t0 = time.perf_counter()
            net(inputs)  # its build_maps finds every map built
            plain.append(time.perf_counter() - t0)
            inputs = prepared()
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                t0 = time.perf_counter()
                net(inputs)
                profiled.append(time.perf_counter() - t0)
            for event in prof.key_averages():
                self_us[event.key] = self_us.get(event.key, 0.0) + event.self_cpu_time_total
    classes = {name: 0.0 for name in OP_CLASSES}
    classes["other operators"] = 0.0
    other: list[tuple[str, float]] = []
    for key, us in self_us.items():
        if "::" not in key:
            continue  # an autograd function's own time: its Python, outside operators
        ms = us / 1e3 / rounds  # per forward
        name = next((c for c, ops in OP_CLASSES.items() if key in ops), "other operators")
        classes[name] += ms
        if name == "other operators":
            other.append((key.split("::", 1)[1], ms))
    profiled_ms = 1e3 * statistics.mean(profiled)  # the operators' times are sums too
    classes["outside operators"] = max(0.0, profiled_ms - sum(classes.values()))
    configure(2)
    ms = {name: 1e3 * statistics.median(times) for name, times in apart.items()}
    return Breakdown(
        classes,
        sorted(other, key=lambda item: -item[1])[:3],
        profiled_ms,
        1e3 * statistics.median(plain),
        ms["maps"],
        ms["floor"],
        ms["two"],
    )


def dense_matmul_rate(threads: int, repeats: int, device: str = "cpu") -> float:
    """GFLOP/s of this machine's dense float32 matrix product at ``threads`` (the best of
    a few well-shaped sizes and, on the CPU, of both product kernels; medians over
    ``repeats``): an upper bound for any product."""
    configure(threads)
    best = 0.0
    onednn = device == "cpu" and onednn_linear() is not None
    gen = torch.Generator().manual_seed(0)
    for m, k, n in ((4096, 512, 512), (2048, 1024, 1024), (2058, 864, 128)):
        a = torch.randn(m, k, generator=gen).to(device)
        b = torch.randn(k, n, generator=gen).to(device)
        out = torch.empty(m, n, device=device)
        runs = [lambda a=a, b=b, out=out: torch.mm(a, b, out=out)]
        if onednn:
            runs.append(lambda a=a, b=b: onednn_mm(a, b, padded=False))
        for run in runs:
            best = max(best, 2 * m * k * n / median_ms(run, repeats, device) / 1e6)
    return best


def network_impls(coords: Tensor, device: str = "cpu") -> list[Impl]:
    """The network's forward and forward+backward at 1 and 2 threads and its forward at
    1 thread with 2 product workers (the library's one-scan inference default; CPU), the
    last also with every float32 product through the other kernel than this processor's
    default (torch.mm where oneDNN is the default, oneDNN where torch.mm is; when this
    torch has oneDNN), or on ``device`` (CUDA: one entry, synchronised)."""
    torch.manual_seed(0)
    net = MinkUNeXtVineShape().to(device)
    coords = coords.to(device)
    ones = torch.ones(coords.shape[0], 1, device=device)

    def forward() -> None:
        net.eval()
        with torch.no_grad():
            net(SparseTensor(coords, ones))
        synchronize(device)

    def forward_backward() -> None:
        net.train()
        net.zero_grad(set_to_none=True)
        net(SparseTensor(coords, ones)).sum().backward()
        synchronize(device)

    phases = {"fwd": forward, "fwdbwd": forward_backward}
    if device != "cpu":
        return [Impl(f"ours-{device}", 2, phases)]

    default_onednn = onednn_products()

    def forward_other_kernel() -> None:
        previous = set_onednn_products(not default_onednn)
        try:
            forward()
        finally:
            set_onednn_products(previous)

    # the product workers share forwards only (training runs torch's threads)
    impls = [Impl(f"ours-{t}t", t, phases) for t in (1, 2)]
    impls.append(Impl("ours-1t+2w", 1, {"fwd": forward}, workers=2))
    if onednn_linear() is not None:
        other = "onednn" if not default_onednn else "mm"
        impls.append(
            Impl(
                f"ours-1t+2w-{other}",
                1,
                {"fwd": forward_other_kernel},
                workers=2,
                other_kernel=other,
            )
        )
    return impls


# --------------------------------------------------------------------------- main


def print_breakdown(coords: Tensor, designs: list[Design], rounds: int) -> None:
    """Print :func:`forward_breakdown` against the bare-products floor (and the floor with
    every layer at 2 torch threads, as this forward runs). The profiler slows the forward
    down, so the shares of the profiled forward are carried over to the unprofiled one."""
    found = forward_breakdown(coords, designs, rounds)
    total = found.profiled_ms
    floor_ms, two_threads_ms = found.floor_ms, found.two_threads_floor_ms
    print(
        f"  where the forward's time goes (2 threads, {rounds} forwards whose maps were built "
        f"beforehand: {found.plain_ms:.1f} ms each; {total:.1f} ms under the torch profiler, "
        "which times the operators; shares of that; the floors and maps timed in the same "
        "rounds):"
    )
    products = found.classes["products"]
    notes = {
        "products": f"{products / floor_ms:.2f}x the floor's {floor_ms:.1f} ms; "
        f"{products / two_threads_ms:.2f}x the {two_threads_ms:.1f} ms of its bare products "
        "with every layer at 2 torch threads",
        "other operators": "largest: "
        + ", ".join(f"{name} {ms:.1f}" for name, ms in found.largest_other),
        "outside operators": "Python, dispatch, the profiler's bookkeeping",
    }
    for name, ms in found.classes.items():
        note = f"  ({notes[name]})" if name in notes else ""
        print(f"    {name:<18} {ms:6.1f} ms {100 * ms / total:3.0f} %{note}")
    maps = f"{'kernel maps':<18} {found.maps_ms:6.1f} ms"
    print(f"    {maps}  (built apart, as every forward does first; profiled: not timed)")
    share = (products + found.classes["feature-wise"]) / total
    bound = share * found.plain_ms + found.maps_ms
    print(
        f"    products and feature-wise modules: {100 * share:.0f} % of the forward, about "
        f"{share * found.plain_ms:.1f} of its unprofiled {found.plain_ms:.1f} ms; with the maps "
        f"{bound:.1f} ms = {bound / floor_ms:.2f}x the floor (the network if gathers, scatters, "
        "other operators and Python cost nothing)"
    )


def describe(impl: Impl, device: str = "cpu") -> str:
    """How a network configuration runs, in words."""
    if device != "cpu":
        return device
    names = {"mm": "torch.mm", "onednn": "oneDNN"}
    mm = f", {names[impl.other_kernel]} products" if impl.other_kernel else ""
    if impl.workers > 1:
        return f"{impl.threads} thread + {impl.workers} product workers{mm}"
    return f"{impl.threads} thread(s){mm}"


def _row(n: int, layer: str, impl: str, t: dict[str, float], note: str) -> str:
    cells = " ".join(f"{t[p]:9.2f}" if p in t else f"{'-':>9}" for p in PHASES)
    return f"{n:>6} {layer:>13} {impl:>13} {cells}  {note}"


#: (rows, inner, columns) of products of the full-size model's layers, for ``--kernels``
KERNEL_SHAPES = (
    (16, 256, 1024),
    (13, 256, 1024),
    (64, 256, 256),
    (256, 128, 128),
    (1024, 256, 256),
    (2058, 832, 128),
    (2048, 64, 64),
    (8192, 32, 32),
    (4096, 32, 128),
    (4096, 128, 32),
    (512, 512, 512),
    (64, 1024, 256),
)


def _repeated(run: Callable[[], object], calls: int) -> Callable[[], None]:
    """``run`` called ``calls`` times in a row, as one timed sample."""

    def calls_of_run() -> None:
        for _ in range(calls):
            run()

    return calls_of_run


def print_kernels(repeats: int) -> None:
    """One-thread time of each :data:`KERNEL_SHAPES` product with ``torch.mm`` (MKL) and
    with oneDNN's linear kernel on the plain and on the packed weight, interleaved in
    ``repeats`` rounds, and the ratios to ``torch.mm``: the measurement behind the
    processor's default kernel (``vinelpr.sparse.products.ONEDNN_DEFAULT_CAPABILITIES``)."""
    linear = onednn_linear()
    if linear is None:
        print("this torch or processor has no oneDNN products to compare")
        return
    reorder = torch.ops.mkldnn._reorder_linear_weight
    default = "oneDNN" if onednn_products() else "torch.mm"
    print(
        f"float32 products at 1 thread, us (medians of {repeats} interleaved rounds); "
        f"the default kernel here: {default}"
    )
    print(
        f"{'rows x inner @ inner x columns':>31}  {'torch.mm':>9}  {'oneDNN':>9}  "
        f"{'packed':>9}  {'oneDNN/mm':>9}  {'packed/mm':>9}  {'mm GFLOP/s':>10}"
    )
    ratios = []
    for m, k, n in KERNEL_SHAPES:
        gen = torch.Generator().manual_seed(0)
        a, w = torch.randn(m, k, generator=gen), torch.randn(k, n, generator=gen)
        packed = reorder(w.t().contiguous(), PACKED_ROWS_HINT)
        runs = {
            "mm": lambda a=a, w=w: torch.mm(a, w),
            "onednn": lambda a=a, w=w: linear(a, w.t(), None, "none", [], ""),
            "packed": lambda a=a, p=packed: linear(a, p, None, "none", [], ""),
        }
        calls = max(5, int(2e8 / (m * k * n)))  # per timed sample, so that small ones count
        impls = [Impl(name, 1, {"fwd": _repeated(run, calls)}) for name, run in runs.items()]
        us = {
            name: 1e3 * found["fwd"] / calls
            for name, found in interleaved(impls, ("fwd",), repeats).items()
        }
        ratios.append(us["onednn"] / us["mm"])
        print(
            f"{f'{m} x {k} @ {k} x {n}':>31}  {us['mm']:9.1f}  {us['onednn']:9.1f}  "
            f"{us['packed']:9.1f}  {us['onednn'] / us['mm']:8.2f}x  "
            f"{us['packed'] / us['mm']:8.2f}x  {2 * m * k * n / us['mm'] / 1e3:10.0f}"
        )
    print(
        f"oneDNN / torch.mm over the shapes: median {statistics.median(ratios):.2f}x "
        f"(range {min(ratios):.2f}-{max(ratios):.2f}x)"
    )


# --------------------------------------------------------------------------- per layer

#: The ratio columns of the spconv table: (fast impl, phase), each against spconv-1t.
RATIO_COLUMNS = (
    ("ours-2t", "fwd"),
    ("ours-2t", "fwdbwd"),
    ("ours-1t", "fwd"),
    ("ours-1t", "fwdbwd"),
)
#: Targets of the ratio columns: ours at 2 threads >= 1.30x spconv-1t, at 1 thread >= 1.00x.
RATIO_TARGETS = (1.3, 1.3, 1.0, 1.0)


@dataclass
class LayerCell:
    """One (size, layer) cell of the per-layer table, over every pass of the run."""

    n: int
    layer: tuple[int, int, int]
    names: list[str]  # the implementations, in the order they were timed
    notes: dict[str, str]  # impl -> note, an INCORRECT one kept over the passes
    pass_samples: list[Samples]  # per-round times of each pass

    @property
    def name(self) -> str:
        return f"{self.layer[0]}->{self.layer[1]} k{self.layer[2]}"

    def times(self) -> dict[str, dict[str, float]]:
        """Median ms of every (impl, phase) over all rounds of all passes."""
        return {
            impl: {
                phase: statistics.median(v for s in self.pass_samples for v in s[impl][phase])
                for phase in phases
            }
            for impl, phases in self.pass_samples[0].items()
        }

    def ratios(self) -> list[tuple[float, list[float], float, float]]:
        """Per ratio column: the median over the passes of each pass's median per-round
        ratio, those pass medians, and the min and max over all rounds."""
        out = []
        for fast, phase in RATIO_COLUMNS:
            per_pass = [round_ratio(s, "spconv-1t", fast, phase) for s in self.pass_samples]
            medians = [median for median, _, _ in per_pass]
            out.append(
                (
                    statistics.median(medians),
                    medians,
                    min(lo for _, lo, _ in per_pass),
                    max(hi for _, _, hi in per_pass),
                )
            )
        return out


def layer_impls(
    sp, coords: Tensor, layer: tuple[int, int, int], args: argparse.Namespace
) -> list[Impl]:
    """The implementations timed on one layer: ours at 1 and 2 threads, spconv, the
    reference (as the options ask)."""
    c_in, c_out, k = layer
    gen = torch.Generator().manual_seed(0)
    weight = torch.randn(k**3, c_in, c_out, generator=gen) / math.sqrt(c_in * k**3)
    impls = [ours_impl(coords, layer, weight, t) for t in (1, 2)]
    if sp is not None:
        impls.append(spconv_impl(sp, coords, layer, weight, 1))
        if not args.no_spconv_2t:
            impls.append(spconv_impl(sp, coords, layer, weight, 2))
    if not args.no_reference:
        impls.append(reference_impl(coords, layer, weight, 2))
    return impls


def measure_layers(
    sizes: dict[int, float], points: np.ndarray, sp, args: argparse.Namespace, repeats: int
) -> list[LayerCell]:
    """Every (size, layer) cell timed in ``args.runs`` passes over the whole table, one
    after the other (so that the passes of a cell lie minutes apart), each pass with its
    own interleaved rounds."""
    coords_of = {n: vineyard_coords(n, voxel, points) for n, voxel in sizes.items()}
    cells: dict[tuple[int, tuple[int, int, int]], LayerCell] = {}
    for run in range(args.runs):
        for n, coords in coords_of.items():
            for layer in LAYERS:
                impls = layer_impls(sp, coords, layer, args)
                rounds = repeats if n < 80_000 or args.quick else args.repeats_large
                samples: Samples = {}
                interleaved(impls, PHASES, rounds, samples)
                cell = cells.setdefault(
                    (n, layer), LayerCell(n, layer, [i.name for i in impls], {}, [])
                )
                cell.pass_samples.append(samples)
                for impl in impls:  # the first note, or the first INCORRECT one
                    known = cell.notes.get(impl.name)
                    if known is None or ("INCORRECT" in impl.note and "INCORRECT" not in known):
                        cell.notes[impl.name] = impl.note
                where = f" (pass {run + 1}/{args.runs})" if args.runs > 1 else ""
                print(f"  measured N={n} {cell.name}{where}", file=sys.stderr, flush=True)
    return list(cells.values())


def print_layers(cells: list[LayerCell], with_spconv: bool, runs: int) -> None:
    """The per-layer times and, with spconv, the speed-up table with its targets and
    spreads."""
    if not cells:
        return
    header = f"{'N':>6} {'layer':>13} {'impl':>13} {'map':>9} {'fwd':>9} {'fwd+bwd':>9}  note"
    print(f"\n{header}\n{'-' * len(header)}")
    times_of = [cell.times() for cell in cells]
    for cell, times in zip(cells, times_of, strict=True):
        for name in cell.names:
            print(_row(cell.n, cell.name, name, times[name], cell.notes[name]))
    if not with_spconv:
        return
    print(
        "\nSpeed-up of ours over spconv at 1 thread (its only correct configuration), "
        "same run; targets: 2 threads >= 1.30x, 1 thread >= 1.00x (fwd and fwd+bwd)"
    )
    print(
        f"{'N':>6} {'layer':>13} {'fwd 2t':>8} {'f+b 2t':>8} {'fwd 1t':>8} {'f+b 1t':>8}"
        f" {'map 1t':>8} {'ref/ours f+b 2t':>16}"
    )
    worst = [math.inf] * len(RATIO_COLUMNS)
    worst_per_pass = [[math.inf] * len(RATIO_COLUMNS) for _ in range(runs)]
    spreads: list[str] = []
    for cell, t in zip(cells, times_of, strict=True):
        ratios = cell.ratios()
        vals = [median for median, _, _, _ in ratios]
        worst = [min(w, v) for w, v in zip(worst, vals, strict=True)]
        for run, row in enumerate(worst_per_pass):
            row[:] = [min(w, r[1][run]) for w, r in zip(row, ratios, strict=True)]
        if runs > 1:
            spreads.append(
                f"{cell.n:>6} {cell.name}: "
                + ", ".join(
                    f"{min(passes):.2f}-{max(passes):.2f}x ({lo:.2f}-{hi:.2f}x)"
                    for _, passes, lo, hi in ratios
                )
            )
        else:
            spreads.append(
                f"{cell.n:>6} {cell.name}: "
                + ", ".join(f"{lo:.2f}-{hi:.2f}x" for _, _, lo, hi in ratios)
            )
        ref = t.get("reference-2t")
        ref_ratio = f"{ref['fwdbwd'] / t['ours-2t']['fwdbwd']:.2f}x" if ref else "-"
        print(
            f"{cell.n:>6} {cell.name:>13} "
            + " ".join(f"{v:7.2f}x" for v in vals)
            + f" {t['spconv-1t']['map'] / t['ours-1t']['map']:7.2f}x {ref_ratio:>16}"
        )

    def verdict(row: list[float]) -> str:
        met = all(w >= goal for w, goal in zip(row, RATIO_TARGETS, strict=True))
        return "met" if met else "NOT met"

    print(f"{'worst':>20} " + " ".join(f"{w:7.2f}x" for w in worst), end="")
    print(f"  -> targets {verdict(worst)}")
    if runs > 1:
        for run, row in enumerate(worst_per_pass):
            label = f"pass {run + 1} worst"
            print(f"{label:>20} " + " ".join(f"{w:7.2f}x" for w in row) + f"  ({verdict(row)})")
        print(
            f"ratio cells: medians over the {runs} passes of each pass's median over its "
            "rounds of the ratio within a round; their spread (min-max of the passes' "
            "medians, then in brackets min-max over all rounds, same columns):"
        )
    else:
        print(
            "ratio cells: medians over the rounds of the ratio within each round; their "
            "spread (min-max over the rounds, same columns):"
        )
    for line in spreads:
        print(f"  {line}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9, help="rounds per measurement")
    parser.add_argument(
        "--repeats-large", type=int, default=5, help="rounds per measurement at 80k voxels"
    )
    parser.add_argument(
        "--runs",
        type=int,
        default=3,
        help="passes over the whole per-layer table, one after the other (default 3); the "
        "ratios are the medians of the passes' medians, with their spread",
    )
    parser.add_argument("--quick", action="store_true", help="3 rounds, sizes up to 20k")
    parser.add_argument("--no-reference", action="store_true", help="skip the reference")
    parser.add_argument("--no-spconv-2t", action="store_true", help="skip spconv at 2 threads")
    parser.add_argument("--network-only", action="store_true", help="only the network figures")
    parser.add_argument(
        "--kernels",
        action="store_true",
        help="only torch.mm against oneDNN on products of the full-size model's shapes",
    )
    parser.add_argument(
        "--device", default="cpu", help="device of the network figures (cuda needs --network-only)"
    )
    add_malloc_option(parser)
    args = parser.parse_args(argv)
    if args.device != "cpu" and not args.network_only:
        parser.error("--device other than cpu measures the network only: add --network-only")
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    repeats = 3 if args.quick else args.repeats
    sizes = {n: v for n, v in SIZES.items() if not (args.quick and n > 20_000)}
    if args.network_only:
        sizes = {}
    threads_before = torch.get_num_threads()
    kept = apply_malloc_option(args.default_malloc)
    print(
        f"torch {torch.__version__}, {os.cpu_count()} CPUs (capability "
        f"{cpu_capability() or 'unknown'}; float32 products by default through "
        f"{'oneDNN' if onednn_products() else 'torch.mm'}), load average "
        f"{', '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min); "
        f"medians of {repeats} interleaved rounds ({args.repeats_large} at 80k)"
        + (f" in each of {args.runs} passes over the per-layer table" if args.runs > 1 else "")
        + "; times in ms; "
        + malloc_setting(kept)
    )
    if args.kernels:
        print_kernels(repeats)
        torch.set_num_threads(threads_before)
        return 0
    sp, why = load_spconv()
    if sp is None:
        print(f"spconv not available ({why}); install the 'bench' extra to compare with it")
    points = vineyard_points()
    cells = measure_layers(sizes, points, sp, args, repeats)
    print_layers(cells, sp is not None, args.runs)

    net_coords = vineyard_coords(NETWORK_VOXELS, 0.6, points)
    impls = network_impls(net_coords, args.device)
    net = interleaved(impls, ("fwd", "fwdbwd"), repeats)
    n_params = sum(p.numel() for p in MinkUNeXtVineShape().parameters())
    print(
        f"\nMinkUNeXt-VINE-shaped network ({n_params:,} parameters) on {NETWORK_VOXELS} voxels "
        "(0.6 m), kernel maps built inside every call (first, from the last call's plan); "
        "forward in eval mode without autograd, forward+backward in train mode:"
    )
    for impl in impls:
        t = net[impl.name]
        both = f", forward+backward {t['fwdbwd']:6.1f} ms" if "fwdbwd" in t else ""
        print(f"  {describe(impl, args.device)}: forward {t['fwd']:6.1f} ms{both}")
    torch.manual_seed(0)
    convs = network_products(MinkUNeXtVineShape().to(args.device), net_coords.to(args.device))
    macs_fwd = sum(c.multiply_adds for c in convs)
    # backward: an input and a weight gradient per convolution (no input gradient for the
    # first, which reads the constant network input)
    macs_bwd = 2 * macs_fwd - sum(c.multiply_adds for c in convs if c.first)
    gf_fwd, gf_fb = 2e-9 * macs_fwd, 2e-9 * (macs_fwd + macs_bwd)
    on = "at 2 threads" if args.device == "cpu" else f"on {args.device}"
    rate = dense_matmul_rate(2, repeats, args.device)
    designs = faster_designs(convs, repeats, args.device)
    floor = sum(d.ms for d in designs)
    shared = sum(d.ms for d in designs if d.shared)
    ways = (
        f" (the fastest per layer of 2 torch threads and two single-threaded product workers, "
        f"each with torch.mm and with oneDNN's linear kernel; {sum(d.shared for d in designs)} "
        f"of {len(designs)} layers, {shared:.1f} ms, shared; "
        f"{sum(d.kernel == 'onednn' for d in designs)} with oneDNN)"
        if args.device == "cpu"
        else ""
    )
    print(
        f"  work (exact pairs): {gf_fwd:.2f} GFLOP of convolution products per forward, "
        f"{gf_fb:.2f} per forward+backward. At this machine's dense matmul rate, measured "
        f"now ({rate:.0f} GFLOP/s {on}), they would take {1e3 * gf_fwd / rate:.1f} ms "
        f"and {1e3 * gf_fb / rate:.1f} ms. The forward's bare products in their real shapes "
        f"(per offset or all offsets gathered, whichever is faster per layer; no gather, no "
        f"scatter) take {floor:.1f} ms{ways}."
    )
    nets = [impl for impl in impls if impl.threads == 2 or impl.workers == 2]
    against = network_against_floor(nets, designs, repeats, args.device)
    print(
        f"  the network against its bare-products floor, back to back in each of {repeats} "
        f"rounds ({'on 2 cores' if args.device == 'cpu' else on}):"
    )
    for phase, label, goal, work in (
        ("fwd", "forward", 1.5, gf_fwd),
        ("fwdbwd", "forward+backward", 2.0, gf_fb),
    ):
        for impl in nets:
            if impl.name not in against[phase]:
                continue
            net_ms, floor_ms, ratios = against[phase][impl.name]
            ratio = statistics.median(ratios)
            print(
                f"    {label:<16} {describe(impl, args.device):<29} network {net_ms:6.1f} ms, "
                f"floor {floor_ms:6.1f} ms: {ratio:.2f}x (rounds {min(ratios):.2f}-"
                f"{max(ratios):.2f}x); goal <= {goal:.1f}x -> "
                f"{'met' if ratio <= goal else 'NOT met'}; sustained "
                f"{1e3 * work / net_ms:.0f} of {rate:.0f} GFLOP/s dense"
            )
    if args.device == "cpu":
        print_breakdown(net_coords, designs, repeats)
    print(f"load average at the end: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    configure(threads_before)
    return 0


if __name__ == "__main__":
    sys.exit(main())
