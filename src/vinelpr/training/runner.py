"""``run_training``: everything ``vinelpr train`` does, from a configuration to a run folder.

The run folder ``runs/<name>/`` receives ``config.yaml`` (the resolved configuration),
``metrics.csv`` / ``metrics.json`` (one row per epoch; row 0 is the untrained model's
validation), ``last.pt`` (every epoch, with the trainer state), ``best.pt`` (the best
validated epoch) and, when TensorBoard is installed, ``tensorboard/``. Under torchrun,
only rank 0 writes.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch
from torch import nn

from vinelpr.config import PreprocessConfig, config_to_dict, save_config
from vinelpr.errors import ConfigError
from vinelpr.locking import lock_folder
from vinelpr.losses import build_loss
from vinelpr.models import build_model
from vinelpr.models.describe import DescriptorSpec
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.training.augment import Augmenter
from vinelpr.training.checkpoint import (
    TrainingCheckpointError,
    read_training_checkpoint,
    write_training_checkpoint,
)
from vinelpr.training.config import LossConfig, TrainingRunConfig
from vinelpr.training.data import (
    CloudStore,
    TrainingData,
    cache_root,
    follow_layout,
    load_configured_dataset,
    prepare_data,
)
from vinelpr.training.distributed import DistContext, init_distributed, shutdown_distributed
from vinelpr.training.logbook import MetricsLog
from vinelpr.training.masks import PairMasks
from vinelpr.training.sampler import PairBatchSampler
from vinelpr.training.trainer import Trainer
from vinelpr.training.validation import describe_inputs, validation_recall
from vinelpr.utils import set_num_threads

__all__ = [
    "RESUMABLE_CHANGES",
    "build_training_loss",
    "build_training_model",
    "descriptor_spec",
    "run_training",
    "training_input_config",
]

Echo = Callable[[str], None]

#: Configuration keys that may differ between a run and its resumption.
RESUMABLE_CHANGES: frozenset[str] = frozenset(
    {
        "train.epochs",
        "train.early_stop_patience",
        "train.device",
        "train.progress",
        "train.tensorboard",
        "train.cache_dir",
        "train.use_cache",
        "run.threads",
        "run.runs_dir",
        "validation.batch_size",
    }
)


def build_training_model(config: TrainingRunConfig) -> nn.Module:
    """The configured backbone (initialised from ``run.seed``)."""

    torch.manual_seed(config.run.seed)
    try:
        return build_model(config.model.name, **config.model.options)
    except ConfigError as exc:
        raise ConfigError(f"model.options: {exc}") from None


def training_input_config(model: nn.Module, preprocess: PreprocessConfig) -> ModelInputConfig:
    """The model's input kind with the run's ``preprocess`` section; the input feature
    (intensity, range) must agree with the model's ``input_feature``."""
    base: ModelInputConfig = model.input_config()  # type: ignore[operator]
    wanted = (base.cloud.use_intensity, base.cloud.use_range)
    if wanted != (preprocess.use_intensity, preprocess.use_range):
        feature = {(True, False): "intensity", (False, True): "range"}.get(wanted, "ones")
        raise ConfigError(
            f"preprocess.use_intensity={preprocess.use_intensity} and preprocess.use_range="
            f"{preprocess.use_range} disagree with the model's input_feature={feature!r} "
            "(model.options.input_feature); set them together"
        )
    return base.model_copy(update={"cloud": preprocess})


def descriptor_spec(config: LossConfig) -> DescriptorSpec:
    """The descriptor the loss trains: L2-normalised when the loss normalises (Matryoshka
    prefixes or ``loss.normalize``), the full length (the longest prefix)."""
    return DescriptorSpec(normalize=config.matryoshka.enabled or config.normalize)


def build_training_loss(config: LossConfig, descriptor_dim: int) -> nn.Module:
    """The configured loss; Matryoshka prefixes must fit the descriptor."""

    if config.matryoshka.enabled:
        dims, weights = config.matryoshka.dims, config.matryoshka.weights
        if max(dims) > descriptor_dim:
            raise ConfigError(
                f"loss.matryoshka.dims {dims} exceed the model's {descriptor_dim}-d descriptor"
            )
        return build_loss(config.name, config.options(), (dims, weights))
    if config.normalize:  # one L2-normalised prefix: the whole descriptor
        return build_loss(config.name, config.options(), ([descriptor_dim], [1.0]))
    return build_loss(config.name, config.options())


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value and key != "options":
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _check_resumable(saved: dict[str, Any], current: dict[str, Any], path: Path) -> None:
    old, new = _flatten(saved), _flatten(current)
    changed = sorted(
        key
        for key in set(old) | set(new)
        if old.get(key) != new.get(key) and key not in RESUMABLE_CHANGES
    )
    if changed:
        raise ConfigError(
            f"cannot resume {path}: configuration differs in {', '.join(changed)} "
            f"(only {', '.join(sorted(RESUMABLE_CHANGES))} may change)"
        )


def _validator(
    data: TrainingData, config: TrainingRunConfig, input_config: ModelInputConfig, device: Any
) -> Callable[[nn.Module], Any] | None:
    if data.validation is None:
        return None
    store = CloudStore(data.validation.path.tolist(), input_config, cache_root(config))
    val = config.validation

    spec = descriptor_spec(config.loss)

    def validate(model: nn.Module) -> Any:
        descriptors = describe_inputs(model, store.model_input, len(store), val.batch_size, device)
        return validation_recall(spec.apply(descriptors), data.validation, radius=val.radius)

    return validate


def _wrap(model: nn.Module, context: DistContext) -> nn.Module:
    if not context.enabled:
        return model
    from torch.nn.parallel import DistributedDataParallel

    ids = [context.device.index] if context.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids)


def _prepare_run_dir(run_dir: Path, resume: bool) -> None:
    last = run_dir / "last.pt"
    if resume and not last.is_file():
        raise TrainingCheckpointError(f"cannot resume: {last} does not exist")
    if not resume and last.is_file():
        raise ConfigError(
            f"{run_dir} already holds a training run; pass --resume to continue it or choose "
            f"another run.name"
        )
    run_dir.mkdir(parents=True, exist_ok=True)


def run_training(
    config: TrainingRunConfig, resume: bool = False, echo: Echo = print, force: bool = False
) -> Path:
    """Train the configured backbone and return the run folder.

    With ``resume``, ``<run>/last.pt`` restores the model, optimiser, scheduler,
    sampler and RNG states and training continues with the next epoch (up to
    ``train.epochs``); the configuration must match the saved one except for
    :data:`RESUMABLE_CHANGES`. The run folder is locked while training (see
    :mod:`vinelpr.locking`); ``force`` breaks a stale lock left by a dead process.
    """
    context = init_distributed(config.train.device)
    finished = False
    try:
        run = _run(config, resume, echo if context.is_main else _silent, context, force)
        finished = True
        return run
    finally:
        shutdown_distributed(context, wait_for_peers=finished)


def _silent(_: str) -> None:
    return None


def _run(
    config: TrainingRunConfig, resume: bool, echo: Echo, context: DistContext, force: bool
) -> Path:
    set_num_threads(config.run.threads)
    run_dir = config.run.run_dir
    model = build_training_model(config)
    input_config = training_input_config(model, config.preprocess)
    loss_fn = build_training_loss(config.loss, model.descriptor_dim)
    manifest = load_configured_dataset(config)
    config = follow_layout(config, manifest)  # the selection defaults follow the data
    data = prepare_data(config, manifest)  # a bad configuration fails before the run folder exists
    lock = lock_folder(run_dir, "run", force=force) if context.is_main else nullcontext()
    with lock:
        return _train(config, resume, echo, context, force, model, input_config, loss_fn, data)


def _train(
    config: TrainingRunConfig,
    resume: bool,
    echo: Echo,
    context: DistContext,
    force: bool,
    model: nn.Module,
    input_config: ModelInputConfig,
    loss_fn: nn.Module,
    data: TrainingData,
) -> Path:
    run_dir = config.run.run_dir
    if context.is_main:
        _prepare_run_dir(run_dir, resume)
    context.barrier()
    payload = read_training_checkpoint(run_dir / "last.pt") if resume else None
    if payload is not None:
        _check_resumable(payload["extra"]["config"], config_to_dict(config), run_dir / "last.pt")
    if context.is_main:
        save_config(config, run_dir / "config.yaml")
    for note in data.notes:
        echo(note)
    train = config.train
    sampler = PairBatchSampler(
        data.pairs.positives,
        train.batch_size,
        batch_size_limit=train.batch_size_limit,
        expansion_rate=train.batch_expansion_rate,
        expansion_threshold=train.batch_expansion_threshold,
        max_batches=train.max_batches_per_epoch,
        seed=config.run.seed,
    )
    if payload is not None:
        model.load_state_dict(payload["state_dict"])
    model.to(context.device)
    trainer = Trainer(
        model,
        loss_fn,
        sampler,
        PairMasks(data.pairs),
        CloudStore(data.train.path.tolist(), input_config, cache_root(config), force=force),
        Augmenter(config.augment, seed=config.run.seed),
        input_config,
        train,
        network=_wrap(model, context),
        context=context,
        validator=_validator(data, config, input_config, context.device),
        validate_every=config.validation.every,
        seed=config.run.seed,
    )
    if payload is not None:
        trainer.load_state_dict(payload["extra"]["trainer"])
        echo(f"resumed {run_dir} after epoch {trainer.epoch}")
    echo(
        f"training {config.model.name} ({model.num_parameters():,} parameters) on "
        f"{context.device} x {context.world_size}, {len(data.train)} scans"
    )
    log = (
        MetricsLog(run_dir, config.train.tensorboard, metric=train.early_stop_metric)
        if context.is_main
        else None
    )
    extra_common = {
        "config": config_to_dict(config),
        "input_config": input_config.model_dump(mode="json"),
        "descriptor": descriptor_spec(config.loss).to_dict(),
        "validation_zones": data.validation_zones(),
        "sensor": config.selection.sensor,
    }
    try:
        if trainer.epoch == 0 and not trainer.history:
            initial = trainer.initial_row()
            if initial is not None:
                trainer.history.append(initial)
                echo(_describe_row(initial))
        while trainer.epoch < train.epochs:
            row = trainer.train_epoch(echo)
            report = trainer.finish_epoch(row, last=trainer.epoch == train.epochs)
            if context.is_main:
                common = {**extra_common, "epoch": trainer.epoch, "metrics": row}
                if report.improved:
                    write_training_checkpoint(run_dir / "best.pt", model, common)
                write_training_checkpoint(
                    run_dir / "last.pt", model, {**common, "trainer": trainer.state_dict()}
                )
                assert log is not None
                log.write(trainer.history)
            echo(_describe_row(row))
            context.barrier()
            if report.stop:
                echo(
                    f"early stop: no better validation {train.early_stop_metric} for "
                    f"{trainer.stale} validations (best epoch {trainer.best_epoch})"
                )
                break
    finally:
        if log is not None:
            log.close()
    echo(f"run folder: {run_dir} (best epoch {trainer.best_epoch})")
    return run_dir


def _describe_row(row: dict[str, Any]) -> str:
    parts = [f"epoch {row['epoch']}"]
    for key, fmt in (
        ("loss", ".4f"),
        ("active_fraction", ".3f"),
        ("batch_size", "d"),
        ("clouds_per_s", ".1f"),
        ("val_recall_at_1", ".2f"),
        ("val_recall_at_1pct", ".2f"),
    ):
        value = row.get(key)
        if value is not None:
            parts.append(f"{key} {value:{fmt}}")
    return ", ".join(parts)
