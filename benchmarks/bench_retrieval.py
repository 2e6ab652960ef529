"""Descriptor search and re-ranking cost, against a numpy brute force measured in the same run.

Run: ``python benchmarks/bench_retrieval.py [--sizes 1e3,1e4,1e5,1e6] [--skip-1e6]
[--hnsw-max-size 1e6] [--queries 500] [--threads 2] [--device cuda]``. The default run takes
a few minutes on 2 cores; building HNSW over 1e6 descriptors takes another 5-15 minutes
there, so HNSW stops at 1e5 unless ``--hnsw-max-size 1e6`` is given.

For every database size (192-d float32 descriptors with a low-dimensional structure,
queries = perturbed database rows) it times faiss exact (IndexFlatL2), faiss HNSW, the
numpy brute force and the torch brute force: build time, ms per query for a batch of
queries and for one query at a time, HNSW Recall@1 / @25 against exact, and the speed-up
over numpy. Then it times the re-ranking head scoring the top 25 of one query (and of a
batch) for the four input combinations. Targets (at 1e5, 2 threads): exact search
<= 5 ms per query, re-ranking <= 1 ms per query.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from vinelpr.retrieval import IndexConfig, build_index, faiss_available

EXACT_TARGET_MS = 5.0
RERANK_TARGET_MS = 1.0


def descriptors(num: int, dim: int, seed: int) -> np.ndarray:
    """Unit descriptors on a noisy 16-d linear manifold (like learned ones, not isotropic)."""
    rng = np.random.default_rng(seed)
    basis = np.random.default_rng(0).normal(size=(16, dim)).astype(np.float32)
    out = rng.normal(size=(num, 16)).astype(np.float32) @ basis
    out += rng.normal(scale=0.5, size=out.shape).astype(np.float32)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


def perturbed(rows: np.ndarray, seed: int) -> np.ndarray:
    noisy = rows + np.random.default_rng(seed).normal(scale=0.05, size=rows.shape)
    return (noisy / np.linalg.norm(noisy, axis=1, keepdims=True)).astype(np.float32)


def timed(func: Callable[[], object]) -> tuple[float, object]:
    start = time.perf_counter()
    out = func()
    return time.perf_counter() - start, out


def one_at_a_time_ms(call: Callable[[int], object], count: int) -> tuple[float, float]:
    """Median and best milliseconds of ``call(i)`` for i < count (the best shows what the
    code can do; the median what a busy machine gives)."""
    times = []
    for i in range(count):
        start = time.perf_counter()
        call(i)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times)), 1e3 * float(np.min(times))


def overlap(found: np.ndarray, truth: np.ndarray, n: int) -> float:
    hits = [len(set(a[:n]) & set(b[:n])) / n for a, b in zip(found, truth, strict=True)]
    return 100.0 * float(np.mean(hits))


def bench_size(num: int, args: argparse.Namespace) -> list[dict]:
    db = descriptors(num, args.dim, seed=1)
    pick = np.random.default_rng(2).integers(0, num, args.queries)
    queries = perturbed(db[pick], seed=3)
    methods: list[tuple[str, IndexConfig]] = [("numpy brute force", IndexConfig(kind="numpy"))]
    methods.append(("torch brute force", IndexConfig(kind="torch", device=args.device)))
    if faiss_available():
        methods.insert(0, ("faiss exact", IndexConfig(kind="exact", threads=args.threads)))
        if num <= args.hnsw_max_size:
            hnsw = IndexConfig(
                kind="hnsw", hnsw_m=args.hnsw_m, hnsw_ef_search=args.ef_search, threads=args.threads
            )
            methods.append((f"faiss HNSW M={args.hnsw_m} ef={args.ef_search}", hnsw))
    rows = []
    truth = None
    for name, config in methods:
        build_s, index = timed(lambda config=config: build_index(db, config))
        index.search(queries[:2], args.k)  # warm-up
        batch_s, found = timed(lambda index=index: index.search(queries, args.k))
        single, best = one_at_a_time_ms(
            lambda i, index=index: index.search(queries[i : i + 1], args.k), args.single
        )
        if truth is None:
            truth = found.ids
        rows.append(
            {
                "size": num,
                "method": name,
                "build_s": build_s,
                "batch_ms": 1e3 * batch_s / len(queries),
                "single_ms": single,
                "best_ms": best,
                "r1": overlap(found.ids, truth, 1),
                "r25": overlap(found.ids, truth, args.k),
            }
        )
        del index
    base = next(r for r in rows if r["method"] == "numpy brute force")
    for row in rows:
        row["speedup"] = base["batch_ms"] / row["batch_ms"]
    return rows


def bench_rerank(args: argparse.Namespace) -> list[dict]:
    import torch

    from vinelpr.rerank import RerankHead

    rng = np.random.default_rng(4)
    q = rng.normal(size=(args.queries, args.dim)).astype(np.float32)
    cand = rng.normal(size=(args.queries, args.k, args.dim)).astype(np.float32)
    rows = []
    combos = [("q", "d"), ("q", "d", "q*d"), ("q", "d", "q-d"), ("q", "d", "q-d", "q*d")]
    for inputs in combos:
        torch.manual_seed(0)
        head = RerankHead(descriptor_dim=args.dim, inputs=inputs).eval()
        head.score_candidates(q[:1], cand[:1])
        single, best = one_at_a_time_ms(
            lambda i, head=head: head.score_candidates(q[i : i + 1], cand[i : i + 1]), args.single
        )
        batch_s, _ = timed(lambda head=head: head.score_candidates(q, cand))
        rows.append(
            {
                "inputs": ", ".join(inputs),
                "single_ms": single,
                "best_ms": best,
                "batch_ms": 1e3 * batch_s / len(q),
                "macs": head.complexity().macs,
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1e3,1e4,1e5,1e6", help="database sizes")
    parser.add_argument("--skip-1e6", action="store_true", help="leave out sizes >= 1e6")
    parser.add_argument("--queries", type=int, default=500, help="queries per batch")
    parser.add_argument("--single", type=int, default=50, help="one-at-a-time queries timed")
    parser.add_argument("--dim", type=int, default=192)
    parser.add_argument("--k", type=int, default=25)
    parser.add_argument("--threads", type=int, default=2, help="torch / faiss threads")
    parser.add_argument("--hnsw-m", type=int, default=32)
    parser.add_argument("--ef-search", type=int, default=128)
    parser.add_argument("--hnsw-max-size", type=float, default=1e5, help="skip HNSW above")
    parser.add_argument("--device", default="cpu", help="torch brute-force device (cuda)")
    parser.add_argument("--no-rerank", action="store_true")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    sizes = [int(float(s)) for s in args.sizes.split(",") if s.strip()]
    if args.skip_1e6:
        sizes = [s for s in sizes if s < 1_000_000]
    print(f"{args.dim}-d float32, {args.queries} queries, top {args.k}, {args.threads} threads")
    if not faiss_available():
        print("faiss is not installed: only the brute-force backends are timed")
    header = "size      method                        build s  batch ms/q  1-query ms (best)"
    print(header + "  R@1 vs exact  R@25 vs exact  x numpy")
    exact_1e5 = None
    for num in sizes:
        for row in bench_size(num, args):
            print(
                f"{row['size']:<9d} {row['method']:<29s} {row['build_s']:7.2f}  "
                f"{row['batch_ms']:10.4f}  {row['single_ms']:10.3f} ({row['best_ms']:6.3f})  "
                f"{row['r1']:11.1f}%  "
                f"{row['r25']:12.1f}%  {row['speedup']:7.2f}"
            )
            if num == 100_000 and row["method"] == "faiss exact":
                exact_1e5 = row
    if exact_1e5 is not None:
        verdict = "meets" if exact_1e5["batch_ms"] <= EXACT_TARGET_MS else "misses"
        print(
            f"exact search at 1e5: {exact_1e5['batch_ms']:.3f} ms/query batched ({verdict} the "
            f"{EXACT_TARGET_MS:g} ms target), one at a time median {exact_1e5['single_ms']:.3f} "
            f"ms, best {exact_1e5['best_ms']:.3f} ms"
        )
    if not args.no_rerank:
        print(f"\nre-ranking top {args.k} per query ({args.threads} threads)")
        print("inputs          MACs/pair  1-query ms (best)  batch ms/q  target")
        for row in bench_rerank(args):
            verdict = "ok" if row["single_ms"] <= RERANK_TARGET_MS else "over"
            print(
                f"{row['inputs']:<15s} {row['macs']:9d}  {row['single_ms']:10.3f} "
                f"({row['best_ms']:6.3f})  {row['batch_ms']:10.4f}  {verdict} "
                f"(median <= {RERANK_TARGET_MS:g} ms)"
            )


if __name__ == "__main__":
    main()
