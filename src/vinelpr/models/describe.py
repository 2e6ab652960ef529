"""One interface for every place recogniser: describe clouds, build a database, query it.

A *describer* turns raw metric clouds into descriptors and builds a database that answers
nearest-place queries. Learned models are wrapped by :class:`ModelDescriber` (preprocess
-> collate -> forward, Euclidean search); :class:`~vinelpr.models.ScanContext` is a
describer itself (ring-key shortlist, column-shift distance). So retrieval code can take
either::

    describer = ModelDescriber(model)            # or ScanContext()
    db = describer.build_database(describe_manifest(describer, db_manifest))
    result = db.query(describe_manifest(describer, query_manifest), k=25)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from vinelpr.errors import NonFiniteError, VinelprError
from vinelpr.finite import require_finite_rows
from vinelpr.io import read_cloud
from vinelpr.models.batch import batch_to, collate_inputs
from vinelpr.preprocess.backbone import preprocess_cloud

if TYPE_CHECKING:
    import torch

    from vinelpr.datasets.manifest import Manifest
    from vinelpr.preprocess.backbone import ModelInputConfig

__all__ = [
    "DescriptorSpec",
    "EuclideanDatabase",
    "ModelDescriber",
    "PlaceDatabase",
    "PlaceDescriber",
    "QueryResult",
    "describe_manifest",
]


@dataclass(frozen=True)
class QueryResult:
    """Nearest database rows per query: ``indices`` (Q, k) int64 and ``distances`` (Q, k),
    ascending; index -1 / distance inf where the database has fewer than k rows."""

    indices: np.ndarray
    distances: np.ndarray


@runtime_checkable
class PlaceDatabase(Protocol):
    """Descriptors of mapped places that can be searched."""

    def __len__(self) -> int: ...

    def query(self, descriptors: np.ndarray, k: int = 1) -> QueryResult: ...


@runtime_checkable
class PlaceDescriber(Protocol):
    """Anything that turns clouds into descriptors and builds a database of them."""

    name: str

    def describe_clouds(self, clouds: Iterable[np.ndarray]) -> np.ndarray: ...

    def build_database(self, descriptors: np.ndarray) -> PlaceDatabase: ...


class EuclideanDatabase:
    """Exact L2 nearest neighbours over (N, D) descriptors (brute force, chunked)."""

    def __init__(self, descriptors: np.ndarray, chunk: int = 1024) -> None:
        descs = np.asarray(descriptors, dtype=np.float32)
        if descs.ndim != 2:
            raise VinelprError(f"database descriptors must be (N, D), got shape {descs.shape}")
        self.descriptors = descs
        self.chunk = max(1, int(chunk))
        self._sq = (descs.astype(np.float64) ** 2).sum(axis=1)

    def __len__(self) -> int:
        return int(self.descriptors.shape[0])

    def query(self, descriptors: np.ndarray, k: int = 1) -> QueryResult:
        """The ``k`` nearest database rows of each query row, by Euclidean distance."""
        q = np.asarray(descriptors, dtype=np.float32)
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != self.descriptors.shape[1]:
            raise VinelprError(
                f"query descriptors must be (Q, {self.descriptors.shape[1]}), got {q.shape}"
            )
        if k < 1:
            raise VinelprError(f"k must be >= 1, got {k}")
        n = len(self)
        indices = np.full((q.shape[0], k), -1, dtype=np.int64)
        distances = np.full((q.shape[0], k), np.inf)
        kk = min(k, n)
        if kk == 0:
            return QueryResult(indices, distances)
        db = self.descriptors.astype(np.float64)
        for lo in range(0, q.shape[0], self.chunk):
            qc = q[lo : lo + self.chunk].astype(np.float64)
            d2 = (qc**2).sum(1)[:, None] + self._sq[None, :] - 2.0 * qc @ db.T
            np.maximum(d2, 0.0, out=d2)
            part = (
                np.argpartition(d2, kk - 1, axis=1)[:, :kk]
                if kk < n
                else np.tile(np.arange(n), (len(qc), 1))
            )
            vals = np.take_along_axis(d2, part, axis=1)
            order = np.argsort(vals, axis=1, kind="stable")
            indices[lo : lo + len(qc), :kk] = np.take_along_axis(part, order, axis=1)
            distances[lo : lo + len(qc), :kk] = np.sqrt(np.take_along_axis(vals, order, axis=1))
        return QueryResult(indices, distances)


@dataclass(frozen=True)
class DescriptorSpec:
    """How a model's ``global`` output becomes the descriptor that retrieval, mining and
    the re-ranking head use: the first ``dim`` entries (a Matryoshka prefix; None keeps
    them all), L2-normalised when ``normalize`` (as the loss trained them)."""

    normalize: bool = False
    dim: int | None = None

    def __post_init__(self) -> None:
        if self.dim is not None and (isinstance(self.dim, bool) or int(self.dim) < 1):
            raise VinelprError(f"descriptor dim must be a positive integer, got {self.dim!r}")

    def apply(self, descriptors: np.ndarray) -> np.ndarray:
        """(N, D) model outputs -> (N, dim) descriptors, float32."""
        out = np.asarray(descriptors, dtype=np.float32)
        if self.dim is not None:
            if self.dim > out.shape[1]:
                raise VinelprError(
                    f"descriptor prefix {self.dim} is longer than the model's {out.shape[1]}"
                )
            out = out[:, : self.dim]
        if self.normalize and out.size:
            norm = np.linalg.norm(out.astype(np.float64), axis=1, keepdims=True)
            out = (out / np.maximum(norm, 1e-12)).astype(np.float32)
        return np.ascontiguousarray(out)

    def to_dict(self) -> dict[str, Any]:
        """Plain values (checkpoints, bundles)."""
        return {"normalize": bool(self.normalize), "dim": self.dim}

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> DescriptorSpec:
        """Inverse of :meth:`to_dict`; None or {} gives the raw output."""
        data = dict(data or {})
        unknown = set(data) - {"normalize", "dim"}
        if unknown:
            raise VinelprError(f"descriptor settings: unknown keys {sorted(unknown)}")
        dim = data.get("dim")
        return cls(bool(data.get("normalize", False)), None if dim is None else int(dim))


class ModelDescriber:
    """A trained descriptor model as a :class:`PlaceDescriber`.

    Clouds are preprocessed with the model's own input configuration (or ``input_config``),
    collated ``batch_size`` at a time and passed through the model in eval mode without
    gradients; the ``global`` output becomes the descriptor by ``descriptor`` (prefix and
    L2 normalisation; default: the raw output) and is returned as float32 (N, D).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        input_config: ModelInputConfig | None = None,
        batch_size: int = 16,
        device: str | torch.device = "cpu",
        descriptor: DescriptorSpec | None = None,
    ) -> None:
        if input_config is None:
            input_config = model.input_config()  # type: ignore[operator]
        self.model = model
        self.input_config = input_config
        self.descriptor = descriptor or DescriptorSpec()
        self.batch_size = max(1, int(batch_size))
        self.device = device
        self.name = str(getattr(model, "name", type(model).__name__))

    def describe_inputs(self, inputs: Iterable[Any]) -> np.ndarray:
        """Descriptors of already preprocessed :class:`ModelInput` items."""
        import torch

        was_training = self.model.training
        # a model already in eval mode throughout is left as it is (switching every module
        # twice took 0.6 ms of each one-scan call with the full-size model)
        switched = any(module.training for module in self.model.modules())
        if switched:
            self.model.eval()
        out: list[np.ndarray] = []
        try:
            with torch.inference_mode():
                for chunk in _chunks(inputs, self.batch_size):
                    batch = batch_to(collate_inputs(chunk), self.device)
                    desc = self.model(batch)["global"]
                    out.append(desc.detach().float().cpu().numpy())
        finally:
            if switched:
                self.model.train(was_training)
        if not out:
            dim = self.descriptor.dim or int(getattr(self.model, "descriptor_dim", 0))
            return np.zeros((0, dim), np.float32)
        descriptors = np.concatenate(out).astype(np.float32)
        require_finite_rows(descriptors, "descriptors")
        return self.descriptor.apply(descriptors)

    def describe_clouds(self, clouds: Iterable[np.ndarray]) -> np.ndarray:
        """Descriptors (N, D) of raw metric clouds."""

        cfg = self.input_config
        return self.describe_inputs(preprocess_cloud(c, cfg) for c in clouds)

    def build_database(self, descriptors: np.ndarray) -> EuclideanDatabase:
        """Exact Euclidean search over the descriptors."""
        return EuclideanDatabase(descriptors)


def _chunks(items: Iterable[Any], size: int) -> Iterator[list[Any]]:
    chunk: list[Any] = []
    for item in items:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def describe_manifest(
    describer: PlaceDescriber,
    manifest: Manifest,
    reader: Callable[[str], np.ndarray] | None = None,
    progress: bool = False,
) -> np.ndarray:
    """Descriptors of every scan of ``manifest`` (row order), read with ``reader``
    (default :func:`vinelpr.io.read_cloud`); ``progress`` shows a bar over the scans."""
    from tqdm.auto import tqdm

    if reader is None:
        reader = read_cloud
    names = manifest.column("path")
    paths = tqdm(names, desc="describe", unit="scan", disable=not progress)
    try:
        descriptors = describer.describe_clouds(reader(str(path)) for path in paths)
    except NonFiniteError as exc:
        if exc.row is None:
            raise
        raise NonFiniteError(
            f"the descriptor of scan {names[exc.row]} holds NaN or infinity ({exc})", exc.row
        ) from None
    require_finite_rows(descriptors, "scan descriptors", names)
    return descriptors
