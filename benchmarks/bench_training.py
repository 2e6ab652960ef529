"""Training throughput (clouds per second) and peak memory of MinkUNeXt-VINE on fused
demo scans, with multistage backpropagation on and off.

Each setting runs in its own fresh process (so peak memory is its own) on the same
clouds: ``--steps`` optimisation steps of ``--batch`` clouds (pairs of GPS positives,
the training augmentation applied), after one warm-up step. Multistage forwards chunks
of ``--chunk`` clouds twice (no gradient, then with gradient); the single pass forwards
the whole batch once. The script prints both and their ratios; multistage trades some
speed for memory that grows with the chunk instead of the batch.

    python benchmarks/bench_training.py [--data DATASET] [--batch 16] [--chunk 4]
        [--steps 3] [--threads 2] [--width 1.0]

Without ``--data`` a small demo-preset dataset (campaign 05, a few scans per run) is
simulated and fused into a temporary folder. ``--width`` scales every channel count
(1.0 = the paper's 27.9 M-parameter model; 0.25 for a quick try). Peak memory is what
the training steps add to the process once the model, the clouds and Adam's state are
in place: the growth of the maximum resident set (CPU) or of
``torch.cuda.max_memory_allocated`` (GPU).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import tempfile
import time
from pathlib import Path

from bench_common import add_malloc_option, apply_malloc_option


def _model_options(width: float) -> dict:
    def scale(c: int) -> int:
        return max(4, round(c * width))

    return {
        "stem_channels": scale(32),
        "encoder_channels": [scale(c) for c in (32, 64, 128, 256)],
        "decoder_channels": scale(192),
        "descriptor_dim": scale(192),
    }


def make_dataset(root: Path) -> Path:
    """Simulate a few demo-preset scans of campaign 05 and add the fused sensor."""
    from vinelpr.fusion.dataset import fuse_dataset
    from vinelpr.sim import get_preset, simulate

    config = get_preset("demo", seed=0)
    trajectory = config.trajectory.model_copy(update={"max_scans_per_run": 24})
    config = config.model_copy(update={"trajectory": trajectory})
    simulate(config, out=root, campaigns=["05"], progress=False)
    fuse_dataset(root, progress=False)
    return root


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(args: dict) -> dict:
    """One setting, in this (fresh) process."""
    import numpy as np
    import torch

    from vinelpr.datasets import load_dataset, training_pairs
    from vinelpr.models import batch_to, build_model, collate_inputs
    from vinelpr.training import AugmentConfig, Augmenter, PairMasks, compute_gradients
    from vinelpr.training.config import LossConfig
    from vinelpr.training.data import CloudStore, input_from_normalized
    from vinelpr.training.runner import build_training_loss

    kept = apply_malloc_option(args["default_malloc"])
    torch.set_num_threads(args["threads"])
    torch.manual_seed(0)
    device = torch.device(args["device"])
    manifest = load_dataset(args["data"], warn=False).where(sensor="fused")
    manifest = manifest.select(np.arange(min(len(manifest), args["scans"])))
    pairs = training_pairs(manifest)
    model = build_model("minkunext_vine", **_model_options(args["width"])).to(device).train()
    loss_fn = build_training_loss(
        LossConfig(matryoshka={"dims": [model.descriptor_dim // 3 * k for k in (1, 2, 3)]}),
        model.descriptor_dim,
    )
    store = CloudStore(manifest.path.tolist(), model.input_config())
    clouds = [store.normalized(i) for i in range(len(store))]
    masks = PairMasks(pairs)
    augmenter = Augmenter(AugmentConfig(), seed=0)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, weight_decay=1e-4)
    rng = np.random.default_rng(0)
    batch_size = args["batch"]

    def step(number: int) -> None:
        index = rng.choice(len(clouds), size=batch_size, replace=False)
        augmented = augmenter.batch([clouds[i] for i in index], 0, number, range(batch_size))
        items = [input_from_normalized(c, store.config) for c in augmented]
        if args["multistage"]:
            parts = [items[i : i + args["chunk"]] for i in range(0, batch_size, args["chunk"])]
        else:
            parts = [items]
        chunks = [batch_to(collate_inputs(p), device) for p in parts]
        positives, negatives = masks(index)
        optimizer.zero_grad(set_to_none=True)
        compute_gradients(
            model,
            chunks,
            loss_fn,
            positives.to(device),
            negatives.to(device),
            multistage=args["multistage"],
        )
        optimizer.step()

    for p in model.parameters():  # create Adam's state first: it is not training memory
        p.grad = torch.zeros_like(p)
    optimizer.step()
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device) / 2**20
    else:
        base = _peak_rss_mb()
    step(0)  # warm-up
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    start = time.perf_counter()
    for number in range(1, args["steps"] + 1):
        step(number)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    if device.type == "cuda":
        torch.cuda.synchronize()
        peak = torch.cuda.max_memory_allocated(device) / 2**20 - base
    else:
        peak = _peak_rss_mb() - base
    elapsed = time.perf_counter() - start
    voxels = float(np.mean([len(input_from_normalized(c, store.config).coords) for c in clouds]))
    return {
        "clouds_per_s": args["steps"] * batch_size / elapsed,
        "peak_mb": peak,
        "page_faults_per_step": faults / args["steps"],
        "malloc_keeps_freed_memory": kept,
        "parameters": model.num_parameters(),
        "voxels_per_cloud": voxels,
        "scans": len(clouds),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--chunk", type=int, default=4)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--width", type=float, default=1.0)
    parser.add_argument("--scans", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    add_malloc_option(parser)
    options = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        data = options.data
        if data is None:
            print("simulating and fusing demo scans ...", file=sys.stderr)
            data = make_dataset(Path(tmp) / "demo")
        context = mp.get_context("spawn")
        results = {}
        for multistage in (False, True):
            args = {**vars(options), "data": str(data), "multistage": multistage}
            with context.Pool(1) as pool:
                results[multistage] = pool.apply(measure, (args,))
    single, staged = results[False], results[True]
    print(
        f"MinkUNeXt-VINE, {single['parameters']:,} parameters, width {options.width}; "
        f"{single['scans']} fused demo scans, {single['voxels_per_cloud']:.0f} voxels per cloud; "
        f"batch {options.batch}, {options.threads} threads, {options.device}; "
        + (
            "malloc keeps freed memory (as the vinelpr command)"
            if single["malloc_keeps_freed_memory"]
            else "malloc's defaults"
        )
    )
    print(f"{'setting':<28} {'clouds/s':>9} {'peak MB':>9} {'page faults/step':>17}")
    for label, result in (
        ("single pass", single),
        (f"multistage (chunk {options.chunk})", staged),
    ):
        print(
            f"{label:<28} {result['clouds_per_s']:9.2f} {result['peak_mb']:9.0f} "
            f"{result['page_faults_per_step']:17.0f}"
        )
    print(
        f"multistage / single pass: speed x{staged['clouds_per_s'] / single['clouds_per_s']:.2f}, "
        f"peak memory x{staged['peak_mb'] / max(single['peak_mb'], 1e-9):.2f}"
    )
    print(json.dumps({"single": single, "multistage": staged}))


if __name__ == "__main__":
    main()
