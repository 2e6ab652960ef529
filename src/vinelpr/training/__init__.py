"""vinelpr.training: train a place-recognition backbone (METHOD.md section 4).

- :mod:`~vinelpr.training.config`: typed sections (model, selection, train, loss,
  augment, validation) of :class:`TrainingRunConfig`;
- :class:`PairBatchSampler` (anchor + positive pairs, batch expansion),
  :class:`PairMasks`, :class:`Augmenter`;
- :func:`compute_gradients`: single pass or multistage backpropagation, distributed;
- :mod:`~vinelpr.training.runs`: a trained run as a service (load it, read its scans,
  describe them with a cache, train its re-ranking head); imported on its own, not
  by this package, so ``import vinelpr.training`` stays as light as it was;
- :class:`Trainer` and :func:`run_training` (checkpoints, resume, metrics)::

      from vinelpr.config import load_config
      from vinelpr.training import TrainingRunConfig, run_training

      config = load_config("configs/minkunext_vine_livox.yaml", schema=TrainingRunConfig)
      run_dir = run_training(config)
"""

from __future__ import annotations

from vinelpr.config import load_config
from vinelpr.training.augment import Augmenter
from vinelpr.training.checkpoint import (
    TrainingCheckpointError,
    read_training_checkpoint,
    write_training_checkpoint,
)
from vinelpr.training.config import (
    AugmentConfig,
    LossConfig,
    ModelSection,
    SelectionConfig,
    TrainConfig,
    TrainingRunConfig,
    ValidationConfig,
)
from vinelpr.training.data import CloudStore, TrainingData, prepare_data
from vinelpr.training.distributed import DistContext, init_distributed
from vinelpr.training.masks import PairMasks
from vinelpr.training.multistage import StepOutput, compute_gradients
from vinelpr.training.runner import (
    build_training_loss,
    build_training_model,
    run_training,
    training_input_config,
)
from vinelpr.training.sampler import EpochPlan, PairBatchSampler, SamplerError, rank_share
from vinelpr.training.trainer import Trainer
from vinelpr.training.validation import ValidationResult, describe_inputs, validation_recall

__all__ = [
    "AugmentConfig",
    "Augmenter",
    "CloudStore",
    "DistContext",
    "EpochPlan",
    "LossConfig",
    "ModelSection",
    "PairBatchSampler",
    "PairMasks",
    "SamplerError",
    "SelectionConfig",
    "StepOutput",
    "TrainConfig",
    "Trainer",
    "TrainingCheckpointError",
    "TrainingData",
    "TrainingRunConfig",
    "ValidationConfig",
    "ValidationResult",
    "build_training_loss",
    "build_training_model",
    "compute_gradients",
    "describe_inputs",
    "init_distributed",
    "load_training_config",
    "prepare_data",
    "rank_share",
    "read_training_checkpoint",
    "run_training",
    "training_input_config",
    "validation_recall",
    "write_training_checkpoint",
]


def load_training_config(path: str | None = None, overrides: tuple[str, ...] | list[str] = ()):
    """:func:`vinelpr.config.load_config` with the :class:`TrainingRunConfig` schema."""
    return load_config(path, overrides, schema=TrainingRunConfig)
