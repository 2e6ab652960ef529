"""The training loop: pair batches -> augmented inputs -> (multistage) gradients -> Adam.

One epoch: draw the sampler's batches; every process takes its share of each batch,
augments and quantises its clouds, computes the gradient of the loss over the whole
(gathered) batch and steps Adam; MultiStepLR steps once per epoch; the sampler may
expand its batch from the epoch's mean ``active_fraction``; rank 0 validates, keeps
the best score and tells every rank whether to stop early.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from vinelpr.errors import NonFiniteError
from vinelpr.models import batch_to, collate_inputs
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.training.augment import Augmenter
from vinelpr.training.checkpoint import (
    get_rng_state,
    load_scheduler_state,
    scheduler_state,
    set_rng_state,
)
from vinelpr.training.config import TrainConfig
from vinelpr.training.data import CloudStore, input_from_normalized
from vinelpr.training.distributed import DistContext, broadcast_flag
from vinelpr.training.masks import PairMasks
from vinelpr.training.multistage import compute_gradients
from vinelpr.training.sampler import PairBatchSampler, rank_share
from vinelpr.training.validation import ValidationResult

__all__ = ["EpochReport", "Trainer"]

Echo = Callable[[str], None]
Validator = Callable[[nn.Module], ValidationResult]


@dataclass(frozen=True)
class EpochReport:
    """What one epoch did (the row written to the metrics files)."""

    row: dict[str, Any]
    improved: bool
    stop: bool


class Trainer:
    """Owns the optimiser, scheduler, sampler and history of one model's training."""

    def __init__(
        self,
        model: nn.Module,
        loss_fn: nn.Module,
        sampler: PairBatchSampler,
        masks: PairMasks,
        store: CloudStore,
        augmenter: Augmenter,
        input_config: ModelInputConfig,
        config: TrainConfig,
        *,
        network: nn.Module | None = None,
        context: DistContext | None = None,
        validator: Validator | None = None,
        validate_every: int = 1,
        seed: int = 0,
    ) -> None:
        self.model = model
        self.network = network if network is not None else model
        self.loss_fn = loss_fn
        self.sampler = sampler
        self.masks = masks
        self.store = store
        self.augmenter = augmenter
        self.input_config = input_config
        self.config = config
        self.context = context or DistContext()
        self.validator = validator
        self.validate_every = int(validate_every)
        self.seed = int(seed)
        self.optimizer = torch.optim.Adam(
            model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.MultiStepLR(
            self.optimizer, milestones=list(config.milestones), gamma=config.gamma
        )
        self.epoch = 0  # completed epochs
        self.history: list[dict[str, Any]] = []
        self.best_value = -math.inf
        self.best_epoch = 0
        self.stale = 0

    # -- one batch ---------------------------------------------------------------------
    def _inputs(self, batch: np.ndarray, epoch: int, number: int) -> tuple[list[Any], list[int]]:
        """This rank's collated chunks of global batch ``number`` and every rank's share."""

        world = self.context.world_size
        shares = [rank_share(batch, r, world) for r in range(world)]
        sizes = [s.stop - s.start for s in shares]
        mine = shares[self.context.rank]
        clouds = [self.store.normalized(int(i)) for i in batch[mine]]
        positions = list(range(mine.start, mine.stop))
        clouds = self.augmenter.batch(clouds, epoch, number, positions)
        items = []
        for cloud, position in zip(clouds, positions, strict=True):
            key = (epoch, number, position, 1)
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=key))
            items.append(input_from_normalized(cloud, self.input_config, rng))
        if self.config.multistage:
            count = max(1, math.ceil(min(sizes) / self.config.chunk_size))
        else:
            count = 1
        parts = np.array_split(np.arange(len(items)), count)
        chunks = [
            batch_to(collate_inputs([items[i] for i in part]), self.context.device)
            for part in parts
        ]
        return chunks, sizes

    def _nonfinite(self, loss: float) -> str | None:
        """What is not finite after a backward pass (the loss, or a parameter's gradient)."""
        if not math.isfinite(loss):
            return f"the loss is {loss}"
        named = [(n, p.grad) for n, p in self.model.named_parameters() if p.grad is not None]
        if named:
            finite = torch.stack([torch.isfinite(g).all() for _, g in named])
            if not bool(finite.all()):
                first = int(torch.nonzero(~finite)[0, 0])
                return f"the gradient of {named[first][0]} holds NaN or infinity"
        return None

    def train_step(self, batch: np.ndarray, epoch: int, number: int) -> dict[str, float] | None:
        """One optimisation step on global batch ``number``; its loss statistics.

        A non-finite loss or gradient raises :class:`NonFiniteError` naming the step, or
        with ``on_nonfinite="skip"`` skips the update (``{"nonfinite": 1.0}`` is returned).
        """
        world = self.context.world_size
        if len(batch) < 2 * world:
            return None
        chunks, sizes = self._inputs(batch, epoch, number)
        positives, negatives = self.masks(batch)
        device = self.context.device
        self.optimizer.zero_grad(set_to_none=True)
        out = compute_gradients(
            self.network,
            chunks,
            self.loss_fn,
            positives.to(device),
            negatives.to(device),
            multistage=self.config.multistage,
            context=self.context,
            share_sizes=sizes,
        )
        problem = self._nonfinite(out.loss)
        if problem is not None:
            self.optimizer.zero_grad(set_to_none=True)
            if self.config.on_nonfinite == "skip":
                return {"nonfinite": 1.0}
            lr = self.optimizer.param_groups[0]["lr"]
            raise NonFiniteError(
                f"training stopped at epoch {epoch + 1}, step {number + 1}: {problem} "
                f"(lr {lr:g}); lower train.lr, or set train.on_nonfinite=skip to skip such steps"
            )
        self.optimizer.step()
        return {**out.stats, "loss": out.loss}

    # -- one epoch ---------------------------------------------------------------------
    def train_epoch(self, echo: Echo | None = None) -> dict[str, Any]:
        """Train the next epoch; return its (unvalidated) metrics row."""
        epoch = self.epoch
        plan = self.sampler.plan(epoch)
        batch_size = self.sampler.batch_size
        lr = self.optimizer.param_groups[0]["lr"]
        self.model.train()
        sums: dict[str, float] = {}
        counts: dict[str, int] = {}
        clouds = 0
        skipped = 0
        start = time.perf_counter()
        bar = _progress(len(plan.batches), epoch + 1, self.config.progress and self.context.is_main)
        for number, batch in enumerate(plan.batches):
            stats = self.train_step(batch, epoch, number)
            if stats is None:
                continue
            if "nonfinite" in stats:
                skipped += 1
                continue
            clouds += len(batch)
            for key, value in stats.items():
                if isinstance(value, (int, float)) and math.isfinite(value):
                    sums[key] = sums.get(key, 0.0) + float(value)
                    counts[key] = counts.get(key, 0) + 1
            if bar is not None:
                rate = clouds / max(time.perf_counter() - start, 1e-9)
                bar.set_postfix(loss=f"{stats['loss']:.4f}", clouds_s=f"{rate:.1f}")
                bar.update(1)
        if bar is not None:
            bar.close()
        if skipped and not clouds:
            raise NonFiniteError(
                f"epoch {epoch + 1}: all {skipped} steps had a non-finite loss or gradient "
                "and were skipped; lower train.lr"
            )
        elapsed = time.perf_counter() - start
        self.scheduler.step()
        means = {key: sums[key] / counts[key] for key in sums}
        active = means.get("active_fraction", float("nan"))
        expanded = self.sampler.update(active)
        self.epoch += 1
        row: dict[str, Any] = {
            "epoch": self.epoch,
            "lr": lr,
            "batch_size": batch_size,
            "batches": len(plan.batches),
            "clouds": clouds,
            "time_s": elapsed,
            "clouds_per_s": clouds / elapsed if elapsed > 0 else float("nan"),
            "loss": means.get("loss", float("nan")),
            "active_fraction": active,
        }
        for key in ("ap", "recall_at_1", "positives_per_query", "embedding_norm"):
            if key in means:
                row[f"train_{key}"] = means[key]
        if self.config.on_nonfinite == "skip":
            row["nonfinite_steps"] = skipped
        row["next_batch_size"] = self.sampler.batch_size
        if means.get("negatives_per_query", 1.0) == 0.0 and echo is not None:
            echo(
                "warning: no batch held a negative (every scan pair was closer than the "
                "negative radius): the loss had nothing to learn from"
            )
        if skipped and echo is not None:
            echo(f"warning: epoch {self.epoch}: skipped {skipped} steps with a non-finite loss")
        if expanded and echo is not None:
            echo(f"batch expanded to {self.sampler.batch_size} (active fraction {active:.3f})")
        return row

    # -- validation and early stopping -------------------------------------------------
    def validate(self) -> ValidationResult | None:
        """Validation on rank 0 (None elsewhere, or without a validator)."""
        if self.validator is None or not self.context.is_main:
            return None
        return self.validator(self.model)

    def initial_row(self) -> dict[str, Any] | None:
        """Epoch 0: the untrained model's validation (rank 0, when validating)."""
        result = self.validate()
        if result is None:
            return None
        return {"epoch": 0, **_validation_columns(result)}

    def finish_epoch(self, row: dict[str, Any], last: bool) -> EpochReport:
        """Validate when due, update the best score and decide on early stopping."""
        improved = False
        due = self.validator is not None and (self.epoch % self.validate_every == 0 or last)
        if due:
            result = self.validate()
            if result is not None:
                row.update(_validation_columns(result))
                value = row[f"val_{self.config.early_stop_metric}"]
                if value is not None and math.isfinite(value) and value > self.best_value:
                    self.best_value, self.best_epoch, self.stale = value, self.epoch, 0
                    improved = True
                else:
                    self.stale += 1
        elif self.validator is None:
            improved = True  # without validation, the newest epoch is the best
            self.best_epoch = self.epoch
        patience = self.config.early_stop_patience
        stop = bool(due and patience is not None and self.stale >= patience)
        stop = broadcast_flag(stop, self.context)
        improved = broadcast_flag(improved, self.context)
        self.history.append(row)
        return EpochReport(row, improved, stop)

    # -- state -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Optimiser, scheduler, sampler, RNG states, best score and history."""
        return {
            "epoch": self.epoch,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": scheduler_state(self.scheduler),
            "sampler": self.sampler.state_dict(),
            "rng": get_rng_state(self.context.device),
            "best_value": self.best_value,
            "best_epoch": self.best_epoch,
            "stale": self.stale,
            "history": list(self.history),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the model weights are loaded separately)."""
        self.epoch = int(state["epoch"])
        self.optimizer.load_state_dict(state["optimizer"])
        load_scheduler_state(self.scheduler, state["scheduler"])
        self.sampler.load_state_dict(state["sampler"])
        set_rng_state(state["rng"], self.context.device)
        self.best_value = float(state["best_value"])
        self.best_epoch = int(state["best_epoch"])
        self.stale = int(state["stale"])
        self.history = list(state["history"])


def _validation_columns(result: ValidationResult) -> dict[str, Any]:
    return {
        "val_recall_at_1": result.recall_at_1,
        "val_recall_at_1pct": result.recall_at_1pct,
        "val_queries": result.num_queries,
    }


def _progress(total: int, epoch: int, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=f"epoch {epoch}", unit="batch", leave=False, dynamic_ncols=True)
