"""Milliseconds per Livox + Velodyne scan pair: vinelpr's fusion vs a straightforward one.

The baseline implements the same steps with ``np.unique(..., axis=0)`` voxel grids,
the way a first implementation would. Both run in this process on the same scan
pairs, on one thread, and the script prints the ratio. Scan sizes follow the real
sensors: a VLP-16 revolution (about 28,800 firings, 62 % returns outdoors) and a
Livox Mid-360 frame (about 20,000 points).

    python benchmarks/bench_fusion.py [--pairs 20] [--repeats 5] [--data DATASET]

With ``--data`` the pairs come from a dataset on disk (e.g. ``vinelpr simulate``
output) instead of synthetic vineyard-like clouds.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from vinelpr.fusion import fuse_livox_velodyne


def synthetic_pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A vineyard-like scan pair: ground, row walls at 2.4 m spacing, noise."""

    def scan(n: int, max_range: float, z_low: float, z_high: float) -> np.ndarray:
        radius = max_range * np.sqrt(rng.uniform(0.0004, 1.0, n))
        angle = rng.uniform(-math.pi, math.pi, n)
        x, y = radius * np.cos(angle), radius * np.sin(angle)
        on_row = rng.random(n) < 0.6
        y = np.where(on_row, np.round(y / 2.4) * 2.4 + rng.normal(0, 0.2, n), y)
        z = np.where(on_row, rng.uniform(z_low, z_high, n), -0.8 + rng.normal(0, 0.03, n))
        return np.column_stack([x, y, z, rng.uniform(0, 255, n)]).astype(np.float32)

    livox = scan(20_000, 40.0, -0.8, 1.8)
    velodyne = scan(17_900, 100.0, -0.8, 2.5)
    extrinsic = np.eye(4)
    extrinsic[:3, 3] = [0.12, 0.0, 0.25]
    return livox, velodyne, extrinsic


def straightforward_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    keys = np.floor(points[:, :3] / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((counts.shape[0], 3))
    np.add.at(sums, inverse.ravel(), points[:, :3])
    return sums / counts[:, None]


def straightforward_fusion(
    livox: np.ndarray, velodyne: np.ndarray, extrinsic: np.ndarray, split: float = 10.0
) -> np.ndarray:
    def clean(points: np.ndarray) -> np.ndarray:
        points = points[np.isfinite(points).all(axis=1)]
        r = np.linalg.norm(points[:, :3], axis=1)
        return points[(r >= 0.5) & (np.hypot(points[:, 0], points[:, 1]) <= 60.0)]

    a = straightforward_downsample(clean(livox), 0.1)
    b = straightforward_downsample(clean(velodyne), 0.1)
    b = b @ extrinsic[:3, :3].T + extrinsic[:3, 3]
    union = np.vstack(
        [a[np.hypot(a[:, 0], a[:, 1]) < split], b[np.hypot(b[:, 0], b[:, 1]) >= split]]
    )
    return straightforward_downsample(union, 0.1)


def load_pairs(root: str, count: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    from vinelpr.datasets import load_dataset, read_calibration_yaml
    from vinelpr.fusion import pair_by_timestamp
    from vinelpr.fusion.dataset import relative_extrinsic
    from vinelpr.io import read_cloud

    manifest = load_dataset(root, warn=False)
    extrinsic = relative_extrinsic(read_calibration_yaml(root))
    livox, velodyne = manifest.where(sensor="livox"), manifest.where(sensor="velodyne")
    pairing = pair_by_timestamp(livox.timestamp, velodyne.timestamp)
    pairs = []
    for i, j in list(zip(pairing.reference, pairing.partner, strict=True))[:count]:
        pairs.append(
            (
                read_cloud(livox.path[i]),
                read_cloud(velodyne.path[j]),
                extrinsic,
            )
        )
    return pairs


def time_per_pair(function, pairs, repeats: int) -> float:
    function(*pairs[0])
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for pair in pairs:
            function(*pair)
        samples.append((time.perf_counter() - start) / len(pairs) * 1e3)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--data", default=None, help="dataset folder with livox + velodyne")
    args = parser.parse_args()
    if args.data:
        pairs = load_pairs(args.data, args.pairs)
    else:
        rng = np.random.default_rng(0)
        pairs = [synthetic_pair(rng) for _ in range(args.pairs)]
    sizes = [(len(a), len(b)) for a, b, _ in pairs]
    ours = time_per_pair(fuse_livox_velodyne, pairs, args.repeats)
    baseline = time_per_pair(straightforward_fusion, pairs, args.repeats)
    fused = fuse_livox_velodyne(*pairs[0])
    print(f"scan pairs: {len(pairs)} ({'dataset ' + args.data if args.data else 'synthetic'})")
    print(
        f"mean points in: livox {np.mean([s[0] for s in sizes]):.0f}, "
        f"velodyne {np.mean([s[1] for s in sizes]):.0f}; fused out: {len(fused)}"
    )
    print(f"{'implementation':<28}{'ms / pair':>12}{'ratio':>10}")
    print(f"{'straightforward (np.unique)':<28}{baseline:>12.2f}{1.0:>10.2f}")
    print(f"{'vinelpr.fusion':<28}{ours:>12.2f}{baseline / ours:>10.2f}")
    print(f"share of the 100 ms sensor period: {ours / 100 * 100:.1f} %")


if __name__ == "__main__":
    main()
