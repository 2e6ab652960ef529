"""Read/write speed of vinelpr.io for a 20k-point cloud, against numpy baselines.

Run: ``python benchmarks/bench_io.py [--points 20000] [--repeat 7]``. Prints the
best time of each operation and its ratio to a baseline measured in the same run
(np.loadtxt / np.savetxt for CSV, the KITTI .bin for the binary formats, C zlib
for LZF).
"""

from __future__ import annotations

import argparse
import tempfile
import zlib
from pathlib import Path

import numpy as np

from vinelpr.io import read_cloud, write_cloud
from vinelpr.io.lzf import lzf_compress, lzf_decompress
from vinelpr.utils import best_of_ms


def scan_like(count: int, seed: int = 0) -> np.ndarray:
    """Points on rings around a sensor: ranges 1-60 m, integer intensities."""
    rng = np.random.default_rng(seed)
    azimuth = rng.uniform(0, 2 * np.pi, count)
    elevation = np.radians(rng.integers(-15, 16, count))
    distance = rng.uniform(1, 60, count)
    points = np.stack(
        [
            distance * np.cos(elevation) * np.cos(azimuth),
            distance * np.cos(elevation) * np.sin(azimuth),
            distance * np.sin(elevation),
            rng.integers(0, 256, count),
        ],
        axis=1,
    )
    return points.astype(np.float32)


def liblzf_style_compress(data: bytes) -> bytes:
    """Greedy LZF encoder like liblzf's (3-byte hash of the last position, distance <= 8192).

    Slow; only makes realistic streams (many short references) to time the decoder.
    """
    out = bytearray()
    literal = bytearray()
    table: dict[bytes, int] = {}

    def flush() -> None:
        for k in range(0, len(literal), 32):
            chunk = literal[k : k + 32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
        literal.clear()

    i, size = 0, len(data)
    while i < size:
        key = data[i : i + 3]
        ref = table.get(key) if len(key) == 3 else None
        table[key] = i
        if ref is None or i - ref > 8192:
            literal.append(data[i])
            i += 1
            continue
        length = 3
        while i + length < size and length < 264 and data[ref + length] == data[i + length]:
            length += 1
        flush()
        low, code = i - ref - 1, length - 2
        if code < 7:
            out += bytes([(code << 5) | (low >> 8), low & 255])
        else:
            out += bytes([(7 << 5) | (low >> 8), code - 7, low & 255])
        i += length
    flush()
    return bytes(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    points = scan_like(args.points)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        csv_path = folder / "scan.csv"
        baseline_csv = folder / "baseline.csv"

        def savetxt() -> None:
            header = "x,y,z,intensity"
            np.savetxt(baseline_csv, points, fmt="%.9g", delimiter=",", header=header, comments="")

        write_base = best_of_ms(savetxt, args.repeat, warmup=False)
        write_ms = best_of_ms(lambda: write_cloud(csv_path, points), args.repeat, warmup=False)
        rows.append(("csv write", write_ms, "np.savetxt", write_base))
        read_base = best_of_ms(
            lambda: np.loadtxt(csv_path, delimiter=",", skiprows=1, dtype=np.float64),
            args.repeat,
        )
        read_ms = best_of_ms(lambda: read_cloud(csv_path), args.repeat, warmup=False)
        rows.append(("csv read", read_ms, "np.loadtxt", read_base))

        for name, kwargs in [
            ("scan.bin", {}),
            ("scan.pcd", {"pcd_format": "binary"}),
            ("ascii.pcd", {"pcd_format": "ascii"}),
            ("lzf.pcd", {"pcd_format": "binary_compressed"}),
            ("scan.ply", {}),
            ("scan.npz", {}),
        ]:
            path = folder / name
            label = f"{path.suffix[1:]} {kwargs.get('pcd_format', '')}".strip()

            def write(path: Path = path, kwargs: dict = kwargs) -> None:
                write_cloud(path, points, **kwargs)

            write_ms = best_of_ms(write, args.repeat, warmup=False)
            read_ms = best_of_ms(lambda p=path: read_cloud(p), args.repeat, warmup=False)
            if name == "scan.bin":
                bin_write, bin_read = write_ms, read_ms
            rows.append((f"{label} write", write_ms, ".bin write", bin_write))
            rows.append((f"{label} read", read_ms, ".bin read", bin_read))

    # Decoder on a stream with many short back references (mm-quantised coordinates).
    quantised = np.round(points * 1000) / 1000
    raw = np.ascontiguousarray(quantised.astype(np.float32).T).tobytes()
    stream = liblzf_style_compress(raw)
    deflated = zlib.compress(raw, 1)
    inflate_ms = best_of_ms(lambda: zlib.decompress(deflated), args.repeat, warmup=False)
    lzf_ms = best_of_ms(lambda: lzf_decompress(stream, len(raw)), args.repeat, warmup=False)
    rows.append(("lzf decompress", lzf_ms, "zlib (C) inflate", inflate_ms))
    deflate_ms = best_of_ms(lambda: zlib.compress(raw, 1), args.repeat, warmup=False)
    own_ms = best_of_ms(lambda: lzf_compress(raw), args.repeat, warmup=False)
    rows.append(("lzf compress (runs only)", own_ms, "zlib (C) level 1", deflate_ms))

    print(f"{args.points} points, best of {args.repeat}")
    for label, ms, base_label, base_ms in rows:
        ratio = f"  {ms / base_ms:6.2f} x the time of {base_label} ({base_ms:.2f} ms)"
        print(f"{label:28s} {ms:8.2f} ms{ratio}")


if __name__ == "__main__":
    main()
