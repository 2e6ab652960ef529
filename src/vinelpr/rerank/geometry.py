"""A geometric cue for the re-ranking head: the Scan Context distance of a pair.

Beyond the paper. The paper's head sees only the two global descriptors, which pool
the scan's features and lose most of their layout around the sensor; the ``sc`` input
(:data:`GEOMETRY_INPUT`) adds one number per (query, candidate) pair, the yaw-searched
Scan Context distance of their clouds (:class:`vinelpr.models.ScanContext`, the
paper's settings). Each scan is summarised once by its (rings, sectors) Scan Context
matrix, the pair distance costs a few column shifts of it.

The matrices are computed from the same cloud files the backbone describes (the fused
cloud for a fused model), and cached beside the descriptors
(:func:`scan_context_cached`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.utils import atomic_path

if TYPE_CHECKING:
    from vinelpr.datasets.manifest import Manifest
    from vinelpr.models.scancontext import ScanContext

__all__ = [
    "GEOMETRY_INPUT",
    "pair_geometry",
    "scan_context_cached",
    "scan_context_matrices",
    "scan_context_of_cloud",
]

#: The head input name of the pair's Scan Context distance.
GEOMETRY_INPUT = "sc"
#: Pairs compared per step (bounds the (pairs, shifts, rings, sectors) work array).
_PAIR_CHUNK = 512
#: Bump when the matrices change, so that old caches are not reused.
_CACHE_VERSION = 1


def _scan_context() -> ScanContext:
    from vinelpr.models.scancontext import ScanContext

    return ScanContext()


def scan_context_of_cloud(points: np.ndarray) -> np.ndarray:
    """The (rings, sectors) float32 Scan Context matrix of one metric cloud."""
    return _scan_context().describe(points)


def scan_context_matrices(paths: Sequence[str | Path], progress: bool = False) -> np.ndarray:
    """Scan Context matrices (N, rings, sectors) float32 of the clouds in ``paths``."""
    from tqdm.auto import tqdm

    from vinelpr.io import read_cloud

    bar = tqdm(paths, desc="scan context", unit="scan", disable=not progress)
    return _scan_context().describe_clouds(read_cloud(str(path)) for path in bar)


def scan_context_cached(manifest: Manifest, folder: Path, progress: bool = False) -> np.ndarray:
    """The Scan Context matrices of every row of ``manifest``, cached as an npz in
    ``folder``; the key covers each cloud file's path, size and modification time."""
    paths = [str(path) for path in manifest.column("path").tolist()]
    digest = hashlib.sha256(f"scan-context-v{_CACHE_VERSION}".encode())
    for path in paths:
        stat = Path(path).stat()
        digest.update(f"{path}\0{stat.st_size}\0{stat.st_mtime_ns}\0".encode())
    cache = Path(folder) / f"scan_context-{digest.hexdigest()[:20]}.npz"
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as data:
                found = data["matrices"]
            if found.shape[0] == len(paths):
                return found
        except (OSError, ValueError, KeyError, EOFError):
            pass  # unreadable: compute again and replace it
    matrices = scan_context_matrices(paths, progress=progress)
    with atomic_path(cache) as tmp:
        np.savez(tmp, matrices=matrices)
    return matrices


def pair_geometry(query_matrices: np.ndarray, candidate_matrices: np.ndarray) -> np.ndarray:
    """Scan Context distances (float32, 0 = same up to yaw) of matrix pairs: shapes
    (..., rings, sectors) each, the leading dimensions equal, e.g. queries (Q, 1, R, S)
    broadcast against candidates (Q, K, R, S)."""
    describer = _scan_context()
    q = np.asarray(query_matrices, dtype=np.float32)
    c = np.asarray(candidate_matrices, dtype=np.float32)
    if q.shape[-2:] != describer.shape or c.shape[-2:] != describer.shape:
        raise RetrievalError(
            f"Scan Context matrices must be (..., {describer.shape[0]}, {describer.shape[1]}), "
            f"got {q.shape} and {c.shape}"
        )
    lead = np.broadcast_shapes(q.shape[:-2], c.shape[:-2])
    q = np.broadcast_to(q, (*lead, *describer.shape)).reshape(-1, *describer.shape)
    c = np.broadcast_to(c, (*lead, *describer.shape)).reshape(-1, *describer.shape)
    out = np.empty(len(q), dtype=np.float32)
    for lo in range(0, len(q), _PAIR_CHUNK):
        dist, _ = describer.pair_distances(q[lo : lo + _PAIR_CHUNK], c[lo : lo + _PAIR_CHUNK])
        out[lo : lo + _PAIR_CHUNK] = dist
    return out.reshape(lead)
