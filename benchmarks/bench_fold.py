"""Descriptor latency of the eval model against the same model with BatchNorm folded
into its convolutions (what ``Localizer`` runs), interleaved in the same rounds.

    python benchmarks/bench_fold.py [--scans 8] [--rounds 5] [--threads 1]
                                    [--models minkunext_vine minkloc3dv2]

Scans as in ``bench_models.py`` (a simulated ``tiny`` dataset's fused scans unless
``--data``). Each round times every scan once with each model (batch 1, inference
mode); the table gives the median per-scan latency of each, their ratio and the largest
descriptor difference.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "2")

import torch

from bench_models import get_scans
from vinelpr.models import build_model, collate_inputs
from vinelpr.models.fold import fold_batchnorm
from vinelpr.preprocess.backbone import preprocess_cloud


def _forward_ms(model: torch.nn.Module, batch: dict) -> tuple[float, torch.Tensor]:
    start = time.perf_counter()
    with torch.inference_mode():
        out = model(batch)["global"]
    return (time.perf_counter() - start) * 1e3, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--data", default=None)
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--kinds", nargs="*", default=["fused"])
    parser.add_argument("--models", nargs="*", default=["minkunext_vine", "minkloc3dv2"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scans, source = get_scans(args)
    clouds = [c for kind in args.kinds for c in scans.get(kind, [])][: args.scans]
    print(f"{len(clouds)} scans ({source}); {args.threads} torch thread(s); batch 1")
    print("model             eval ms   folded ms   folded/eval   BN folded   max |diff|")
    for name in args.models:
        model = build_model(name).eval()
        folded, count = fold_batchnorm(model)
        batches = [collate_inputs([preprocess_cloud(c, model.input_config())]) for c in clouds]
        for batch in batches[:2]:  # warm-up
            _forward_ms(model, batch), _forward_ms(folded, batch)
        plain: list[float] = []
        fast: list[float] = []
        diff = 0.0
        for _ in range(args.rounds):
            for batch in batches:
                a_ms, a = _forward_ms(model, batch)
                b_ms, b = _forward_ms(folded, batch)
                plain.append(a_ms)
                fast.append(b_ms)
                diff = max(diff, float((a - b).abs().max()))
        p, f = statistics.median(plain), statistics.median(fast)
        print(f"{name:<16} {p:8.2f}   {f:9.2f}   {f / p:11.3f}   {count:9d}   {diff:10.2e}")


if __name__ == "__main__":
    main()
