"""Training the re-ranking head on mined candidates (BCE, Adam; METHOD.md section 5)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from vinelpr.rerank.head import RerankHead
from vinelpr.rerank.metrics import roc_auc
from vinelpr.rerank.mining import (
    DEFAULT_K,
    NEGATIVE_RADIUS,
    POSITIVE_RADIUS,
    CandidatePairs,
    mine_candidates,
)
from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import IndexConfig
from vinelpr.retrieval.sets import DescriptorSet

if TYPE_CHECKING:
    from vinelpr.datasets.manifest import Manifest

__all__ = ["RerankTrainConfig", "RerankTrainReport", "train_head", "train_rerank_head"]


@dataclass(frozen=True)
class RerankTrainConfig:
    """Optimisation settings; ``balance`` weights positives by negatives/positives."""

    epochs: int = 25
    batch_size: int = 1024
    lr: float = 1e-3
    seed: int = 0
    balance: bool = False
    device: str = "cpu"
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not 0 < self.lr <= 1:
            raise RetrievalError(
                f"re-ranking training needs epochs >= 1, batch_size >= 1 and 0 < lr <= 1, got "
                f"{self.epochs}, {self.batch_size}, {self.lr}"
            )


@dataclass
class RerankTrainReport:
    """What training did: class balance, loss per epoch, training AUC and accuracy."""

    class_balance: dict[str, Any]
    pos_weight: float
    losses: list[float] = field(default_factory=list)
    train_auc: float = float("nan")
    train_accuracy: float = float("nan")
    seconds: float = 0.0
    config: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (NaN written as None)."""
        out = asdict(self)
        for name in ("train_auc", "train_accuracy"):
            out[name] = out[name] if np.isfinite(out[name]) else None
        out["losses"] = [v if np.isfinite(v) else None for v in self.losses]
        out["class_balance"] = {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in self.class_balance.items()
        }
        return out

    def summary(self) -> str:
        """One line for the console."""
        balance = self.class_balance
        return (
            f"{balance['pairs']} pairs ({balance['positives']} positive, "
            f"{balance['negatives']} negative, {balance['skipped_between_radii']} skipped "
            f"between radii); final loss {self.losses[-1]:.4f}, training AUC "
            f"{self.train_auc:.4f}, accuracy {self.train_accuracy:.4f}"
        )


def _new_head(dim: int, inputs: Sequence[str], seed: int) -> RerankHead:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return RerankHead(descriptor_dim=dim, inputs=inputs)


def _predict(
    head: RerankHead, descriptors: torch.Tensor, pairs: CandidatePairs, batch: int
) -> np.ndarray:
    out = []
    head.eval()
    query = torch.from_numpy(pairs.query).to(descriptors.device)
    candidate = torch.from_numpy(pairs.candidate).to(descriptors.device)
    with torch.no_grad():
        for lo in range(0, len(pairs), batch):
            q = descriptors[query[lo : lo + batch]]
            d = descriptors[candidate[lo : lo + batch]]
            out.append(head(q, d).cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def train_head(
    candidates: CandidatePairs,
    train: DescriptorSet,
    inputs: Sequence[str] = ("q", "d"),
    config: RerankTrainConfig | None = None,
    head: RerankHead | None = None,
) -> tuple[RerankHead, RerankTrainReport]:
    """Fit a head (new, seeded, unless ``head`` is given) on labelled candidate pairs of
    ``train``; returns the head in eval mode and the training report."""
    cfg = config or RerankTrainConfig()
    if len(candidates) == 0:
        raise RetrievalError("no labelled candidate pairs to train the re-ranking head on")
    if candidates.positives == 0 or candidates.negatives == 0:
        raise RetrievalError(
            f"re-ranking training needs both classes, got {candidates.positives} positive and "
            f"{candidates.negatives} negative pairs"
        )
    if max(candidates.query.max(), candidates.candidate.max()) >= len(train):
        raise RetrievalError("candidate indices do not belong to the given training set")
    from tqdm.auto import tqdm

    device = torch.device(cfg.device)
    model = head if head is not None else _new_head(train.dim, inputs, cfg.seed)
    model = model.to(device)
    descriptors = torch.from_numpy(train.descriptors).to(device)
    query = torch.from_numpy(candidates.query).to(device)
    candidate = torch.from_numpy(candidates.candidate).to(device)
    labels = torch.from_numpy(candidates.label).to(device)
    pos_weight = candidates.negatives / candidates.positives if cfg.balance else 1.0
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight, device=device))
    optimiser = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    generator = torch.Generator().manual_seed(cfg.seed)
    report = RerankTrainReport(
        class_balance=candidates.class_balance(), pos_weight=float(pos_weight), config=asdict(cfg)
    )
    start = time.perf_counter()
    bar = tqdm(range(cfg.epochs), desc="re-ranking head", unit="epoch", disable=not cfg.progress)
    for _epoch in bar:
        model.train()
        order = torch.randperm(len(candidates), generator=generator).to(device)
        total = 0.0
        for lo in range(0, len(order), cfg.batch_size):
            rows = order[lo : lo + cfg.batch_size]
            logits = model(descriptors[query[rows]], descriptors[candidate[rows]])
            loss = loss_fn(logits, labels[rows])
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(rows)
        report.losses.append(total / len(order))
        bar.set_postfix(loss=f"{report.losses[-1]:.4f}")
    bar.close()
    logits = _predict(model, descriptors, candidates, cfg.batch_size)
    report.train_auc = roc_auc(logits, candidates.label)
    report.train_accuracy = float(((logits > 0) == (candidates.label > 0.5)).mean())
    report.seconds = time.perf_counter() - start
    model.eval()
    model.training_info = report.to_dict()
    return model, report


def train_rerank_head(
    manifest: Manifest,
    descriptors: np.ndarray,
    train_manifest: Manifest | None = None,
    *,
    inputs: Sequence[str] = ("q", "d"),
    k: int = DEFAULT_K,
    positive_radius: float = POSITIVE_RADIUS,
    negative_radius: float = NEGATIVE_RADIUS,
    config: RerankTrainConfig | None = None,
    index: IndexConfig | str | None = None,
) -> tuple[RerankHead, RerankTrainReport]:
    """Mine candidates among the training scans and train a head on them.

    ``descriptors[i]`` belongs to ``manifest`` row ``i``; ``train_manifest`` (default: all
    of ``manifest``) selects the training scans, e.g. ``tempo_vine_train(manifest)``. The
    head records the scan keys it was trained on, so that evaluation refuses test
    queries it has seen.
    """
    train = DescriptorSet.from_manifest(manifest, descriptors, train_manifest)
    candidates = mine_candidates(train, k, positive_radius, negative_radius, index)
    head, report = train_head(candidates, train, inputs, config)
    head.training_query_keys = np.unique(train.keys)
    return head, report
