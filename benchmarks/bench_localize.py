"""End-to-end latency of on-line localisation per Livox + Velodyne scan pair.

Fused MinkUNeXt-VINE at its full default size (untrained weights: timing only) with a
re-ranking head over the top 25 (``--inputs``: the default q,d,sc, whose re-ranking
stage includes the query's Scan Context and its 25 pair distances, or the paper's q,d),
against maps of 1e3, 1e4 and 1e5 scans filled with synthetic descriptors (and Scan
Context matrices). Each pair goes through every stage of
:class:`vinelpr.localize.Localizer`: fusion, preprocessing, forward, exact search
(faiss flat when installed, else numpy) and re-ranking. Reported: p50 and p95 of the
end-to-end time over ``--pairs`` pairs x ``--repeats``, the per-stage medians and the
ratio of each map's p95 to the smallest map's p95 measured in the same run (how the
cost grows with the map). Goal: p95 <= 50 ms at 1e4 scans. The model has its BatchNorm
folded as in the Localizer; ``--precision bfloat16`` or ``int8`` runs its large
convolutions' products in that precision (the pairs repeat, so their kernels' set-up is
paid once: see ``bench_precision.py`` for new scans); ``--compare-precision`` alternates
that precision with float32 on distinct pairs in one process.

Before the timed pairs, ``--warmup`` other pairs of the same simulated site are
localised untimed, as on a robot that has been running: oneDNN sets up a kernel for
every new product and GELU shape (0.2-0.5 ms each), a process's first scans bring dozens
of them, and later scans few. ``--warmup 0`` warms up with the first timed pair only, as
this script did before: the first pass over the pairs of the first map then pays those
set-ups.

    python benchmarks/bench_localize.py [--sizes 1e3,1e4,1e5] [--pairs 8] [--repeats 3]
                                        [--threads 2] [--preset tiny]
    python benchmarks/bench_localize.py --load 2 [--thread-counts 1,2] [--sizes 1e4]
                                        [--load-rounds 4]
    python benchmarks/bench_localize.py --compare-products --pairs 64 --sizes 1e4
    python benchmarks/bench_localize.py --compare-weights --pairs 64 --sizes 1e4
    python benchmarks/bench_localize.py --compare-precision --precision int8 --pairs 64 \
        --sizes 1e4

The pairs are simulated with ``vinelpr.sim`` (``--preset``, default ``tiny``).

``--load N`` measures steadiness instead: for each of ``--thread-counts``, p50 / p95 on
the idle machine and with N busy background processes that this script starts itself
(each spins one core, bounded by ``--load-seconds``, and all are stopped at the end),
printed side by side with the loaded / idle ratio of the p95 (goal: at most 2x with
2 busy processes on 2 cores). Idle and loaded passes alternate in ``--load-rounds``
rounds (each: every setting, idle and loaded, ``--repeats`` passes over the pairs; the
busy processes paused in between), so that a machine whose speed drifts within minutes
weighs on both columns alike; the spread of the per-round ratios is printed too. The
OpenMP wait policy is whatever ``OMP_WAIT_POLICY`` says when the script starts (printed).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np

from bench_common import add_malloc_option, apply_malloc_option, malloc_setting


def simulated_pairs(
    preset: str, count: int
) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """Up to ``count`` (livox, velodyne) pairs of a simulated dataset and T_livox_velodyne."""
    from vinelpr.sim import simulate

    with tempfile.TemporaryDirectory() as folder:
        simulate(preset=preset, seed=0, out=folder, workers=1, progress=False)
        return dataset_pairs(folder, count)


def dataset_pairs(
    folder: str, count: int
) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """Up to ``count`` (livox, velodyne) pairs, evenly spread, of a dataset with both
    sensors (a simulated one, or ``vinelpr demo``'s ``runs/demo/data``) and
    T_livox_velodyne."""
    from vinelpr.datasets import load_dataset, read_calibration_yaml
    from vinelpr.fusion import pair_by_timestamp
    from vinelpr.fusion.dataset import relative_extrinsic
    from vinelpr.io import read_cloud

    manifest = load_dataset(folder, warn=False)
    extrinsic = relative_extrinsic(read_calibration_yaml(folder))
    found: list[tuple[str, str]] = []
    for _, rows in manifest.groups(("site", "campaign", "run")):
        run = manifest.select(rows)
        livox, velodyne = run.where(sensor="livox"), run.where(sensor="velodyne")
        pairing = pair_by_timestamp(livox.timestamp, velodyne.timestamp)
        for i, j in zip(pairing.reference, pairing.partner, strict=True):
            found.append((livox.path[i], velodyne.path[j]))
    step = max(1, len(found) // count)
    chosen = found[::step][:count]
    return [(read_cloud(a), read_cloud(b)) for a, b in chosen], extrinsic


def _spin(deadline: float, parent: int) -> None:
    """Keep one core busy until ``deadline`` (wall clock) or until the process ``parent``
    that started it is gone; on Linux the kernel also kills it when its parent dies (a
    paused spinner runs no check of its own)."""
    _die_with_parent()
    count = 0
    while time.time() < deadline and os.getppid() == parent:
        count += 1


def _die_with_parent() -> None:
    """Ask Linux to kill this process when its parent ends (``PR_SET_PDEATHSIG``); a no-op
    elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class BusyLoad:
    """``count`` processes that each spin one core for at most ``seconds``, switched on
    and off between blocks of measurements: paused (``SIGSTOP``, no CPU time) and resumed
    (``SIGCONT``) where the platform has those signals, else started and stopped each
    time. Use as a context manager: every process is stopped on exit."""

    def __init__(self, count: int, seconds: float) -> None:
        self.count = count
        self.seconds = seconds
        self.deadline = 0.0
        self.workers: list = []
        self.running = False
        self.pausable = hasattr(signal, "SIGSTOP") and hasattr(signal, "SIGCONT")

    def __enter__(self) -> BusyLoad:
        return self

    def __exit__(self, *_: object) -> None:
        self._stop()

    def on(self) -> None:
        """Spin every core of the load (started on first use)."""
        if self.running:
            return
        if self.workers and self.pausable:
            ended = [worker.exitcode for worker in self.workers if not worker.is_alive()]
            if ended and time.time() >= self.deadline:
                raise RuntimeError(
                    f"the busy processes reached --load-seconds ({self.seconds:g} s) before "
                    "the measurements ended; raise it"
                )
            if ended:
                raise RuntimeError(f"a busy process ended early (exit code {ended[0]})")
            for worker in self.workers:
                os.kill(worker.pid, signal.SIGCONT)
        else:
            context = multiprocessing.get_context("spawn")
            self.deadline = time.time() + self.seconds
            self.workers = [
                context.Process(target=_spin, args=(self.deadline, os.getpid()), daemon=True)
                for _ in range(self.count)
            ]
            for worker in self.workers:
                worker.start()
            time.sleep(0.5)  # let them reach the spin loop
        self.running = True
        time.sleep(0.05)  # let the scheduler spread them

    def off(self) -> None:
        """No load: the processes paused (or stopped where they cannot be)."""
        if not self.running:
            return
        if self.pausable:
            for worker in self.workers:
                if worker.is_alive():
                    os.kill(worker.pid, signal.SIGSTOP)
        else:
            self._stop()
        self.running = False
        time.sleep(0.05)

    def _stop(self) -> None:
        started = [worker for worker in self.workers if worker.pid is not None]
        for worker in started:
            if self.pausable and worker.is_alive():
                os.kill(worker.pid, signal.SIGCONT)  # a paused process ends when resumed
            worker.terminate()
        for worker in started:
            worker.join(timeout=5)
        self.workers = []
        self.running = False


def synthetic_database(num: int, dim: int, seed: int = 0, scan_context: bool = False):
    """A map of ``num`` random unit descriptors along a synthetic trajectory (with random
    Scan Context matrices when ``scan_context``)."""
    from vinelpr.localize import MapDatabase

    rng = np.random.default_rng(seed)
    desc = rng.normal(size=(num, dim)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    matrices = None
    if scan_context:
        matrices = rng.uniform(0.0, 4.0, size=(num, 20, 60)).astype(np.float32)
    return MapDatabase(
        descriptors=desc,
        ids=np.arange(num, dtype=np.int64),
        easting=400_000.0 + np.arange(num) * 0.5,
        northing=np.full(num, 5_000_000.0),
        timestamp=np.arange(num, dtype=np.int64) * 10**9,
        site=np.full(num, "vineyard"),
        campaign=np.full(num, "01"),
        stage=np.full(num, "flowering"),
        run=np.full(num, "run1"),
        sensor=np.full(num, "fused"),
        path=np.full(num, ""),
        zone="32N",
        scan_context=matrices,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1e3,1e4,1e5", help="map sizes (scans)")
    parser.add_argument("--pairs", type=int, default=8, help="scan pairs timed")
    parser.add_argument("--repeats", type=int, default=3, help="passes over the pairs")
    parser.add_argument(
        "--warmup",
        type=int,
        default=16,
        help="other pairs localised untimed first (0: the first timed pair only)",
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch / faiss threads (the localizer default)"
    )
    parser.add_argument(
        "--product-workers", type=int, default=2, help="sparse product workers (the default)"
    )
    parser.add_argument("--preset", default="tiny", help="simulator preset for the pairs")
    parser.add_argument("--rerank-k", type=int, default=25)
    parser.add_argument(
        "--inputs", default="q,d,sc", help="head inputs (default: the default head)"
    )
    parser.add_argument(
        "--precision",
        default="float32",
        choices=["float32", "bfloat16", "int8"],
        help="the convolutions' products (see bench_precision.py)",
    )
    kernel = parser.add_mutually_exclusive_group()
    kernel.add_argument(
        "--torch-mm",
        action="store_true",
        help="float32 products through torch.mm (the default on processors without AVX-512)",
    )
    kernel.add_argument(
        "--onednn",
        action="store_true",
        help="float32 products through oneDNN (the default with AVX-512)",
    )
    parser.add_argument(
        "--plain-weights",
        action="store_true",
        help="oneDNN reads the plain weights instead of its packed copies (for comparison)",
    )
    parser.add_argument(
        "--compare-products",
        action="store_true",
        help="oneDNN against torch.mm products in one process, alternated pair by pair, each "
        "pair once per kernel (new row counts every pair, as on a robot)",
    )
    parser.add_argument(
        "--compare-weights",
        action="store_true",
        help="oneDNN's packed against the plain weights in one process, alternated pair by "
        "pair, each pair once per setting",
    )
    parser.add_argument(
        "--compare-precision",
        action="store_true",
        help="--precision (bfloat16 or int8) against float32 products in one process, "
        "alternated pair by pair, each pair once per precision",
    )
    parser.add_argument(
        "--load", type=int, default=0, help="busy background processes (steadiness mode)"
    )
    parser.add_argument("--load-seconds", type=float, default=900.0, help="their time limit")
    parser.add_argument(
        "--load-rounds",
        type=int,
        default=4,
        help="steadiness mode: rounds of idle and loaded passes, interleaved",
    )
    parser.add_argument(
        "--thread-counts",
        default="1,2,1+2",
        help="settings compared in steadiness mode: N torch threads, or 1+2 (one torch "
        "thread and two product workers)",
    )
    add_malloc_option(parser)
    args = parser.parse_args()

    import torch

    from vinelpr.config import FusionConfig
    from vinelpr.localize import STAGES, Localizer, summarize_latency
    from vinelpr.localize.localizer import set_inference_threads
    from vinelpr.models import ModelDescriber, build_model
    from vinelpr.models.fold import fold_batchnorm
    from vinelpr.models.precision import set_product_precision
    from vinelpr.rerank import RerankHead
    from vinelpr.retrieval import IndexConfig, faiss_available

    kept = apply_malloc_option(args.default_malloc)
    set_inference_threads(args.threads, args.product_workers)
    from vinelpr.sparse import (
        onednn_products,
        packed_weights_on,
        set_onednn_products,
        set_packed_weights,
    )
    from vinelpr.sparse.products import cpu_capability

    if args.torch_mm or args.onednn:
        set_onednn_products(args.onednn)
    if args.plain_weights:
        set_packed_weights(False)
    kernel = ""  # the float32 products' kernel, for the header
    if args.precision == "float32" and not onednn_products():
        kernel = " (torch.mm)"
    elif args.precision == "float32":
        kernel = " (oneDNN, packed weights)" if packed_weights_on() else " (oneDNN)"
    torch.manual_seed(0)
    found, extrinsic = simulated_pairs(args.preset, args.pairs + max(args.warmup, 0))
    pairs, warmup = found[: args.pairs], found[args.pairs :]
    model, _ = fold_batchnorm(build_model("minkunext_vine").eval())  # as the Localizer's
    set_product_precision(model, args.precision)
    inputs = [name.strip() for name in args.inputs.split(",") if name.strip()]
    head = RerankHead(descriptor_dim=model.descriptor_dim, inputs=inputs).eval()
    describer = ModelDescriber(model, batch_size=1)
    sizes = [int(float(s)) for s in args.sizes.split(",") if s.strip()]
    backend = "faiss flat" if faiss_available() else "numpy brute force"
    print(
        f"fused MinkUNeXt-VINE ({sum(p.numel() for p in model.parameters()):,} parameters, "
        f"{model.descriptor_dim}-d) + ({', '.join(head.inputs)}) head over top "
        f"{args.rerank_k}; {len(pairs)} "
        f"simulated '{args.preset}' pairs x {args.repeats} after "
        + (
            f"{len(warmup)} other pair{'s' if len(warmup) > 1 else ''} untimed"
            if warmup
            else "one of them untimed"
        )
        + f"; search: {backend}; "
        f"{args.threads} torch thread(s), {args.product_workers} product worker(s); "
        f"BatchNorm folded; {args.precision} products{kernel}; "
        f"CPU capability {cpu_capability() or 'unknown'}; {malloc_setting(kept)}"
    )

    def make_localizer(num: int, threads: int) -> Localizer:
        return Localizer(
            describer,
            synthetic_database(num, model.descriptor_dim, scan_context=head.uses_geometry),
            sensor="fused",
            fusion=FusionConfig(),
            extrinsic=extrinsic,
            head=head,
            rerank_k=args.rerank_k,
            index=IndexConfig(kind="exact", threads=threads),
        )

    def warm_up(localizer: Localizer) -> None:
        for livox, velodyne in warmup or pairs[:1]:
            localizer.localize(livox, velodyne)

    def timed(localizer: Localizer, passes: int) -> list:
        return [
            localizer.localize(livox, velodyne).latency
            for _ in range(passes)
            for livox, velodyne in pairs
        ]

    def measure(localizer: Localizer) -> dict:
        warm_up(localizer)
        return summarize_latency(timed(localizer, args.repeats))

    if args.load > 0:
        steadiness(args, sizes[0], make_localizer, warm_up, timed)
        return
    for what in ("products", "weights", "precision"):
        if getattr(args, f"compare_{what}"):
            localizer = make_localizer(sizes[0], args.threads)
            compare(localizer, pairs, sizes[0], what, args.precision)
            return
    header = (
        f"{'map scans':>9}  {'p50 ms':>7}  {'p95 ms':>7}  {'x p95 of smallest':>17}  "
        + "  ".join(f"{name:>14}" for name in STAGES)
        + "  p95<=50"
    )
    print(header)
    base_p95 = None
    for num in sizes:
        summary = measure(make_localizer(num, args.threads))
        p50, p95 = summary["total"]["median"], summary["total"]["p95"]
        base_p95 = base_p95 or p95
        stages = "  ".join(f"{summary[name]['median']:>14.2f}" for name in STAGES)
        print(
            f"{num:>9d}  {p50:>7.1f}  {p95:>7.1f}  {p95 / base_p95:>17.2f}  {stages}  "
            f"{'yes' if p95 <= 50 else 'no':>7}"
        )
    print("stage columns: median ms per pair")


#: What ``--compare-products``, ``--compare-weights`` and ``--compare-precision``
#: alternate: the column's name, the two settings (the switch's True first) and the
#: description of their ratio (the precision's settings come from ``--precision``).
COMPARISONS = {
    "products": ("products", ("onednn", "mm"), "oneDNN / torch.mm"),
    "weights": ("weights", ("packed", "plain"), "packed / plain weights'"),
    "precision": ("products", ("reduced", "float32"), "reduced / float32"),
}


def compare(localizer, pairs: list, size: int, what: str, precision: str = "float32") -> None:
    """Per-pair latency under the two settings of ``what`` (:data:`COMPARISONS`):
    oneDNN against ``torch.mm`` products, oneDNN's packed weights against the plain
    ones, or ``precision`` products against float32; alternated in one process (the order
    swapped every pair), each pair localised once with each."""
    import statistics

    from vinelpr.models.precision import set_product_precision
    from vinelpr.sparse import (
        onednn_products,
        packed_weights_on,
        set_onednn_products,
        set_packed_weights,
    )
    from vinelpr.sparse.products import onednn_by_default, onednn_linear

    column, settings, ratio_name = COMPARISONS[what]
    if what == "precision":
        if precision == "float32":
            print("--compare-precision compares float32 with --precision bfloat16 or int8")
            return
        settings, ratio_name = (precision, "float32"), f"{precision} / float32"
        model = localizer.describer.model
        state = {"first": True}

        def switch(first: bool) -> bool:
            previous, state["first"] = state["first"], first
            set_product_precision(model, precision if first else "float32")
            return previous

    elif onednn_linear() is None or (what == "weights" and not packed_weights_on()):
        print(f"this torch or processor has no oneDNN {column} to compare")
        return
    elif what == "products":
        switch = set_onednn_products
    else:
        switch = set_packed_weights
    default = "onednn" if onednn_by_default() else "mm"
    if what == "products":
        print(f"the default kernel on this processor: {default}")
    elif what == "weights":  # oneDNN's products for both, whatever the default
        print(f"oneDNN's products for both (the default kernel on this processor: {default})")
    else:
        print(f"the other layers' and float32's products: {default}")
    kernel_before = set_onednn_products(True) if what == "weights" else onednn_products()
    localizer.localize(*pairs[0])  # warm-up of everything but the pairs' row counts
    stages: dict[str, dict[str, list[float]]] = {setting: {} for setting in settings}
    previous = switch(True)
    try:
        for j, (livox, velodyne) in enumerate(pairs[1:]):
            for setting in settings if j % 2 else settings[::-1]:
                switch(setting == settings[0])
                latency = localizer.localize(livox, velodyne).latency
                for name in ("forward", "total"):
                    stages[setting].setdefault(name, []).append(getattr(latency, name))
    finally:
        switch(previous)
        set_onednn_products(kernel_before)
    print(f"map of {size} scans; {len(pairs) - 1} distinct pairs, each once per setting")
    columns = ("forward p50", "forward p95", "total p50", "total p95")
    print(f"{column:>8}  " + "  ".join(f"{name:>11}" for name in columns))
    for setting, found in stages.items():
        forward, total = found["forward"], found["total"]
        values = (
            statistics.median(forward),
            np.percentile(forward, 95),
            statistics.median(total),
            np.percentile(total, 95),
        )
        print(f"{setting:>8}  " + "  ".join(f"{value:>11.1f}" for value in values))
    first, second = (stages[setting]["forward"] for setting in settings)
    ratios = [a / b for a, b in zip(first, second, strict=True)]
    print(f"{ratio_name} forward, median over the pairs: {statistics.median(ratios):.3f}x")


def steadiness(args: argparse.Namespace, size: int, make_localizer, warm_up, timed) -> None:
    """p50 / p95 idle and under ``args.load`` busy processes, per thread setting, in
    ``args.load_rounds`` interleaved rounds: each round passes over the pairs idle and
    loaded for every setting (the order of the two swapped every round and setting), so
    that a machine whose speed drifts weighs on both sides alike."""
    import torch

    from vinelpr.localize import summarize_latency
    from vinelpr.sparse.workers import set_product_workers

    settings = [c.strip() for c in args.thread_counts.split(",") if c.strip()]
    policy = os.environ.get("OMP_WAIT_POLICY", "(unset: the OpenMP default)")
    rounds = max(1, args.load_rounds)

    def configure(setting: str) -> int:
        threads, _, workers = setting.partition("+")
        torch.set_num_threads(int(threads))
        set_product_workers(int(workers or 1))
        return int(threads)

    localizers = {setting: make_localizer(size, configure(setting)) for setting in settings}
    samples = {setting: {"idle": [], "loaded": []} for setting in settings}
    round_ratios: dict[str, list[float]] = {setting: [] for setting in settings}
    with BusyLoad(args.load, args.load_seconds) as load:
        for setting, localizer in localizers.items():
            configure(setting)
            warm_up(localizer)
        for r in range(rounds):
            for j, setting in enumerate(settings):
                configure(setting)
                p95: dict[str, float] = {}
                states = ("idle", "loaded") if (r + j) % 2 == 0 else ("loaded", "idle")
                for state in states:
                    if state == "loaded":
                        load.on()
                    else:
                        load.off()
                    latencies = timed(localizers[setting], args.repeats)
                    samples[setting][state].extend(latencies)
                    p95[state] = summarize_latency(latencies)["total"]["p95"]
                load.off()
                round_ratios[setting].append(p95["loaded"] / p95["idle"])
    set_product_workers(1)
    print(
        f"map of {size} scans; {args.load} busy background process(es) on "
        f"{os.cpu_count()} cores, "
        + ("paused" if load.pausable else "stopped")
        + f" between the loaded passes; OMP_WAIT_POLICY={policy}; {rounds} round(s), each "
        f"{len(settings)} setting(s) x idle and loaded x {args.repeats} pass(es) over the "
        "pairs (idle first in every other round)"
    )
    print(
        f"{'threads':>7}  {'idle p50':>8}  {'idle p95':>8}  {'loaded p50':>10}  "
        f"{'loaded p95':>10}  {'loaded/idle p95':>15}  {'rounds':>11}  {'<=2x':>4}"
    )
    for setting in settings:
        idle = summarize_latency(samples[setting]["idle"])["total"]
        loaded = summarize_latency(samples[setting]["loaded"])["total"]
        ratio = loaded["p95"] / idle["p95"]
        spread = round_ratios[setting]
        print(
            f"{setting:>7}  {idle['median']:>8.1f}  {idle['p95']:>8.1f}  "
            f"{loaded['median']:>10.1f}  {loaded['p95']:>10.1f}  {ratio:>15.2f}  "
            f"{min(spread):>5.2f}-{max(spread):<5.2f}  {'yes' if ratio <= 2 else 'no':>4}"
        )
    print(
        "milliseconds per scan pair, end to end, over every round's passes "
        f"({len(samples[settings[0]]['idle'])} samples per column); rounds: the range of "
        "the per-round loaded / idle p95; 1+2: one torch thread, two product workers"
    )


if __name__ == "__main__":
    main()
