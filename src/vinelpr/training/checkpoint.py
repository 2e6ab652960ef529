"""Training checkpoints: a model checkpoint (:func:`vinelpr.models.save_checkpoint`) whose
``extra`` also holds the trainer's state, so ``--resume`` continues exactly.

``last.pt`` (written after every epoch) carries ``extra["trainer"]``: optimiser,
scheduler, sampler and random-number-generator states, the best validation score and
the metrics history. ``best.pt`` holds the weights of the best validated epoch with the
same ``epoch`` / ``metrics`` / ``config`` / ``input_config`` fields but no trainer state.
Both load with ``torch.load(..., weights_only=True)``; both are written atomically.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import Any

import torch

from vinelpr.errors import VinelprError
from vinelpr.models import read_checkpoint, save_checkpoint

__all__ = [
    "TRAINING_FORMAT",
    "TRAINING_VERSION",
    "TrainingCheckpointError",
    "get_rng_state",
    "load_scheduler_state",
    "read_training_checkpoint",
    "scheduler_state",
    "set_rng_state",
    "write_training_checkpoint",
]

TRAINING_FORMAT = "vinelpr-training"
TRAINING_VERSION = 1


class TrainingCheckpointError(VinelprError):
    """A training checkpoint is missing, unreadable or does not fit this run."""


def get_rng_state(device: torch.device) -> dict[str, Any]:
    """The torch random states (CPU, and the CUDA device in use)."""
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    """Restore :func:`get_rng_state`."""
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and state.get("cuda") is not None:
        torch.cuda.set_rng_state(state["cuda"], device)


def scheduler_state(scheduler: torch.optim.lr_scheduler.LRScheduler) -> dict[str, Any]:
    """The scheduler's state with plain dicts only (MultiStepLR keeps a Counter)."""
    state = dict(scheduler.state_dict())
    if isinstance(state.get("milestones"), Counter):
        state["milestones"] = {int(k): int(v) for k, v in state["milestones"].items()}
    return state


def load_scheduler_state(
    scheduler: torch.optim.lr_scheduler.LRScheduler, state: dict[str, Any]
) -> None:
    """Inverse of :func:`scheduler_state`."""
    state = dict(state)
    if isinstance(state.get("milestones"), dict):
        state["milestones"] = Counter({int(k): int(v) for k, v in state["milestones"].items()})
    scheduler.load_state_dict(state)


def write_training_checkpoint(
    path: str | os.PathLike[str], model: torch.nn.Module, extra: dict[str, Any]
) -> Path:
    """Save ``model`` with ``extra`` (plus the training format tag), atomically."""
    payload = {"format": TRAINING_FORMAT, "format_version": TRAINING_VERSION, **extra}
    return save_checkpoint(path, model, extra=payload)


def read_training_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The payload of a training checkpoint (model checkpoint fields plus ``extra``)."""
    payload = read_checkpoint(path)
    extra = payload["extra"]
    if extra.get("format") != TRAINING_FORMAT:
        raise TrainingCheckpointError(f"{path}: a model checkpoint without training state")
    if extra.get("format_version") != TRAINING_VERSION:
        raise TrainingCheckpointError(
            f"{path}: training state version {extra.get('format_version')!r}, this vinelpr "
            f"reads version {TRAINING_VERSION}"
        )
    return payload
