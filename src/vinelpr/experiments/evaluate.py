"""Evaluate a trained run and train its re-ranking head: the glue behind
``vinelpr evaluate`` and ``vinelpr rerank train``.

A *run* is a folder written by ``vinelpr train`` (``config.yaml``, ``best.pt``,
``last.pt``); a checkpoint file inside it may be given instead. The dataset, sensor
and resampling come from the run's configuration unless overridden, so a model is
evaluated on the same kind of scans it was trained on.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.errors import ConfigError
from vinelpr.utils import atomic_path, atomic_write_text

__all__ = [
    "PROTOCOLS",
    "LoadedRun",
    "describe_cached",
    "evaluate_run",
    "evaluation_pairs",
    "load_run",
    "load_scans",
    "train_run_rerank_head",
]

PROTOCOLS = ("tempo_vine", "zones")
Echo = Callable[[str], None]


@dataclass
class LoadedRun:
    """A trained run: its folder, resolved configuration, checkpoint and describer."""

    run_dir: Path
    checkpoint: Path
    config: object  # vinelpr.training.TrainingRunConfig
    describer: object  # vinelpr.models.ModelDescriber


def load_run(run_or_checkpoint: str | Path, device: str = "cpu") -> LoadedRun:
    """Load ``best.pt`` (else ``last.pt``) of a run folder, or the checkpoint given."""
    from vinelpr.config import load_config
    from vinelpr.models import ModelDescriber, load_checkpoint
    from vinelpr.preprocess.backbone import ModelInputConfig
    from vinelpr.training import TrainingRunConfig

    path = Path(run_or_checkpoint)
    if path.is_dir():
        run_dir = path
        candidates = [path / "best.pt", path / "last.pt"]
        checkpoint = next((c for c in candidates if c.is_file()), None)
        if checkpoint is None:
            raise ConfigError(f"{path}: no best.pt or last.pt (is it a `vinelpr train` run?)")
    elif path.is_file():
        run_dir, checkpoint = path.parent, path
    else:
        raise ConfigError(f"run or checkpoint not found: {path}")
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        raise ConfigError(f"{run_dir}: no config.yaml beside the checkpoint")
    config = load_config(config_file, schema=TrainingRunConfig)
    model, payload = load_checkpoint(checkpoint, map_location=device)
    stored = payload.get("extra", {}).get("input_config")
    input_config = ModelInputConfig.model_validate(stored) if stored else None
    describer = ModelDescriber(model, input_config, device=device)
    return LoadedRun(run_dir, checkpoint, config, describer)


def load_scans(config: object, data_root: Path | None = None, sensor: str | None = None):
    """The run's scans for evaluation: dataset, sensor and 1 m resampling as in training."""
    from vinelpr.datasets import resample_by_distance
    from vinelpr.training.data import load_configured_dataset

    if data_root is not None:
        config = config.model_copy(  # type: ignore[attr-defined]
            update={"data": config.data.model_copy(update={"root": data_root})}  # type: ignore[attr-defined]
        )
    if config.data.root is None:  # type: ignore[attr-defined]
        raise ConfigError("data.root: no dataset given (use --data)")
    manifest = load_configured_dataset(config)  # type: ignore[arg-type]
    root = config.data.root  # type: ignore[attr-defined]
    chosen = sensor or config.selection.sensor  # type: ignore[attr-defined]
    selected = manifest.where(sensor=chosen)
    if not len(selected):
        raise ConfigError(
            f"no scans of sensor {chosen!r} in {root}; sensors: {manifest.unique('sensor')}"
        )
    return resample_by_distance(selected, config.data.resample_distance)  # type: ignore[attr-defined]


def evaluation_pairs(manifest, protocol: str = "tempo_vine", zone_radius: float = 15.0):
    """(database, query) pairs of a protocol.

    ``tempo_vine``: per campaign, run2 against run1 + run3. ``zones`` (BLT): the scans
    inside the test zones; each session's scans are queries against the other sessions'.
    """
    from vinelpr.datasets.splits import EvalPair, tempo_vine_test_pairs, zone_split

    if protocol == "tempo_vine":
        pairs = tempo_vine_test_pairs(manifest)
    elif protocol == "zones":
        test = zone_split(manifest, radius=zone_radius).test
        pairs = []
        for run in test.unique("run").tolist():
            queries, database = test.where(run=run), test.select(test.run != run)
            if len(queries) and len(database):
                pairs.append(EvalPair(name=f"session {run}", database=database, queries=queries))
    else:
        raise ConfigError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if not pairs:
        raise ConfigError(f"protocol {protocol}: the dataset has no (database, query) pair")
    return pairs


def describe_cached(loaded: LoadedRun, manifest, echo: Echo | None = None) -> np.ndarray:
    """Descriptors of every row of ``manifest``, cached in the run folder.

    The cache key covers the checkpoint (size and modification time) and the scan
    paths, so a retrained model or another selection never reuses stale descriptors.
    """
    from vinelpr.models import describe_manifest

    stat = loaded.checkpoint.stat()
    digest = hashlib.sha256()
    digest.update(f"{loaded.checkpoint.name}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    for path in manifest.column("path").tolist():
        digest.update(str(path).encode("utf-8") + b"\0")
    cache = loaded.run_dir / "descriptors" / f"{digest.hexdigest()[:20]}.npz"
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as data:
                descriptors = data["descriptors"]
            if descriptors.shape[0] == len(manifest):
                return descriptors
        except (OSError, ValueError, KeyError, EOFError):
            pass
    if echo is not None:
        echo(f"describing {len(manifest)} scans with {loaded.checkpoint} ...")
    descriptors = describe_manifest(loaded.describer, manifest)
    with atomic_path(cache) as tmp:
        np.savez(tmp, descriptors=descriptors)
    return descriptors


def evaluate_run(
    run_or_checkpoint: str | Path,
    *,
    data_root: Path | None = None,
    sensor: str | None = None,
    protocol: str = "tempo_vine",
    rerank_head: str | Path | None = None,
    out_dir: Path | None = None,
    device: str = "cpu",
    echo: Echo = print,
):
    """Evaluate a run with the protocol; write JSON, CSV and plots; return the result."""
    from vinelpr.rerank import load_head
    from vinelpr.retrieval import evaluate_protocol, save_evaluation

    loaded = load_run(run_or_checkpoint, device)
    manifest = load_scans(loaded.config, data_root, sensor)
    pairs = evaluation_pairs(manifest, protocol)
    descriptors = describe_cached(loaded, manifest, echo)
    head = load_head(rerank_head, device) if rerank_head is not None else None
    result = evaluate_protocol(manifest, descriptors, pairs, rerank_head=head)
    target = out_dir or loaded.run_dir / ("evaluation_rerank" if head else "evaluation")
    save_evaluation(result, target)
    echo(result.table())
    echo(f"written to {target}")
    return result


def train_run_rerank_head(
    run_or_checkpoint: str | Path,
    *,
    data_root: Path | None = None,
    sensor: str | None = None,
    inputs: Sequence[str] = ("q", "d"),
    k: int = 25,
    epochs: int = 25,
    batch_size: int = 1024,
    lr: float = 1e-3,
    seed: int = 0,
    out: Path | None = None,
    device: str = "cpu",
    echo: Echo = print,
) -> Path:
    """Mine candidates among the run's training scans, train a head, save it beside the run."""
    from vinelpr.datasets.splits import tempo_vine_train
    from vinelpr.rerank import RerankTrainConfig, save_head, train_rerank_head

    loaded = load_run(run_or_checkpoint, device)
    manifest = load_scans(loaded.config, data_root, sensor)
    train = tempo_vine_train(manifest, runs=loaded.config.selection.runs)  # type: ignore[attr-defined]
    if not len(train):
        raise ConfigError("no training scans (run1/run3) to mine re-ranking candidates from")
    descriptors = describe_cached(loaded, train, echo)
    config = RerankTrainConfig(
        epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, device=device
    )
    head, report = train_rerank_head(
        train,
        descriptors,
        inputs=tuple(inputs),
        k=k,
        positive_radius=loaded.config.data.positive_radius,  # type: ignore[attr-defined]
        negative_radius=loaded.config.data.negative_radius,  # type: ignore[attr-defined]
        config=config,
    )
    name = "rerank_" + "_".join(i.replace("*", "x").replace("-", "m") for i in inputs)
    target = out or loaded.run_dir / f"{name}.pt"
    save_head(target, head)
    atomic_write_text(target.with_suffix(".json"), json.dumps(report.to_dict(), indent=2) + "\n")
    echo(report.summary())
    echo(f"re-ranking head saved to {target}")
    return target
