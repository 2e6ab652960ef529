"""On-line localisation of one scan (pair) against a map: :class:`Localizer`.

For each query the pipeline is the offline one, stage by stage:

1. *pairing + fusion* (fused maps): the Velodyne cloud is moved into the Livox frame
   with the bundle's extrinsic and fused with the bundle's fusion config, as
   :func:`vinelpr.fusion.dataset.fuse_dataset` fused the map scans;
2. *preprocess*: :func:`vinelpr.preprocess.backbone.preprocess_cloud` with the model's
   input config;
3. *forward*: the backbone (:meth:`ModelDescriber.describe_inputs`);
4. *search*: exact L2 top-K over the map descriptors (:func:`vinelpr.retrieval.build_index`);
5. *re-ranking* (maps with a head): the top ``rerank_k`` re-ordered by the head's
   probabilities (:func:`vinelpr.retrieval.rerank_search`, as ``evaluate --rerank``).

The *confidence* is the head's probability for the chosen candidate when the map has a
head; otherwise ``1 / (1 + d / s)`` with ``d`` the descriptor distance of the best
candidate and ``s`` the map's distance scale (the median distance from a map scan to
its nearest other map scan), so 0.5 at a typical neighbour distance and 1 for an
identical descriptor. A match is *known* when the confidence reaches the threshold.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from vinelpr.config import FusionConfig
from vinelpr.errors import VinelprError
from vinelpr.fusion import fuse_pair
from vinelpr.localize.bundle import MapBundle, MapDatabase, read_bundle
from vinelpr.localize.latency import StageLatency, stopwatch
from vinelpr.models import DescriptorSpec, ModelDescriber
from vinelpr.models.fold import fold_batchnorm
from vinelpr.models.precision import (
    layer_choice,
    native_bfloat16,
    set_product_precision,
)
from vinelpr.preprocess.backbone import ModelInputConfig, preprocess_cloud
from vinelpr.rerank.geometry import scan_context_of_cloud
from vinelpr.retrieval import IndexConfig, build_index, rerank_search
from vinelpr.sparse import pack_conv_weights
from vinelpr.sparse.workers import product_workers as current_product_workers
from vinelpr.sparse.workers import set_product_workers
from vinelpr.utils import set_num_threads

__all__ = [
    "DEFAULT_PRODUCT_WORKERS",
    "DEFAULT_THREADS",
    "DEFAULT_THRESHOLD",
    "DEFAULT_TOP_K",
    "LocalizeError",
    "Localizer",
    "Match",
    "Query",
    "fuse_query",
    "inference_threads",
    "set_inference_threads",
]

DEFAULT_THRESHOLD = 0.5
DEFAULT_TOP_K = 10
#: Torch intra-op threads for per-scan inference, and sparse product workers (threads
#: that share the convolutions' per-offset products, :mod:`vinelpr.sparse.workers`). On
#: 2 cores, one torch thread with two product workers is about as fast as two torch
#: threads when idle and keeps its p95 within about 1.7-2.3x of that when two other
#: processes keep both cores busy, where a two-thread OpenMP team waits at its barriers
#: and loses 5-66x (``benchmarks/bench_localize.py --load 2``).
DEFAULT_THREADS = 1
DEFAULT_PRODUCT_WORKERS = 2


def fuse_query(
    livox: np.ndarray, velodyne: np.ndarray, T_livox_velodyne: np.ndarray, fusion: FusionConfig
) -> np.ndarray:
    """The fused (K, 4) cloud (x, y, z, 0) of a query pair, as a fused map's scans were
    made: those were read back from their .npz files, which adds a zero intensity."""
    points = fuse_pair(livox, velodyne, T_livox_velodyne, fusion).points.astype(np.float32)
    return np.hstack([points, np.zeros((len(points), 1), dtype=np.float32)])


@dataclass(frozen=True)
class Query:
    """One scan to localise: a Livox + Velodyne pair for a fused map, or ``cloud``."""

    livox: np.ndarray | None = None
    velodyne: np.ndarray | None = None
    cloud: np.ndarray | None = None
    timestamp: int | None = None
    pairing_ms: float = 0.0


def set_inference_threads(threads: int | None, product_workers: int | None) -> None:
    """Torch intra-op threads and sparse product workers for the calling thread from now
    on (each None: left as they are; product workers beyond the machine's cores are not
    used). A command-line run sets them once; a library uses :func:`inference_threads`."""
    set_num_threads(threads)
    if product_workers is not None:
        set_product_workers(max(1, min(int(product_workers), os.cpu_count() or 1, 2)))


@contextmanager
def inference_threads(threads: int | None, product_workers: int | None) -> Iterator[None]:
    """:func:`set_inference_threads` for the duration of a ``with`` block; the torch
    thread count and the product workers in force before it are restored after it."""
    import torch

    before = torch.get_num_threads(), current_product_workers()
    set_inference_threads(threads, product_workers)
    try:
        yield
    finally:
        if torch.get_num_threads() != before[0]:
            torch.set_num_threads(before[0])
        set_product_workers(before[1])


class LocalizeError(VinelprError):
    """A query does not fit the map (missing sensor, wrong shape)."""


@dataclass(frozen=True)
class Match:
    """Where a scan is, and how sure.

    ``easting``/``northing``/``zone``: position of the best candidate. ``ids``,
    ``distances`` (descriptor L2), ``scores`` (head probabilities, or the distance
    confidence without a head) and ``positions`` (K, 2) describe the top-K candidates
    in their final order. ``known`` is ``confidence >= threshold``.
    """

    easting: float
    northing: float
    zone: str
    confidence: float
    known: bool
    ids: np.ndarray
    distances: np.ndarray
    scores: np.ndarray
    positions: np.ndarray
    latency: StageLatency
    timestamp: int | None = None

    @property
    def top_id(self) -> int:
        """Map id of the best candidate (-1 for an empty map)."""
        return int(self.ids[0]) if len(self.ids) else -1


def _as_cloud(points: Any, name: str) -> np.ndarray:
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] < 3:
        raise LocalizeError(f"{name} cloud must be an (N, >=3) array, got shape {array.shape}")
    return array


class Localizer:
    """Localise scans against a map (see the module docstring for the stages)."""

    def __init__(
        self,
        describer: ModelDescriber,
        database: MapDatabase,
        *,
        sensor: str,
        fusion: FusionConfig | None = None,
        extrinsic: np.ndarray | None = None,
        head: Any | None = None,
        rerank_k: int = 25,
        distance_scale: float = 1.0,
        threshold: float = DEFAULT_THRESHOLD,
        top_k: int = DEFAULT_TOP_K,
        index: IndexConfig | str | None = None,
        threads: int | None = None,
        product_workers: int | None = None,
    ) -> None:
        if len(database) == 0:
            raise LocalizeError("the map holds no scan")
        if sensor == "fused" and (fusion is None or extrinsic is None):
            raise LocalizeError("a fused map needs its fusion config and Livox<-Velodyne extrinsic")
        if top_k < 1 or rerank_k < 1:
            raise LocalizeError(f"top_k and rerank_k must be >= 1, got {top_k}, {rerank_k}")
        self.uses_geometry = bool(getattr(head, "uses_geometry", False))
        if self.uses_geometry and database.scan_context is None:
            raise LocalizeError(
                "the map's re-ranking head takes the pairs' Scan Context distance ('sc'), "
                "but the map holds no Scan Context matrices; rebuild it with `vinelpr map build`"
            )
        self.describer = describer
        # oneDNN's packed weights made now rather than during the first scan (about 0.2 s)
        pack_conv_weights(describer.model)
        self.database = database
        self.sensor = sensor
        self.fusion = fusion
        self.extrinsic = None if extrinsic is None else np.asarray(extrinsic, dtype=np.float64)
        self.head = head
        self.rerank_k = int(rerank_k)
        self.distance_scale = float(distance_scale) if distance_scale > 0 else 1.0
        self.threshold = float(threshold)
        self.top_k = int(top_k)
        #: Torch threads and sparse product workers during this localizer's calls (None:
        #: the caller's), see :func:`inference_threads`.
        self.threads = threads
        self.product_workers = product_workers
        self.index = build_index(database.descriptors, index)
        self._positions = database.positions()
        self._search_k = min(
            max(self.top_k, self.rerank_k if head is not None else 0), len(database)
        )

    @classmethod
    def from_bundle(
        cls,
        bundle: MapBundle,
        device: str = "cpu",
        *,
        threshold: float = DEFAULT_THRESHOLD,
        top_k: int = DEFAULT_TOP_K,
        index: IndexConfig | str | None = None,
        precision: str = "float32",
        threads: int | None = None,
        product_workers: int | None = None,
    ) -> Localizer:
        """A localizer of an in-memory bundle (its model with BatchNorm folded into the
        convolutions, :func:`~vinelpr.models.fold.fold_batchnorm`; ``precision``
        ``bfloat16`` or ``int8`` runs the large convolutions' products in that precision,
        :mod:`vinelpr.models.precision`; ``threads`` and ``product_workers`` as in
        :meth:`load`, None by default: the caller's settings)."""
        model, _ = fold_batchnorm(bundle.build_model(device))
        reduced = set_product_precision(model, precision)
        if precision != "float32" and reduced == 0:
            warnings.warn(
                f"no convolution of this model is large enough for {precision} products "
                f"({layer_choice(precision)}): all stay float32",
                stacklevel=2,
            )
        if precision == "bfloat16" and device == "cpu" and not native_bfloat16():
            warnings.warn(
                "this CPU has no native bfloat16 products (AVX512-BF16 or AMX): "
                "precision 'bfloat16' may be slower than 'float32'",
                stacklevel=2,
            )
        describer = ModelDescriber(
            model,
            ModelInputConfig.model_validate(bundle.input_config),
            batch_size=1,
            device=device,
            descriptor=DescriptorSpec.from_dict(bundle.descriptor),
        )
        head = None if bundle.head is None else bundle.head.to(device).eval()
        return cls(
            describer,
            bundle.database,
            sensor=bundle.sensor,
            fusion=None if bundle.fusion is None else FusionConfig.model_validate(bundle.fusion),
            extrinsic=bundle.extrinsic,
            head=head,
            rerank_k=bundle.rerank_k,
            distance_scale=bundle.distance_scale,
            threshold=threshold,
            top_k=top_k,
            index=index,
            threads=threads,
            product_workers=product_workers,
        )

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        device: str = "cpu",
        *,
        threshold: float = DEFAULT_THRESHOLD,
        top_k: int = DEFAULT_TOP_K,
        index: IndexConfig | str | None = None,
        threads: int | None = DEFAULT_THREADS,
        product_workers: int | None = DEFAULT_PRODUCT_WORKERS,
        precision: str = "float32",
    ) -> Localizer:
        """Load a ``.vlmap`` bundle (checked) and ready it for queries. ``threads`` (torch's
        intra-op threads) and ``product_workers`` (the sparse product workers) apply while
        the localizer works, and the caller's settings are restored after each call
        (:data:`DEFAULT_THREADS`, :data:`DEFAULT_PRODUCT_WORKERS`, capped at the cores;
        None: the caller's setting); ``precision`` as in :meth:`from_bundle`."""
        return cls.from_bundle(
            read_bundle(path),
            device,
            threshold=threshold,
            top_k=top_k,
            index=index,
            precision=precision,
            threads=threads,
            product_workers=product_workers,
        )

    @property
    def needs_pair(self) -> bool:
        """True when queries are Livox + Velodyne pairs (a fused map)."""
        return self.sensor == "fused"

    def fuse(self, livox: np.ndarray, velodyne: np.ndarray) -> np.ndarray:
        """The fused (K, 4) cloud (x, y, z, 0) of a pair, as the map's fused scans were made."""
        assert self.fusion is not None and self.extrinsic is not None
        return fuse_query(
            _as_cloud(livox, "livox"), _as_cloud(velodyne, "velodyne"), self.extrinsic, self.fusion
        )

    def _query_cloud(
        self, livox: Any, velodyne: Any, cloud: Any, times: dict[str, float]
    ) -> np.ndarray:
        if cloud is not None:
            return _as_cloud(cloud, "query")
        if self.needs_pair:
            if livox is None or velodyne is None:
                raise LocalizeError("this map is fused: give livox= and velodyne= (or cloud=)")
            with stopwatch(times, "pairing_fusion"):
                return self.fuse(livox, velodyne)
        given = {"livox": livox, "velodyne": velodyne}
        if given.get(self.sensor) is None:
            raise LocalizeError(f"this map is of sensor {self.sensor!r}: give cloud=")
        return _as_cloud(given[self.sensor], self.sensor)

    def localize(
        self,
        livox: np.ndarray | None = None,
        velodyne: np.ndarray | None = None,
        *,
        cloud: np.ndarray | None = None,
        timestamp: int | None = None,
        pairing_ms: float = 0.0,
    ) -> Match:
        """Localise one scan: a Livox + Velodyne pair (each in its own frame) for a fused
        map, or ``cloud`` (the map's sensor, or an already fused cloud)."""
        query = Query(livox, velodyne, cloud=cloud, timestamp=timestamp, pairing_ms=pairing_ms)
        return self.localize_many([query])[0]

    def localize_many(self, queries: Sequence[Query]) -> list[Match]:
        """Localise queued scans with one forward pass for all of them (faster per scan than
        one by one; the same matches). Each match's latency holds its own fusion and
        preprocessing, and an equal share of the batch's forward, search and re-ranking."""
        if not queries:
            return []
        with inference_threads(self.threads, self.product_workers):
            return self._localize_many(queries)

    def _localize_many(self, queries: Sequence[Query]) -> list[Match]:
        own: list[dict[str, float]] = []
        inputs = []
        matrices = []
        for item in queries:
            times: dict[str, float] = {"pairing_fusion": float(item.pairing_ms)}
            points = self._query_cloud(item.livox, item.velodyne, item.cloud, times)
            with stopwatch(times, "preprocess"):
                inputs.append(preprocess_cloud(points, self.describer.input_config))
            if self.uses_geometry:  # the query's part of re-ranking: its Scan Context
                with stopwatch(times, "rerank"):
                    matrices.append(scan_context_of_cloud(points))
            own.append(times)
        shared: dict[str, float] = {}
        with stopwatch(shared, "forward"):
            descriptors = self.describer.describe_inputs(inputs)
        with stopwatch(shared, "search"):
            found = self.index.search(descriptors, self._search_k)
        scores: np.ndarray | None = None
        if self.head is not None:
            with stopwatch(shared, "rerank"):
                found, scores = rerank_search(
                    found,
                    descriptors,
                    self.database.descriptors,
                    self.head,
                    self.rerank_k,
                    query_geometry=np.stack(matrices) if matrices else None,
                    database_geometry=self.database.scan_context,
                )
        share = {stage: value / len(queries) for stage, value in shared.items()}
        matches = []
        for row, item in enumerate(queries):
            stages = dict(share)
            for stage, value in own[row].items():
                stages[stage] = stages.get(stage, 0.0) + value
            matches.append(self._match(found, scores, row, item.timestamp, StageLatency(**stages)))
        return matches

    def _match(
        self,
        found: Any,
        scores: np.ndarray | None,
        row: int,
        timestamp: int | None,
        latency: StageLatency,
    ) -> Match:
        rows = found.ids[row, : self.top_k]
        distances = found.distances[row, : self.top_k].astype(np.float64)
        valid = rows >= 0
        rows, distances = rows[valid], distances[valid]
        if scores is None:
            candidate_scores = 1.0 / (1.0 + distances / self.distance_scale)
        else:
            candidate_scores = np.full(len(rows), np.nan)
            scored = min(scores.shape[1], len(rows))
            candidate_scores[:scored] = scores[row, :scored]
        confidence = float(candidate_scores[0]) if len(rows) else 0.0
        if math.isnan(confidence):
            confidence = 0.0
        positions = self._positions[rows]
        east, north = positions[0] if len(rows) else (math.nan, math.nan)
        return Match(
            easting=float(east),
            northing=float(north),
            zone=self.database.zone,
            confidence=confidence,
            known=confidence >= self.threshold,
            ids=self.database.ids[rows],
            distances=distances,
            scores=candidate_scores,
            positions=positions,
            latency=latency,
            timestamp=timestamp,
        )
