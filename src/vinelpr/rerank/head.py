"""The learned re-ranking head (METHOD.md section 5).

An MLP scores a (query, candidate) descriptor pair: the input is the concatenation of
``q`` and ``d`` and optionally ``q*d`` and ``q-d``; Linear(in, 256), ReLU, Linear(256, 64),
ReLU, Linear(64, 1) gives a logit (probability = sigmoid). Beyond the paper, ``sc`` adds
one number, the pair's Scan Context distance (:mod:`vinelpr.rerank.geometry`): a cue of
the clouds' layout that the pooled descriptors do not keep.

``blend_weight`` (chosen on validation queries when the head is trained, see
:mod:`vinelpr.rerank.blend`) mixes the retrieval distance into the candidates' order:
:meth:`RerankHead.score_candidates` returns ``sigmoid(logit - blend_weight * (distance -
nearest distance))``; 0 gives the paper's order by the head's probability alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from vinelpr.rerank.blend import blended_scores
from vinelpr.rerank.geometry import GEOMETRY_INPUT, pair_geometry
from vinelpr.retrieval.errors import RetrievalError

__all__ = [
    "DEFAULT_HIDDEN",
    "DEFAULT_INPUTS",
    "INPUT_NAMES",
    "PAPER_INPUTS",
    "HeadComplexity",
    "RerankHead",
    "canonical_inputs",
]

#: Feature blocks a head can use, in the order they are concatenated ("sc": one value).
INPUT_NAMES: tuple[str, ...] = ("q", "d", "q*d", "q-d", GEOMETRY_INPUT)
#: The blocks of descriptor width.
_VECTOR_INPUTS: tuple[str, ...] = ("q", "d", "q*d", "q-d")
DEFAULT_HIDDEN: tuple[int, ...] = (256, 64)
#: The paper's head input set, and the default one (beyond the paper: with "sc", which
#: raised R@1 where the paper's lowered or kept it on queries it never saw; docs/results).
PAPER_INPUTS: tuple[str, ...] = ("q", "d")
DEFAULT_INPUTS: tuple[str, ...] = ("q", "d", GEOMETRY_INPUT)


def canonical_inputs(inputs: Sequence[str]) -> tuple[str, ...]:
    """Validate a feature combination and return it in the concatenation order."""
    names = [inputs] if isinstance(inputs, str) else list(inputs)
    unknown = [name for name in names if name not in INPUT_NAMES]
    if unknown or len(set(names)) != len(names) or not {"q", "d"} <= set(names):
        raise RetrievalError(
            f"re-ranking inputs {names} invalid: give distinct names from {list(INPUT_NAMES)} "
            "including 'q' and 'd'"
        )
    return tuple(name for name in INPUT_NAMES if name in names)


@dataclass(frozen=True)
class HeadComplexity:
    """Size and cost of one (query, candidate) evaluation of the head.

    ``flops`` are the multiply-accumulates of the linear layers as fvcore counts them
    (the paper's FLOPs column); ``macs`` = ``flops / 2``, the paper's own MACs
    convention (METHOD.md section 5). Biases and activations are not counted.
    """

    params: int
    flops: int
    macs: int


class RerankHead(nn.Module):
    """MLP re-ranker over descriptor pairs.

    ``inputs``: a subset of {"q", "d", "q*d", "q-d", "sc"} containing "q" and "d";
    ``forward(q, d, geometry)`` takes (..., D) descriptors (and, with "sc", the pairs'
    (...,) Scan Context distances) and returns logits of shape (...,).
    """

    def __init__(
        self,
        descriptor_dim: int = 192,
        inputs: Sequence[str] = ("q", "d"),
        hidden: Sequence[int] = DEFAULT_HIDDEN,
        blend_weight: float = 0.0,
    ) -> None:
        super().__init__()
        if not (np.isfinite(blend_weight) and blend_weight >= 0):
            raise RetrievalError(f"blend_weight must be finite and >= 0, got {blend_weight}")
        self.blend_weight = float(blend_weight)
        if int(descriptor_dim) < 1:
            raise RetrievalError(f"descriptor_dim must be >= 1, got {descriptor_dim}")
        widths = [int(w) for w in hidden]
        if any(w < 1 for w in widths):
            raise RetrievalError(f"hidden widths must be >= 1, got {list(hidden)}")
        self.descriptor_dim = int(descriptor_dim)
        self.inputs = canonical_inputs(inputs)
        self.hidden = tuple(widths)
        layers: list[nn.Module] = []
        width = self.in_features
        for out in widths:
            layers += [nn.Linear(width, out), nn.ReLU()]
            width = out
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)
        #: int64 scan keys of the data the head was trained on (see ``scan_keys``).
        self.training_query_keys: np.ndarray | None = None
        #: Training summary stored with the head (plain JSON-able values).
        self.training_info: dict[str, Any] = {}

    @property
    def in_features(self) -> int:
        """Width of the concatenated input."""
        vectors = sum(name in _VECTOR_INPUTS for name in self.inputs)
        return self.descriptor_dim * vectors + int(self.uses_geometry)

    @property
    def uses_geometry(self) -> bool:
        """Whether the head takes the pairs' Scan Context distance ("sc")."""
        return GEOMETRY_INPUT in self.inputs

    def features(
        self, q: torch.Tensor, d: torch.Tensor, geometry: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Concatenated input blocks (..., in_features)."""
        if q.shape != d.shape or q.shape[-1] != self.descriptor_dim:
            raise RetrievalError(
                f"re-ranking head expects q and d of equal shape (..., {self.descriptor_dim}), "
                f"got {tuple(q.shape)} and {tuple(d.shape)}"
            )
        blocks = {"q": q, "d": d}
        if "q*d" in self.inputs:
            blocks["q*d"] = q * d
        if "q-d" in self.inputs:
            blocks["q-d"] = q - d
        if self.uses_geometry:
            if geometry is None or tuple(geometry.shape) != tuple(q.shape[:-1]):
                raise RetrievalError(
                    "this re-ranking head takes the pairs' Scan Context distances ('sc'): "
                    f"give one per pair, shape {tuple(q.shape[:-1])}, got "
                    f"{None if geometry is None else tuple(geometry.shape)}"
                )
            blocks[GEOMETRY_INPUT] = geometry.to(q.dtype)[..., None]
        return torch.cat([blocks[name] for name in self.inputs], dim=-1)

    def forward(
        self, q: torch.Tensor, d: torch.Tensor, geometry: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Logits of ``d`` being the same place as ``q``: shape ``q.shape[:-1]``."""
        return self.mlp(self.features(q, d, geometry)).squeeze(-1)

    def score_candidates(
        self,
        queries: np.ndarray,
        candidates: np.ndarray,
        query_geometry: np.ndarray | None = None,
        candidate_geometry: np.ndarray | None = None,
    ) -> np.ndarray:
        """Scores (Q, K) in (0, 1) for queries (Q, D) and their candidates (Q, K, D): the
        head's probabilities, blended with the descriptor distance when ``blend_weight``
        is set (the retrieval-nearest candidate keeps its probability). A head with "sc"
        also needs the clouds' Scan Context matrices: queries (Q, R, S), candidates
        (Q, K, R, S)."""
        geometry = None
        if self.uses_geometry:
            if query_geometry is None or candidate_geometry is None:
                raise RetrievalError(
                    "this re-ranking head takes the pairs' Scan Context distances ('sc'): "
                    "give the Scan Context matrices of the queries and their candidates"
                )
            geometry = pair_geometry(np.asarray(query_geometry)[:, None], candidate_geometry)
        logits = self.candidate_logits(queries, candidates, geometry)
        if self.blend_weight > 0:
            distances = np.linalg.norm(
                np.asarray(candidates, np.float64) - np.asarray(queries, np.float64)[:, None, :],
                axis=-1,
            )
            logits = blended_scores(logits, distances, self.blend_weight)
        return 1.0 / (1.0 + np.exp(-np.clip(logits, -700.0, 700.0)))

    def candidate_logits(
        self, queries: np.ndarray, candidates: np.ndarray, geometry: np.ndarray | None = None
    ) -> np.ndarray:
        """Logits (Q, K) float64 for queries (Q, D) and their candidates (Q, K, D), with
        the pairs' (Q, K) Scan Context distances for a head with "sc"."""
        q = np.asarray(queries, dtype=np.float32)
        c = np.asarray(candidates, dtype=np.float32)
        if q.ndim != 2 or c.ndim != 3 or c.shape[0] != q.shape[0] or c.shape[2] != q.shape[1]:
            raise RetrievalError(
                f"score_candidates needs queries (Q, D) and candidates (Q, K, D), "
                f"got {q.shape} and {c.shape}"
            )
        parameter = next(self.parameters())
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                qt = torch.from_numpy(q).to(parameter.device)
                ct = torch.from_numpy(c).to(parameter.device)
                gt = None
                if geometry is not None:
                    gt = torch.from_numpy(np.asarray(geometry, np.float32)).to(parameter.device)
                logits = self(qt[:, None, :].expand_as(ct), ct, gt)
        finally:
            self.train(was_training)
        return logits.double().cpu().numpy()

    def complexity(self) -> HeadComplexity:
        """Parameters and per-pair FLOPs / MACs (see :class:`HeadComplexity`)."""
        params = sum(p.numel() for p in self.parameters())
        flops = sum(m.in_features * m.out_features for m in self.mlp if isinstance(m, nn.Linear))
        return HeadComplexity(params=int(params), flops=int(flops), macs=int(flops) // 2)

    def config_dict(self) -> dict[str, Any]:
        """The constructor arguments as plain JSON-able values."""
        return {
            "descriptor_dim": self.descriptor_dim,
            "inputs": list(self.inputs),
            "hidden": list(self.hidden),
            "blend_weight": self.blend_weight,
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> RerankHead:
        """A new (untrained) head from :meth:`config_dict` output."""
        allowed = {"descriptor_dim", "inputs", "hidden", "blend_weight"}
        unknown = sorted(set(config) - allowed)
        if unknown:
            raise RetrievalError(f"unknown re-ranking head config keys {unknown}")
        return cls(**config)

    def extra_repr(self) -> str:
        return (
            f"descriptor_dim={self.descriptor_dim}, inputs={list(self.inputs)}, "
            f"blend_weight={self.blend_weight:g}"
        )
