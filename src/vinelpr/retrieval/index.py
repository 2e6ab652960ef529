"""Descriptor indexes: exact or approximate L2 top-K search over (N, D) descriptors.

Backends (``IndexConfig.kind``):

- ``exact``: faiss ``IndexFlatL2`` when faiss is installed, else the numpy brute force;
- ``hnsw`` / ``ivf``: faiss ``IndexHNSWFlat`` / ``IndexIVFFlat`` for large maps
  (approximate); without faiss they fall back to the exact numpy search;
- ``numpy``: blocked brute force (float32 BLAS);
- ``torch``: blocked brute force with torch on ``device`` (``"cuda"`` for a GPU).

Every backend returns Euclidean (not squared) distances in ascending order, with ties
broken by the lower database id (exact backends break ties at the K-th place the same
way); missing neighbours (a database smaller than K) are id -1, distance inf.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from vinelpr.retrieval.errors import RetrievalError

__all__ = [
    "INDEX_KINDS",
    "DescriptorIndex",
    "FaissIndex",
    "IndexConfig",
    "NumpyIndex",
    "SearchResult",
    "TorchIndex",
    "build_index",
    "faiss_available",
]

IndexKind = Literal["exact", "hnsw", "ivf", "numpy", "torch"]
INDEX_KINDS: tuple[str, ...] = ("exact", "hnsw", "ivf", "numpy", "torch")


@dataclass(frozen=True)
class IndexConfig:
    """How to build a descriptor index (see the module docstring for the kinds).

    ``hnsw_*`` and ``ivf_*`` tune the approximate faiss indexes; ``ivf_nlist`` None
    means ``4 * sqrt(N)`` lists (at least 1). ``threads`` sets faiss' OpenMP threads
    when given. ``block`` is the largest number of queries scored at a time by the
    brute-force backends (fewer for large databases: a block of distances stays within
    256 MiB).
    """

    kind: IndexKind = "exact"
    hnsw_m: int = 32
    hnsw_ef_construction: int = 80
    hnsw_ef_search: int = 128
    ivf_nlist: int | None = None
    ivf_nprobe: int = 16
    device: str = "cpu"
    threads: int | None = None
    block: int = 256

    def __post_init__(self) -> None:
        if self.kind not in INDEX_KINDS:
            raise RetrievalError(f"index kind {self.kind!r} unknown; choose one of {INDEX_KINDS}")
        for name in ("hnsw_m", "hnsw_ef_construction", "hnsw_ef_search", "ivf_nprobe", "block"):
            if int(getattr(self, name)) < 1:
                raise RetrievalError(f"index option {name} must be >= 1, got {getattr(self, name)}")
        if self.ivf_nlist is not None and self.ivf_nlist < 1:
            raise RetrievalError(f"index option ivf_nlist must be >= 1, got {self.ivf_nlist}")


@dataclass(frozen=True)
class SearchResult:
    """Top-K neighbours per query: ``ids`` (Q, K) int64 and ``distances`` (Q, K) float32."""

    ids: np.ndarray
    distances: np.ndarray

    @property
    def k(self) -> int:
        """Number of neighbours per query."""
        return int(self.ids.shape[1])

    def __len__(self) -> int:
        return int(self.ids.shape[0])


def faiss_available() -> bool:
    """True when the optional ``faiss`` package can be imported."""
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


def as_descriptors(values: Any, name: str, dim: int | None = None) -> np.ndarray:
    """Validate an (N, D) finite descriptor array and return it as C-contiguous float32."""
    array = np.asarray(values)
    if array.ndim == 1 and dim is not None and array.shape[0] == dim:
        array = array[None]
    if array.ndim != 2:
        raise RetrievalError(f"{name} must be an (N, D) array, got shape {array.shape}")
    if array.dtype.kind not in "fiu":
        raise RetrievalError(f"{name} must be numeric, got dtype {array.dtype}")
    if dim is not None and array.shape[1] != dim:
        raise RetrievalError(f"{name} has dimension {array.shape[1]}, expected {dim}")
    array = np.ascontiguousarray(array, dtype=np.float32)
    if not np.all(np.isfinite(array)):
        raise RetrievalError(f"{name} holds NaN or infinite values")
    return array


class DescriptorIndex:
    """Base of the indexes: holds the database size and dimension, validates queries."""

    #: Backend actually used, e.g. ``faiss-flat`` or ``numpy``.
    backend: str = "none"

    def __init__(self, num: int, dim: int) -> None:
        self.num = int(num)
        self.dim = int(dim)

    def __len__(self) -> int:
        return self.num

    def search(self, queries: np.ndarray, k: int) -> SearchResult:
        """The ``k`` nearest database rows of every query, ascending distance."""
        q = as_descriptors(queries, "query descriptors", self.dim)
        if int(k) < 1:
            raise RetrievalError(f"k must be >= 1, got {k}")
        k = int(k)
        ids = np.full((len(q), k), -1, dtype=np.int64)
        dist = np.full((len(q), k), np.inf, dtype=np.float32)
        kk = min(k, self.num)
        if kk and len(q):
            ids[:, :kk], dist[:, :kk] = self._search(q, kk)
        return SearchResult(ids, dist)

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


#: Largest distance block (bytes) the brute-force backends allocate at once.
BLOCK_BYTES = 256 * 2**20


def _block_rows(requested: int, num: int) -> int:
    """Queries per block: at most ``requested`` and within :data:`BLOCK_BYTES`."""
    return max(1, min(int(requested), BLOCK_BYTES // (4 * max(num, 1))))


def _sort_by_distance_then_id(ids: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.lexsort((ids, d2), axis=1)
    return np.take_along_axis(ids, order, axis=1), np.take_along_axis(d2, order, axis=1)


def _top_k_rows(d2: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact top-k of each row of a distance block; ties (also at the k-th place) by id."""
    n = d2.shape[1]
    if k >= n:
        ids = np.broadcast_to(np.arange(n, dtype=np.int64), d2.shape)
        return _sort_by_distance_then_id(np.array(ids), d2)
    part = np.argpartition(d2, k - 1, axis=1)[:, :k]
    vals = np.take_along_axis(d2, part, axis=1)
    ids, vals = _sort_by_distance_then_id(part.astype(np.int64), vals)
    # Rows where more entries tie with the k-th value than were kept: redo them stably.
    kth = vals[:, -1:]
    tied = np.flatnonzero((d2 <= kth).sum(axis=1) > k)
    for row in tied:  # rare: only exact ties straddling the k-th place
        order = np.argsort(d2[row], kind="stable")[:k]
        ids[row], vals[row] = order, d2[row, order]
    return ids, vals


class NumpyIndex(DescriptorIndex):
    """Exact brute force with numpy in float32 blocks.

    Candidates are ranked by ``||d||^2 / 2 - q.d`` (one BLAS product and one pass per
    block); the distance ``sqrt(||q||^2 + 2 (||d||^2 / 2 - q.d))`` is formed for the top K.
    """

    backend = "numpy"

    def __init__(self, descriptors: np.ndarray, block: int = 256) -> None:
        data = as_descriptors(descriptors, "database descriptors")
        super().__init__(*data.shape)
        self.data = data
        self.block = _block_rows(block, self.num)
        self._half_sq = 0.5 * np.einsum("ij,ij->i", data, data)

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        ids = np.empty((len(queries), k), dtype=np.int64)
        d2 = np.empty((len(queries), k), dtype=np.float32)
        for lo in range(0, len(queries), self.block):
            q = queries[lo : lo + self.block]
            block = q @ self.data.T
            np.subtract(self._half_sq[None, :], block, out=block)
            rows = slice(lo, lo + len(q))
            ids[rows], score = _top_k_rows(block, k)
            d2[rows] = 2.0 * score + np.einsum("ij,ij->i", q, q)[:, None]
        return ids, np.sqrt(np.maximum(d2, 0.0))


class TorchIndex(DescriptorIndex):
    """Exact brute force with torch on ``device`` (CPU or GPU), float32 blocks; ranks by
    ``||d||^2 / 2 - q.d`` like :class:`NumpyIndex`."""

    backend = "torch"

    def __init__(self, descriptors: np.ndarray, device: str = "cpu", block: int = 1024) -> None:
        import torch

        data = as_descriptors(descriptors, "database descriptors")
        super().__init__(*data.shape)
        self.device = torch.device(device)
        self.data = torch.from_numpy(data).to(self.device)
        self.block = _block_rows(block, self.num)
        self._half_sq = 0.5 * (self.data * self.data).sum(dim=1)
        self.backend = f"torch-{self.device.type}"

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        import torch

        ids_out = np.empty((len(queries), k), dtype=np.int64)
        d2_out = np.empty((len(queries), k), dtype=np.float32)
        with torch.no_grad():
            for lo in range(0, len(queries), self.block):
                q = torch.from_numpy(queries[lo : lo + self.block]).to(self.device)
                block = torch.addmm(self._half_sq[None, :], q, self.data.T, alpha=-1.0)
                vals, ids = torch.topk(block, k, dim=1, largest=False, sorted=True)
                tied = torch.nonzero((block <= vals[:, -1:]).sum(dim=1) > k).flatten()
                if len(tied):  # exact ties straddling the k-th place: stable sort those rows
                    sub_vals, sub_ids = torch.sort(block[tied], dim=1, stable=True)
                    vals[tied], ids[tied] = sub_vals[:, :k], sub_ids[:, :k]
                d2 = 2.0 * vals + (q * q).sum(dim=1, keepdim=True)
                ids_np, d2_np = _sort_by_distance_then_id(
                    ids.cpu().numpy().astype(np.int64), d2.cpu().numpy()
                )
                ids_out[lo : lo + len(q)], d2_out[lo : lo + len(q)] = ids_np, d2_np
        return ids_out, np.sqrt(np.maximum(d2_out, 0.0))


class FaissIndex(DescriptorIndex):
    """A faiss index (flat, HNSW or IVF); distances converted to Euclidean."""

    def __init__(self, descriptors: np.ndarray, config: IndexConfig) -> None:
        import faiss

        data = as_descriptors(descriptors, "database descriptors")
        super().__init__(*data.shape)
        if config.threads is not None:
            faiss.omp_set_num_threads(int(config.threads))
        dim = self.dim
        if config.kind == "hnsw":
            index = faiss.IndexHNSWFlat(dim, int(config.hnsw_m))
            index.hnsw.efConstruction = int(config.hnsw_ef_construction)
            index.hnsw.efSearch = int(config.hnsw_ef_search)
            self.backend = "faiss-hnsw"
        elif config.kind == "ivf":
            nlist = config.ivf_nlist or max(1, round(4 * float(np.sqrt(max(self.num, 1)))))
            nlist = min(nlist, max(self.num, 1))
            quantizer = faiss.IndexFlatL2(dim)
            index = faiss.IndexIVFFlat(quantizer, dim, nlist)
            if self.num:
                index.train(data)
            index.nprobe = min(int(config.ivf_nprobe), nlist)
            self._quantizer = quantizer  # keep it alive as long as the index
            self.backend = "faiss-ivf"
        else:
            index = faiss.IndexFlatL2(dim)
            self.backend = "faiss-flat"
        if self.num:
            index.add(data)
        self.index = index
        self.config = config

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        if self.config.kind == "hnsw":  # efSearch must cover k
            self.index.hnsw.efSearch = max(int(self.config.hnsw_ef_search), k)
        d2, ids = self.index.search(queries, k)
        ids = ids.astype(np.int64)
        d2 = np.maximum(d2, 0.0)
        missing = ids < 0  # approximate indexes may return fewer than k
        d2[missing] = np.inf
        ids, d2 = _sort_by_distance_then_id(np.where(missing, self.num, ids), d2)
        ids[ids == self.num] = -1
        return ids, np.sqrt(d2).astype(np.float32)


def build_index(
    descriptors: np.ndarray, config: IndexConfig | str | None = None, **options: Any
) -> DescriptorIndex:
    """Build an index over (N, D) database descriptors.

    ``config`` is an :class:`IndexConfig`, a kind name (``"exact"``, ``"hnsw"``,
    ``"ivf"``, ``"numpy"``, ``"torch"``) or None (exact); ``options`` override fields,
    e.g. ``build_index(db, "torch", device="cuda")``. Without faiss, ``exact``/``hnsw``/
    ``ivf`` use the numpy brute force and warn once per call.
    """
    if config is None:
        config = IndexConfig()
    elif isinstance(config, str):
        config = IndexConfig(kind=config)  # type: ignore[arg-type]
    if options:
        try:
            config = replace(config, **options)
        except TypeError as exc:
            raise RetrievalError(f"unknown index option: {exc}") from None
    if config.kind == "numpy":
        return NumpyIndex(descriptors, block=config.block)
    if config.kind == "torch":
        return TorchIndex(descriptors, device=config.device, block=config.block)
    if not faiss_available():
        warnings.warn(
            f"faiss is not installed: index kind {config.kind!r} uses the exact numpy "
            "brute force instead (pip install faiss-cpu for fast and approximate search)",
            RuntimeWarning,
            stacklevel=2,
        )
        return NumpyIndex(descriptors, block=config.block)
    return FaissIndex(descriptors, config)
