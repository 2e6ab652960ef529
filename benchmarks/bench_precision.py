"""Products in reduced precision (bfloat16 or int8) against float32: speed and recall,
measured in one run.

Part 1 (speed, no data needed): the full-size fused MinkUNeXt-VINE (untrained weights,
BatchNorm folded as in ``vinelpr localize``) on simulated fused 'tiny' scans, one scan
per forward, float32 and ``--precision`` products timed back to back (alternating order)
on new scans in each round (as on a robot: the products' kernels are set up per shape);
printed: the medians and the median of the per-round ratios with their spread. With
``--per-layer``, every convolution timed by forward hooks instead, all of them in
``--precision`` against float32, alternated scan by scan, with what the precision's
default choice of layers takes.

Part 2 (recall, with ``--run``): a trained run (a folder of named models such as the
demo's ``runs/demo``, with ``--sensor``), every scan of its evaluation described in both
precisions (BatchNorm folded), and the protocol evaluated on each: R@1 / R@1% per
(database, query) pair, with the re-ranking head of ``--head`` when given, with every
descriptor in the reduced precision and with the queries alone in it (a map built in
float32, localised against in reduced precision); the descriptors' relative difference
and how often the top-1 candidate is the same as float32's.

    python benchmarks/bench_precision.py [--precision int8] [--rounds 9]
        [--threads 1 --product-workers 2]
    python benchmarks/bench_precision.py --data runs/demo/data --warmup 300 --scans 16
    python benchmarks/bench_precision.py --precision int8 --per-layer --scans 8
    python benchmarks/bench_precision.py --precision int8 --batch 4 --scans 8
    python benchmarks/bench_precision.py --run runs/demo --sensor fused [--precision int8] \
        [--head runs/demo/models/fused/rerank_q_d_sc.pt]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np

from bench_localize import dataset_pairs, simulated_pairs


def speed(args: argparse.Namespace) -> None:
    """Full-size model, one scan per forward, both precisions back to back per round."""
    import torch

    from vinelpr.config import FusionConfig
    from vinelpr.fusion import fuse_pair
    from vinelpr.models import ModelDescriber, build_model
    from vinelpr.models.fold import fold_batchnorm
    from vinelpr.models.precision import layer_choice, native_bfloat16, set_product_precision
    from vinelpr.sparse.conv import _ConvBase
    from vinelpr.sparse.products import cpu_capability

    torch.manual_seed(0)
    # every round sees new scans: the products' kernels are set up per shape, and a robot
    # never sees the same scan twice
    wanted = args.scans * args.rounds + args.warmup
    if args.data:
        pairs, extrinsic = dataset_pairs(args.data, wanted)
    else:
        pairs, extrinsic = simulated_pairs("tiny", wanted)
    fusion = FusionConfig()
    clouds = [fuse_pair(livox, velodyne, extrinsic, fusion).points for livox, velodyne in pairs]
    model, _ = fold_batchnorm(build_model("minkunext_vine").eval())
    describer = ModelDescriber(model, batch_size=args.batch)
    reduced = args.precision
    times: dict[str, list[float]] = {"float32": [], reduced: []}
    order = ["float32", reduced]
    warmup = clouds[: max(1, min(args.warmup, len(clouds) // 2))]
    timed = clouds[len(warmup) :]
    rounds = [timed[i :: args.rounds] for i in range(args.rounds)]
    source = args.data or "simulated 'tiny'"
    print(
        f"full-size fused MinkUNeXt-VINE, BatchNorm folded; {len(warmup)} warm-up scans, then "
        + (
            f"{len(timed)} new {source} fused scans"
            if args.per_layer
            else f"{len(rounds[0])} new {source} fused scans per round"
        )
        + (", one per forward; " if args.batch == 1 else f", {args.batch} per forward; ")
        + f"{torch.get_num_threads()} torch thread(s), {args.product_workers} product "
        f"worker(s); CPU capability {cpu_capability() or 'unknown'}; native bfloat16 "
        f"products: {'yes' if native_bfloat16() else 'no'}"
    )
    for precision in order:  # warm-up on scans of their own (and the reduced weight copies)
        chosen = set_product_precision(model, precision, args.min_weights, args.min_matrix)
        describer.describe_clouds(warmup)
    if args.per_layer:
        per_layer(model, describer, reduced, timed)
        return
    convs = sum(isinstance(m, _ConvBase) for m in model.modules())
    choice = layer_choice(reduced, args.min_weights, args.min_matrix)
    print(f"  {chosen} of {convs} convolutions in {reduced} ({choice})")
    for r, scans in enumerate(rounds):
        for precision in order if r % 2 == 0 else order[::-1]:
            set_product_precision(model, precision, args.min_weights, args.min_matrix)
            t0 = time.perf_counter()
            describer.describe_clouds(scans)
            times[precision].append(1e3 * (time.perf_counter() - t0) / len(scans))
    ratios = [a / b for a, b in zip(times["float32"], times[reduced], strict=True)]
    print(
        f"  forward per scan: float32 {statistics.median(times['float32']):.1f} ms, "
        f"{reduced} {statistics.median(times[reduced]):.1f} ms; float32 / {reduced} "
        f"{statistics.median(ratios):.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f}x, "
        f"{args.rounds} rounds)"
    )


def per_layer(model, describer, reduced: str, scans: list) -> None:
    """Every convolution timed by forward hooks, in float32 and with all of them in
    ``reduced``, alternating scan by scan; the ratio is the median over the scans."""
    from vinelpr.models.precision import layer_choice, set_product_precision
    from vinelpr.sparse.conv import _ConvBase

    convs = [(name, m) for name, m in model.named_modules() if isinstance(m, _ConvBase)]
    spent = {p: {name: [] for name, _ in convs} for p in ("float32", reduced)}
    started: dict[str, float] = {}
    current = ["float32"]

    def start(name: str):
        return lambda *_: started.__setitem__(name, time.perf_counter())

    def stop(name: str):
        return lambda *_: spent[current[0]][name].append(time.perf_counter() - started[name])

    handles = [
        h
        for name, m in convs
        for h in (m.register_forward_pre_hook(start(name)), m.register_forward_hook(stop(name)))
    ]
    order = ["float32", reduced]
    try:
        for i, scan in enumerate(scans):
            for precision in order if i % 2 == 0 else order[::-1]:
                set_product_precision(model, precision, min_weights=0)
                current[0] = precision
                describer.describe_clouds([scan])
    finally:
        for handle in handles:
            handle.remove()
    default = layer_choice(reduced)
    print(
        f"  per layer, every convolution in {reduced} against float32, alternated scan by "
        f"scan over {len(scans)} scans (medians in ms; ratio: the median over the scans of "
        f"float32 / {reduced} time, with its quartiles); default: what `--precision "
        f"{reduced}` takes ({default})"
    )
    print(
        f"  {'layer':30s} {'weight':>16s} {'float32':>8s} {reduced:>8s}  ratio  "
        "quartiles    default"
    )
    total = {p: 0.0 for p in order}
    for name, conv in convs:
        a, b = spent["float32"][name], spent[reduced][name]
        ratios = sorted(x / y for x, y in zip(a, b, strict=True))
        q1, q2, q3 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
        ms = {p: 1e3 * statistics.median(spent[p][name]) for p in order}
        for p in order:
            total[p] += ms[p]
        takes = reduced if default.takes(conv.weight) else "float32"
        print(
            f"  {name:30s} {tuple(conv.weight.shape)!s:>16s} {ms['float32']:8.2f} "
            f"{ms[reduced]:8.2f} {q2:5.2f}x {q1:.2f}-{q3:.2f}x  {takes}"
        )
    print(
        f"  sum of the layers' medians: float32 {total['float32']:.1f} ms, "
        f"{reduced} {total[reduced]:.1f} ms"
    )


def recall(args: argparse.Namespace) -> None:
    """Evaluate a trained run's protocol with descriptors of both precisions."""
    from vinelpr.experiments.evaluate import protocol_pairs
    from vinelpr.models import ModelDescriber, describe_manifest
    from vinelpr.models.fold import fold_batchnorm
    from vinelpr.models.precision import set_product_precision
    from vinelpr.rerank import load_head
    from vinelpr.retrieval import DescriptorPair, evaluate_pairs
    from vinelpr.retrieval import protocol_pairs as protocol_descriptor_pairs
    from vinelpr.training.runs import (
        load_run,
        load_scans,
        resolve_run_folder,
        scan_context_cached_for,
    )

    loaded = load_run(resolve_run_folder(args.run, args.sensor))
    manifest = load_scans(loaded.config, None, args.sensor)
    pairs = protocol_pairs(loaded.config, manifest, "auto")
    model, _ = fold_batchnorm(loaded.describer.model)
    describer = ModelDescriber(
        model, loaded.describer.input_config, batch_size=1, descriptor=loaded.describer.descriptor
    )
    head = load_head(args.head) if args.head else None
    geometry = None
    if head is not None and head.uses_geometry:
        geometry = scan_context_cached_for(loaded, manifest)
    print(f"run {loaded.run_dir.name}: {len(manifest)} scans, head {args.head or 'none'}")
    reduced = args.precision
    described = {}
    for precision in ("float32", reduced):
        chosen = set_product_precision(model, precision, args.min_weights, args.min_matrix)
        if precision == reduced:
            print(f"  {chosen} convolutions in {reduced}")
        t0 = time.perf_counter()
        described[precision] = describe_manifest(describer, manifest)
        print(f"  described in {precision}: {time.perf_counter() - t0:.1f} s")
    a, b = described["float32"], described[reduced]
    rel = np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(a, axis=1), 1e-12)
    print(f"  descriptors: relative difference median {np.median(rel):.2e}, max {rel.max():.2e}")
    sets = {
        precision: protocol_descriptor_pairs(manifest, desc, pairs, geometry)
        for precision, desc in described.items()
    }
    # a map built in float32, its queries described in the reduced precision
    sets["queries"] = [
        DescriptorPair(full.name, full.database, part.queries, min_age_ns=full.min_age_ns)
        for full, part in zip(sets["float32"], sets[reduced], strict=True)
    ]
    results = {name: evaluate_pairs(found, rerank_head=head) for name, found in sets.items()}
    print(
        f"  {'database -> queries':<44} {'float32 R@1 / R@1%':>19} {reduced:>16}  same top-1"
        f" {'queries only':>16}  same top-1"
    )
    for rows in zip(
        *(results[name].pairs for name in ("float32", reduced, "queries")), strict=True
    ):
        full, *others = (row.reranked or row.baseline for row in rows)
        first = full.result
        cells = [f"  {rows[0].name:<44} {first.recall_at_1:>10.2f} / {first.recall_at_1pct:<6.2f}"]
        for other in others:
            same = 100.0 * float(np.mean(full.ids[:, 0] == other.ids[:, 0]))
            found = other.result
            cells.append(f"{found.recall_at_1:>8.2f} / {found.recall_at_1pct:<6.2f} {same:>9.1f}%")
        print(" ".join(cells))
    means = {name: result.mean() for name, result in results.items()}
    print(
        f"  {'mean':<44} {means['float32'].recall_at_1:>10.2f} / "
        f"{means['float32'].recall_at_1pct:<6.2f} {means[reduced].recall_at_1:>8.2f} / "
        f"{means[reduced].recall_at_1pct:<6.2f} {'':>10} {means['queries'].recall_at_1:>8.2f} / "
        f"{means['queries'].recall_at_1pct:<6.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--scans", type=int, default=4, help="new scans per round")
    parser.add_argument("--warmup", type=int, default=8, help="scans described first")
    parser.add_argument(
        "--data", default=None, help="a dataset with Livox and Velodyne scans (default: simulate)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--product-workers", type=int, default=2)
    parser.add_argument("--run", default=None, help="a trained run (part 2)")
    parser.add_argument("--sensor", default=None, help="the named model of --run")
    parser.add_argument("--head", default=None, help="a re-ranking head for part 2")
    parser.add_argument("--no-speed", action="store_true", help="skip part 1")
    parser.add_argument(
        "--precision",
        choices=("bfloat16", "int8"),
        default="bfloat16",
        help="the reduced precision compared with float32",
    )
    parser.add_argument(
        "--min-weights",
        type=int,
        default=None,
        help="convolutions with at least this many weights take the reduced precision "
        "(default, with --min-matrix unset: the precision's own, as in vinelpr localize; "
        "0: every convolution)",
    )
    parser.add_argument(
        "--min-matrix",
        type=int,
        default=None,
        help="... and at least this many weights per kernel offset (C_in x C_out)",
    )
    parser.add_argument(
        "--batch",
        type=int,
        default=1,
        help="scans per forward in part 1 (vinelpr localize queues 4; --scans a multiple)",
    )
    parser.add_argument(
        "--per-layer",
        action="store_true",
        help="part 1 per convolution instead: every one in --precision against float32, "
        "timed by forward hooks, alternated scan by scan",
    )
    args = parser.parse_args()
    if args.batch < 1 or (args.per_layer and args.batch > 1):
        parser.error("--batch must be at least 1, and 1 with --per-layer")

    from vinelpr.localize.localizer import set_inference_threads

    set_inference_threads(args.threads, args.product_workers)
    if not args.no_speed:
        speed(args)
    if args.run:
        recall(args)


if __name__ == "__main__":
    main()
