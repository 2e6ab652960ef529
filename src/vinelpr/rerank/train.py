"""Training the re-ranking head on mined candidates (BCE, Adam; METHOD.md section 5).

Training runs for a number of optimiser steps on batches drawn from the labelled pairs.
With validation pairs (queries held out of the head's training), the validation loss is
checked every ``eval_every`` steps, training stops after ``patience`` checks without
improvement and the best weights are kept; the blend weight of
:mod:`vinelpr.rerank.blend` is then chosen on the validation queries' Recall@1.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from vinelpr.rerank.blend import blend_grid, blend_recall_at_1, choose_blend
from vinelpr.rerank.geometry import GEOMETRY_INPUT
from vinelpr.rerank.head import RerankHead, canonical_inputs
from vinelpr.rerank.metrics import roc_auc
from vinelpr.rerank.mining import DEFAULT_K, POSITIVE_RADIUS, CandidatePairs, mine_candidates
from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.index import IndexConfig
from vinelpr.retrieval.sets import DescriptorSet

if TYPE_CHECKING:
    from vinelpr.datasets.manifest import Manifest

__all__ = [
    "RerankTrainConfig",
    "RerankTrainReport",
    "pair_logits",
    "split_validation_blocks",
    "train_head",
    "train_rerank_head",
]


@dataclass(frozen=True)
class RerankTrainConfig:
    """Optimisation settings: ``steps`` Adam steps on batches of ``batch_size`` pairs,
    validation every ``eval_every`` steps, early stop after ``patience`` checks without
    a lower validation loss; ``balance`` weights positives by negatives/positives;
    ``blend``: choose the blend weight on validation (else the head's order alone), a
    weight other than retrieval's order only with ``blend_evidence`` standard deviations
    of evidence (:func:`vinelpr.rerank.blend.choose_blend`)."""

    steps: int = 3000
    batch_size: int = 1024
    lr: float = 1e-3
    weight_decay: float = 1e-4
    eval_every: int = 100
    patience: int = 5
    seed: int = 0
    balance: bool = False
    blend: bool = True
    blend_evidence: float = 1.0
    device: str = "cpu"
    progress: bool = True

    def __post_init__(self) -> None:
        if (
            self.steps < 1
            or self.batch_size < 1
            or self.eval_every < 1
            or self.patience < 1
            or not 0 < self.lr <= 1
            or not 0 <= self.weight_decay < 1
            or not self.blend_evidence >= 0
        ):
            raise RetrievalError(
                "re-ranking training needs steps, batch_size, eval_every and patience >= 1, "
                f"0 < lr <= 1 and 0 <= weight_decay < 1, got {self.steps}, {self.batch_size}, "
                f"{self.eval_every}, {self.patience}, {self.lr}, {self.weight_decay}"
            )


@dataclass
class RerankTrainReport:
    """What training did: class balance, losses per check, AUCs, the chosen blend."""

    class_balance: dict[str, Any]
    pos_weight: float
    validation_balance: dict[str, Any] | None = None
    steps: list[int] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    validation_losses: list[float] = field(default_factory=list)
    steps_run: int = 0
    best_step: int = 0
    train_auc: float = float("nan")
    train_accuracy: float = float("nan")
    validation_auc: float = float("nan")
    blend_weight: float = 0.0
    blend_table: list[tuple[float, float]] = field(default_factory=list)
    validation_recall_retrieval: float = float("nan")
    validation_recall_head: float = float("nan")
    validation_recall_blend: float = float("nan")
    seconds: float = 0.0
    config: dict[str, Any] = field(default_factory=dict)
    validation_source: str = "none"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (NaN written as None)."""

        def clean(value: Any) -> Any:
            if isinstance(value, float) and not np.isfinite(value):
                return None
            if isinstance(value, dict):
                return {k: clean(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [clean(v) for v in value]
            return value

        return clean(asdict(self))

    def summary(self) -> str:
        """One line for the console."""
        balance = self.class_balance
        text = (
            f"{balance['pairs']} pairs ({balance['positives']} positive, "
            f"{balance['negatives']} negative, {balance['skipped_between_radii']} skipped "
            f"between radii); {self.steps_run} steps (best {self.best_step}), final loss "
            f"{self.losses[-1]:.4f}, training AUC {self.train_auc:.4f}"
        )
        if self.validation_balance is not None:
            text += (
                f"; validation AUC {self.validation_auc:.4f}, R@1 retrieval "
                f"{self.validation_recall_retrieval:.2f} / head "
                f"{self.validation_recall_head:.2f} / blend {self.validation_recall_blend:.2f} "
                f"(blend weight {self.blend_weight:.4g})"
            )
        return text


def _new_head(dim: int, inputs: Sequence[str], seed: int) -> RerankHead:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return RerankHead(descriptor_dim=dim, inputs=inputs)


def _check_pairs(pairs: CandidatePairs, what: str) -> None:
    if len(pairs) == 0:
        raise RetrievalError(f"no labelled {what} candidate pairs for the re-ranking head")
    if pairs.query.max() >= len(pairs.query_descriptors) or pairs.candidate.max() >= len(
        pairs.database_descriptors
    ):
        raise RetrievalError(f"{what} candidate indices do not belong to their descriptors")


def _check_geometry(head: RerankHead, pairs: CandidatePairs, what: str) -> None:
    if head.uses_geometry and pairs.geometry is None:
        raise RetrievalError(
            f"the re-ranking head takes the pairs' Scan Context distances ('sc'), but the "
            f"{what} pairs were mined without Scan Context matrices"
        )


class _PairTensors:
    """The pairs' descriptors and labels on the training device."""

    def __init__(self, pairs: CandidatePairs, device: torch.device) -> None:
        self.queries = torch.from_numpy(np.ascontiguousarray(pairs.query_descriptors)).to(device)
        self.database = torch.from_numpy(np.ascontiguousarray(pairs.database_descriptors)).to(
            device
        )
        self.query = torch.from_numpy(pairs.query).to(device)
        self.candidate = torch.from_numpy(pairs.candidate).to(device)
        self.labels = torch.from_numpy(pairs.label).to(device)
        self.geometry = None
        if pairs.geometry is not None:
            self.geometry = torch.from_numpy(np.asarray(pairs.geometry, np.float32)).to(device)

    def logits(self, head: RerankHead, rows: torch.Tensor) -> torch.Tensor:
        geometry = None if self.geometry is None else self.geometry[rows]
        return head(self.queries[self.query[rows]], self.database[self.candidate[rows]], geometry)

    def predict(self, head: RerankHead, batch: int) -> np.ndarray:
        out = []
        head.eval()
        with torch.no_grad():
            for lo in range(0, len(self.labels), batch):
                rows = torch.arange(
                    lo, min(lo + batch, len(self.labels)), device=self.labels.device
                )
                out.append(self.logits(head, rows).double().cpu().numpy())
        return np.concatenate(out) if out else np.zeros(0)


def pair_logits(
    head: RerankHead, pairs: CandidatePairs, batch_size: int = 1024, device: str = "cpu"
) -> np.ndarray:
    """The head's logit (float64) for every pair of ``pairs``, in batches."""
    _check_geometry(head, pairs, "scored")
    return _PairTensors(pairs, torch.device(device)).predict(head.to(device), batch_size)


def _bce(logits: np.ndarray, labels: np.ndarray, pos_weight: float) -> float:
    log_p = -np.logaddexp(0.0, -logits)
    log_not_p = -np.logaddexp(0.0, logits)
    return float(-(pos_weight * labels * log_p + (1.0 - labels) * log_not_p).mean())


def train_head(
    candidates: CandidatePairs,
    inputs: Sequence[str] = ("q", "d"),
    config: RerankTrainConfig | None = None,
    head: RerankHead | None = None,
    validation: CandidatePairs | None = None,
) -> tuple[RerankHead, RerankTrainReport]:
    """Fit a head (new, seeded, unless ``head`` is given) on labelled candidate pairs;
    with ``validation`` pairs, stop early on their loss and choose the blend weight on
    their Recall@1. Returns the head in eval mode and the training report."""
    cfg = config or RerankTrainConfig()
    _check_pairs(candidates, "training")
    if candidates.positives == 0 or candidates.negatives == 0:
        raise RetrievalError(
            f"re-ranking training needs both classes, got {candidates.positives} positive and "
            f"{candidates.negatives} negative pairs"
        )
    if validation is not None:
        _check_pairs(validation, "validation")
    from tqdm.auto import tqdm

    device = torch.device(cfg.device)
    dim = candidates.query_descriptors.shape[1]
    model = head if head is not None else _new_head(dim, inputs, cfg.seed)
    model = model.to(device)
    _check_geometry(model, candidates, "training")
    if validation is not None:
        _check_geometry(model, validation, "validation")
    train = _PairTensors(candidates, device)
    val = _PairTensors(validation, device) if validation is not None else None
    pos_weight = candidates.negatives / candidates.positives if cfg.balance else 1.0
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight, device=device))
    optimiser = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    generator = torch.Generator().manual_seed(cfg.seed)
    report = RerankTrainReport(
        class_balance=candidates.class_balance(),
        pos_weight=float(pos_weight),
        validation_balance=None if validation is None else validation.class_balance(),
        config=asdict(cfg),
    )
    start = time.perf_counter()
    best_state = copy.deepcopy(model.state_dict())
    best_loss, stale, running, counted = float("inf"), 0, 0.0, 0
    bar = tqdm(
        range(1, cfg.steps + 1), desc="re-ranking head", unit="step", disable=not cfg.progress
    )
    for step in bar:
        model.train()
        rows = torch.randint(len(candidates), (cfg.batch_size,), generator=generator).to(device)
        loss = loss_fn(train.logits(model, rows), train.labels[rows])
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        value = float(loss.detach())
        if not np.isfinite(value):
            raise RetrievalError(f"re-ranking training: non-finite loss at step {step}")
        running, counted = running + value, counted + 1
        report.steps_run = step
        if step % cfg.eval_every and step != cfg.steps:
            continue
        report.steps.append(step)
        report.losses.append(running / counted)
        running, counted = 0.0, 0
        if val is None:
            best_state, report.best_step = copy.deepcopy(model.state_dict()), step
            continue
        val_loss = _bce(val.predict(model, cfg.batch_size), validation.label, pos_weight)
        report.validation_losses.append(val_loss)
        bar.set_postfix(loss=f"{report.losses[-1]:.4f}", val=f"{val_loss:.4f}")
        if val_loss < best_loss - 1e-6:
            best_loss, stale, report.best_step = val_loss, 0, step
            best_state = copy.deepcopy(model.state_dict())
        else:
            stale += 1
            if stale >= cfg.patience:
                break
    bar.close()
    model.load_state_dict(best_state)
    logits = train.predict(model, cfg.batch_size)
    report.train_auc = roc_auc(logits, candidates.label)
    report.train_accuracy = float(((logits > 0) == (candidates.label > 0.5)).mean())
    if validation is not None and val is not None:
        val_logits = val.predict(model, cfg.batch_size)
        report.validation_auc = roc_auc(val_logits, validation.label)
        report.validation_recall_retrieval = blend_recall_at_1(
            validation, -validation.distance, 0.0
        )
        report.validation_recall_head = blend_recall_at_1(validation, val_logits, 0.0)
        if cfg.blend:
            beta, table = choose_blend(validation, val_logits, min_evidence=cfg.blend_evidence)
            report.blend_weight, report.blend_table = beta, table
        report.validation_recall_blend = blend_recall_at_1(
            validation, val_logits, report.blend_weight
        )
    elif cfg.blend:
        # no validation evidence for the head: keep retrieval's order (the largest weight)
        report.blend_weight = float(blend_grid(candidates, logits)[-1])
    model.blend_weight = float(report.blend_weight)
    report.seconds = time.perf_counter() - start
    model.eval()
    model.training_info = report.to_dict()
    return model, report


def train_rerank_head(
    manifest: Manifest,
    descriptors: np.ndarray,
    queries: Manifest | None = None,
    database: Manifest | None = None,
    validation: Manifest | None = None,
    *,
    inputs: Sequence[str] = ("q", "d"),
    k: int = DEFAULT_K,
    positive_radius: float = POSITIVE_RADIUS,
    negative_radius: float | None = None,
    across_campaigns: bool = False,
    config: RerankTrainConfig | None = None,
    index: IndexConfig | str | None = None,
    geometry: np.ndarray | None = None,
) -> tuple[RerankHead, RerankTrainReport]:
    """Mine candidates and train a head on them.

    ``descriptors[i]`` (and, for a head with "sc", the Scan Context matrix
    ``geometry[i]``) belongs to ``manifest`` row ``i``. The training ``queries``
    (default: all of ``manifest``) and the ``validation`` queries (optional, for early
    stopping and the blend weight) retrieve from ``database`` (default: all of
    ``manifest``), each from the other runs of its campaign. The head records the scan
    keys of both query sets, so that evaluation refuses test queries it has seen.
    """
    uses_geometry = GEOMETRY_INPUT in canonical_inputs(inputs)
    if uses_geometry and geometry is None:
        raise RetrievalError(
            "a re-ranking head with 'sc' needs the scans' Scan Context matrices (geometry)"
        )
    if not uses_geometry:
        geometry = None  # the pairs' Scan Context distances would go unused
    base = DescriptorSet.from_manifest(manifest, descriptors, database, geometry)
    train = DescriptorSet.from_manifest(manifest, descriptors, queries, geometry)
    mine = dict(
        k=k,
        positive_radius=positive_radius,
        negative_radius=negative_radius,
        index=index,
        across_campaigns=across_campaigns,
    )
    keys = [train.keys]
    source = "given"
    if validation is not None and len(validation):
        held = DescriptorSet.from_manifest(manifest, descriptors, validation, geometry)
    else:
        train, held = split_validation_blocks(train)
        source = (
            f"{len(held)} of the training queries (every {VALIDATION_EVERY}th block of "
            f"{VALIDATION_BLOCK} consecutive scans of a run)"
        )
    candidates = mine_candidates(train, base, **mine)
    val_pairs = None
    if len(held):
        val_pairs = mine_candidates(held, base, **mine)
        keys.append(held.keys)
    else:
        source = "none"
    head, report = train_head(candidates, inputs, config, validation=val_pairs)
    report.validation_source = source
    head.training_info = report.to_dict()
    head.training_query_keys = np.unique(np.concatenate(keys))
    return head, report


#: Without validation queries, every VALIDATION_EVERY-th block of VALIDATION_BLOCK
#: consecutive training queries of a run validates (blocks keep neighbours together).
VALIDATION_BLOCK = 20
VALIDATION_EVERY = 5


def split_validation_blocks(queries: DescriptorSet) -> tuple[DescriptorSet, DescriptorSet]:
    """Split ``queries`` into (training, validation): within each run, in time order,
    block ``b`` of :data:`VALIDATION_BLOCK` consecutive queries validates when
    ``b % VALIDATION_EVERY == VALIDATION_EVERY // 2``. Runs shorter than that many
    blocks give nothing; fewer than one validation block in all gives an empty set."""
    held = np.zeros(len(queries), dtype=bool)
    for run in np.unique(queries.runs).tolist():
        rows = np.flatnonzero(queries.runs == run)
        rows = rows[np.argsort(queries.timestamps[rows], kind="stable")]
        block = np.arange(len(rows)) // VALIDATION_BLOCK
        held[rows[block % VALIDATION_EVERY == VALIDATION_EVERY // 2]] = True
    return queries.select(~held), queries.select(held)
