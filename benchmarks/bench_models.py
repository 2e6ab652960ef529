"""Descriptor latency, preprocessing latency, MACs and parameters of every model.

For each model (MinkUNeXt-VINE, MinkUNeXt, MinkLoc3Dv2, PointNetVLAD) and for Scan
Context, on fused, Livox and Velodyne scans: milliseconds to preprocess one scan
(range crop, normalisation, quantisation or sampling), milliseconds per descriptor at
batch 1 in eval mode (collate + forward; Scan Context: binning), multiply-accumulates
counted from that scan's kernel maps, and the parameter count. Latencies are the median
over scans of the best of ``--repeats`` runs, with ``--threads`` torch threads; the ratio
column compares each descriptor latency with MinkUNeXt-VINE's on the same scans, measured
in the same run.

    python benchmarks/bench_models.py [--scans 8] [--repeats 3] [--threads 2]
                                      [--data DATASET] [--preset tiny]

Scans come from ``--data`` (any layout ``vinelpr.datasets.load_dataset`` reads, with
Livox and Velodyne scans and a calibration for the fused ones), or else from a dataset
simulated on the fly with ``vinelpr.sim`` (``--preset``); when the simulator is not
available, from synthetic vineyard-like clouds (said in the output).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile

os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np

from vinelpr.utils import best_of_ms

MODEL_NAMES = ("minkunext_vine", "minkunext", "minkloc3dv2", "pointnetvlad")


# -- scans -------------------------------------------------------------------------------


def scans_from_dataset(root: str, count: int) -> dict[str, list[np.ndarray]]:
    """Up to ``count`` Livox, Velodyne and fused scans, evenly spread over the dataset."""
    from vinelpr.datasets import load_dataset, read_calibration_yaml
    from vinelpr.fusion import fuse_livox_velodyne, pair_by_timestamp
    from vinelpr.io import read_cloud

    manifest = load_dataset(root, warn=False)
    out: dict[str, list[np.ndarray]] = {}
    livox, velodyne = manifest.where(sensor="livox"), manifest.where(sensor="velodyne")
    if len(livox) and len(velodyne):
        extrinsics = read_calibration_yaml(root)
        t_lv = np.linalg.inv(extrinsics["livox"]) @ extrinsics["velodyne"]
        pairing = pair_by_timestamp(livox.timestamp, velodyne.timestamp)
        pick = np.linspace(0, len(pairing) - 1, min(count, len(pairing))).astype(int)
        fused, lx, vl = [], [], []
        for k in pick:
            a = read_cloud(livox.path[pairing.reference[k]])
            b = read_cloud(velodyne.path[pairing.partner[k]])
            fused.append(fuse_livox_velodyne(a, b, t_lv).points)
            lx.append(a)
            vl.append(b)
        out.update(fused=fused, livox=lx, velodyne=vl)
    for sensor in manifest.unique("sensor"):
        if str(sensor) in out:
            continue
        rows = manifest.where(sensor=str(sensor))
        pick = np.linspace(0, len(rows) - 1, min(count, len(rows))).astype(int)
        out[str(sensor)] = [read_cloud(rows.path[i]) for i in pick]
    return out


def synthetic_scans(count: int, seed: int = 0) -> dict[str, list[np.ndarray]]:
    """Vineyard-like clouds of realistic sizes: ground, row walls every 2.4 m."""
    rng = np.random.default_rng(seed)

    def scan(n: int, max_range: float, z_high: float) -> np.ndarray:
        radius = max_range * np.sqrt(rng.uniform(0.0004, 1.0, n))
        angle = rng.uniform(-math.pi, math.pi, n)
        x, y = radius * np.cos(angle), radius * np.sin(angle)
        on_row = rng.random(n) < 0.6
        y = np.where(on_row, np.round(y / 2.4) * 2.4 + rng.normal(0, 0.2, n), y)
        z = np.where(on_row, rng.uniform(-0.8, z_high, n), -0.8 + rng.normal(0, 0.03, n))
        return np.column_stack([x, y, z, rng.uniform(0, 255, n)]).astype(np.float32)

    livox = [scan(20_000, 40.0, 1.8) for _ in range(count)]
    velodyne = [scan(17_900, 100.0, 2.5) for _ in range(count)]
    from vinelpr.fusion import fuse_livox_velodyne

    fused = [
        fuse_livox_velodyne(a, b, np.eye(4)).points for a, b in zip(livox, velodyne, strict=True)
    ]
    return {"fused": fused, "livox": livox, "velodyne": velodyne}


def get_scans(args: argparse.Namespace) -> tuple[dict[str, list[np.ndarray]], str]:
    if args.data:
        return scans_from_dataset(args.data, args.scans), f"dataset {args.data}"
    try:
        from vinelpr.sim import simulate
    except ImportError as exc:  # simulator not installed in this tree
        return synthetic_scans(args.scans), f"synthetic vineyard-like clouds ({exc})"
    with tempfile.TemporaryDirectory() as tmp:
        simulate(preset=args.preset, seed=0, out=tmp, progress=False)
        return scans_from_dataset(tmp, args.scans), f"simulated '{args.preset}' preset"


# -- measurements --------------------------------------------------------------------------


def measure_model(name: str, clouds: list[np.ndarray], repeats: int) -> dict[str, float]:
    import torch

    from vinelpr.experiments.compute import measure_backbone
    from vinelpr.models import build_model

    torch.manual_seed(0)
    model = build_model(name).eval()
    costs = measure_backbone(model, model.input_config(), clouds, repeats)
    return {
        "size": costs["input_size"],
        "prep_ms": costs["preprocess_ms"],
        "desc_ms": costs["forward_ms"],
        "gmacs": costs["gmacs"],
        "params": float(model.num_parameters()),
    }


def measure_scancontext(clouds: list[np.ndarray], repeats: int) -> dict[str, float]:
    from vinelpr.experiments.compute import measure_scancontext as measure
    from vinelpr.models import ScanContext

    costs, base = measure(clouds, repeats)
    # query cost: ring-key KD-tree over a 1000-scan database, 10 candidates, both searches
    rng = np.random.default_rng(0)
    database = base[rng.integers(0, len(base), 1000)] * rng.uniform(0.8, 1.2, (1000, 1, 1))
    db = ScanContext().build_database(database.astype(np.float32))
    query = {
        mode: best_of_ms(lambda m=mode: db.query(base, k=1, search=m), repeats) / len(base)
        for mode in ("fast", "full")
    }
    return {
        "size": costs["input_size"],
        "prep_ms": costs["preprocess_ms"],
        "desc_ms": costs["forward_ms"],
        "gmacs": math.nan,
        "params": 0.0,
        "query_fast_ms": query["fast"],
        "query_full_ms": query["full"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=8, help="scans per sensor type")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--data", default=None, help="dataset folder (else simulated)")
    parser.add_argument("--preset", default="tiny", help="simulator preset without --data")
    parser.add_argument("--models", nargs="*", default=[*MODEL_NAMES, "scancontext"])
    parser.add_argument("--kinds", nargs="*", default=None, help="scan kinds, e.g. fused livox")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    scans, origin = get_scans(args)
    if args.kinds:
        scans = {kind: scans[kind] for kind in args.kinds if kind in scans}
    print(
        f"scans: {origin}; torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"{args.repeats} repeats (best), median over scans; batch 1, eval mode"
    )
    for kind, clouds in scans.items():
        print(
            f"  {kind}: {len(clouds)} scans, {statistics.mean(len(c) for c in clouds):.0f} "
            "points on average"
        )
    header = (
        f"{'scans':<9}{'model':<16}{'input':>9}{'prep ms':>9}{'desc ms':>9}"
        f"{'x vine':>8}{'GMACs':>8}{'params':>12}"
    )
    print(header)
    print("-" * len(header))
    notes = []
    for kind, clouds in scans.items():
        baseline = None
        for name in args.models:
            if name == "scancontext":
                row = measure_scancontext(clouds, args.repeats)
                notes.append(
                    f"Scan Context query on {kind} (1000-scan database, 10 candidates): "
                    f"fast {row['query_fast_ms']:.2f} ms, full {row['query_full_ms']:.2f} ms"
                )
            else:
                row = measure_model(name, clouds, args.repeats)
            if name == "minkunext_vine":
                baseline = row["desc_ms"]
            ratio = f"{row['desc_ms'] / baseline:>8.2f}" if baseline else f"{'-':>8}"
            gmacs = "-" if math.isnan(row["gmacs"]) else f"{row['gmacs']:.2f}"
            print(
                f"{kind:<9}{name:<16}{row['size']:>9.0f}{row['prep_ms']:>9.2f}"
                f"{row['desc_ms']:>9.2f}{ratio}{gmacs:>8}{int(row['params']):>12,}"
            )
            sys.stdout.flush()
    print(
        "input: voxels (sparse models), points (PointNetVLAD: sampled; Scan Context: "
        "after 0.5 m downsampling)"
    )
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
