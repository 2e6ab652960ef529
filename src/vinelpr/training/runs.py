"""A trained run as a service: load it, read its scans, describe them (cached) and train
its re-ranking head. The glue shared by ``vinelpr evaluate``, ``vinelpr rerank train``,
``vinelpr map build`` and the experiments.

A *run* is a folder written by ``vinelpr train`` (``config.yaml``, ``best.pt``,
``last.pt``); a checkpoint file inside it may be given instead. The dataset, sensor
and resampling come from the run's configuration unless overridden, so a model is
described on the same kind of scans it was trained on.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinelpr.config import load_config
from vinelpr.datasets import Manifest, resample_by_distance
from vinelpr.datasets.splits import default_zone_centres
from vinelpr.errors import ConfigError
from vinelpr.locking import held, lock_file, lock_folder
from vinelpr.models import DescriptorSpec, ModelDescriber, describe_manifest, load_checkpoint
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.rerank import DEFAULT_INPUTS, RerankTrainConfig, save_head, train_rerank_head
from vinelpr.rerank.geometry import GEOMETRY_INPUT, scan_context_cached
from vinelpr.rerank.queries import head_queries
from vinelpr.retrieval.errors import RetrievalError
from vinelpr.training.config import TrainingRunConfig
from vinelpr.training.data import load_configured_dataset, training_split
from vinelpr.training.runner import descriptor_spec
from vinelpr.utils import atomic_path, atomic_write_text, check_writable, file_stamp

__all__ = [
    "LoadedRun",
    "describe_cached",
    "head_stem",
    "load_run",
    "load_scans",
    "resolve_run_folder",
    "scan_context_cached_for",
    "test_zone_centres",
    "train_run_rerank_head",
    "training_scans",
]

Echo = Callable[[str], None]


@dataclass
class LoadedRun:
    """A trained run: its folder, resolved configuration, checkpoint and describer."""

    run_dir: Path
    checkpoint: Path
    config: TrainingRunConfig
    describer: ModelDescriber
    #: the backbone's held-out validation zones ({"centres", "radius"}), None if unknown
    validation_zones: dict | None = None


def head_stem(inputs: Sequence[str]) -> str:
    """The file stem of a run's re-ranking head with ``inputs``: ``["q", "d", "q-d"]`` ->
    ``rerank_q_d_qmd`` (``*`` becomes ``x``, ``-`` becomes ``m``)."""
    return "rerank_" + "_".join(i.replace("*", "x").replace("-", "m") for i in inputs)


def resolve_run_folder(path: str | Path, sensor: str | None = None) -> Path:
    """``path`` itself, unless it is a folder of named models such as the demo's output
    (``models/<sensor>`` links to hashed run folders): then the model named ``sensor``."""
    path = Path(path)
    if not path.is_dir() or any((path / name).is_file() for name in ("best.pt", "last.pt")):
        return path
    models = path / "models"
    named = sorted(
        link.name
        for link in (models.iterdir() if models.is_dir() else ())
        if link.is_symlink() and link.is_dir()
    )
    if not named:
        return path
    if sensor is None:
        raise ConfigError(
            f"{path} holds the models {', '.join(named)}: choose one with --sensor "
            f"(e.g. --sensor {named[-1]}), or give a run folder such as {models / named[-1]}"
        )
    if sensor not in named:
        raise ConfigError(f"{path} has no model for sensor {sensor!r}; it has {', '.join(named)}")
    return models / sensor


def load_run(
    run_or_checkpoint: str | Path, device: str = "cpu", descriptor_dim: int | None = None
) -> LoadedRun:
    """Load ``best.pt`` (else ``last.pt``) of a run folder, or the checkpoint given.

    Its describer gives the descriptor the loss trained on (L2-normalised when the loss
    normalised); ``descriptor_dim`` asks for a shorter Matryoshka prefix."""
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
    extra = payload.get("extra", {})
    stored = extra.get("input_config")
    input_config = ModelInputConfig.model_validate(stored) if stored else None
    # the descriptor the loss trained on (checkpoints written before it was stored:
    # derived from the run's loss section)
    spec = (
        DescriptorSpec.from_dict(extra["descriptor"])
        if "descriptor" in extra
        else descriptor_spec(config.loss)
    )
    if descriptor_dim is not None:
        spec = DescriptorSpec(spec.normalize, int(descriptor_dim))
    describer = ModelDescriber(model, input_config, device=device, descriptor=spec)
    zones = extra.get("validation_zones")
    return LoadedRun(
        run_dir, checkpoint, config, describer, zones if isinstance(zones, dict) else None
    )


def load_scans(
    config: TrainingRunConfig, data_root: Path | None = None, sensor: str | None = None
) -> Manifest:
    """The run's scans for evaluation: dataset, sensor and 1 m resampling as in training."""
    if data_root is not None:
        config = config.model_copy(
            update={"data": config.data.model_copy(update={"root": data_root})}
        )
    if config.data.root is None:
        raise ConfigError("data.root: no dataset given (use --data)")
    manifest = load_configured_dataset(config)
    root = config.data.root
    chosen = sensor or config.selection.sensor
    selected = manifest.where(sensor=chosen)
    if not len(selected):
        raise ConfigError(
            f"no scans of sensor {chosen!r} in {root}; sensors: {manifest.unique('sensor')}"
        )
    return resample_by_distance(selected, config.data.resample_distance)


def test_zone_centres(config: TrainingRunConfig) -> np.ndarray:
    """The BLT test-zone centres of a run, chosen exactly as training chose them (from
    all scans of the run's sensor, before resampling) unless the configuration lists them."""
    sel = config.selection
    if sel.test_zone_centres is not None:
        return np.asarray(sel.test_zone_centres, dtype=np.float64).reshape(-1, 2)
    scans = load_configured_dataset(config).where(sensor=sel.sensor)
    return default_zone_centres(scans, num_zones=sel.test_zones, radius=sel.test_zone_radius)


def training_scans(
    config: TrainingRunConfig, manifest: Manifest, every_stage: bool = False
) -> Manifest:
    """The rows of ``manifest`` (already one sensor, resampled) that the run trained on:
    its split (training runs, or outside the test zones) and stage/campaign/site choice.
    ``every_stage``: the split's training scans of every stage and campaign instead."""
    sel = config.selection
    centres = test_zone_centres(config) if sel.split == "zones" else None
    return training_split(manifest, sel, centres, every_stage=every_stage)


def describe_cached(
    loaded: LoadedRun, manifest: Manifest, echo: Echo | None = None, progress: bool = False
) -> np.ndarray:
    """Descriptors of every row of ``manifest``, cached in the run folder.

    The cache key covers the checkpoint (size and modification time), the descriptor
    settings (prefix, normalisation) and the scan paths, so a retrained model or another
    selection never reuses stale descriptors.
    A selection whose scans were all described before (say, the map runs of an
    evaluated dataset) is assembled from the earlier caches of the same checkpoint.
    """
    spec = loaded.describer.descriptor
    stamp = f"{file_stamp(loaded.checkpoint)}|descriptor={json.dumps(spec.to_dict())}"
    paths = [str(path) for path in manifest.column("path").tolist()]
    digest = hashlib.sha256(stamp.encode())
    for path in paths:
        digest.update(path.encode("utf-8") + b"\0")
    folder = loaded.run_dir / "descriptors"
    cache = folder / f"{digest.hexdigest()[:20]}.npz"
    found = _read_descriptor_cache(cache, len(paths))
    if found is None:
        found = _assemble_from_caches(folder, stamp, paths)
    if found is not None:
        return found
    if echo is not None:
        echo(f"describing {len(manifest)} scans with {loaded.checkpoint} ...")
    descriptors = describe_manifest(loaded.describer, manifest, progress=progress)
    with atomic_path(cache) as tmp:
        np.savez(tmp, descriptors=descriptors, paths=np.asarray(paths), stamp=np.asarray(stamp))
    return descriptors


def scan_context_cached_for(
    loaded: LoadedRun, manifest: Manifest, progress: bool = False
) -> np.ndarray:
    """The Scan Context matrices of every row of ``manifest`` (for a re-ranking head
    with "sc"), cached in the run folder beside the descriptors."""
    return scan_context_cached(manifest, loaded.run_dir / "descriptors", progress=progress)


def _read_descriptor_cache(cache: Path, rows: int) -> np.ndarray | None:
    if not cache.is_file():
        return None
    try:
        with np.load(cache, allow_pickle=False) as data:
            descriptors = data["descriptors"]
    except (OSError, ValueError, KeyError, EOFError):
        return None
    return descriptors if descriptors.shape[0] == rows else None


def _assemble_from_caches(folder: Path, stamp: str, paths: list[str]) -> np.ndarray | None:
    """Rows of ``paths`` gathered from the caches of checkpoint ``stamp`` (None if any is
    missing)."""
    if not folder.is_dir() or not paths:
        return None
    for candidate in sorted(folder.glob("*.npz")):
        try:
            with np.load(candidate, allow_pickle=False) as data:
                if "stamp" not in data or str(data["stamp"]) != stamp:
                    continue
                row_of = {str(p): i for i, p in enumerate(data["paths"].tolist())}
                rows = [row_of.get(p, -1) for p in paths]
                if min(rows) < 0:
                    continue
                return data["descriptors"][np.asarray(rows)]
        except (OSError, ValueError, KeyError, EOFError):
            continue
    return None


def train_run_rerank_head(
    run_or_checkpoint: str | Path,
    *,
    data_root: Path | None = None,
    sensor: str | None = None,
    inputs: Sequence[str] = DEFAULT_INPUTS,
    k: int = 25,
    steps: int = 3000,
    batch_size: int = 1024,
    lr: float = 1e-3,
    mining: str = "train",
    negative_radius: float | None = None,
    across_campaigns: bool = False,
    blend: bool = True,
    blend_evidence: float = 1.0,
    seed: int = 0,
    out: Path | None = None,
    device: str = "cpu",
    echo: Echo = print,
    force: bool = False,
) -> Path:
    """Mine candidates among the run's training-run scans, train a head, save it beside the
    run (the run folder and the head file are locked meanwhile; ``force`` breaks stale
    locks). ``inputs``: the head's input set (default: the paper's q, d and the pair's
    Scan Context distance, :data:`vinelpr.rerank.DEFAULT_INPUTS`). ``mining``: the
    query source (:mod:`vinelpr.rerank.queries`);
    ``negative_radius``: skip candidates between 5 m and it (default: all negative);
    ``blend``: order by the head's logit blended with the retrieval distance (weight
    chosen on validation, away from retrieval's order only with ``blend_evidence``
    standard deviations of paired evidence), else by the head alone."""
    loaded = load_run(resolve_run_folder(run_or_checkpoint, sensor), device)
    target = out or loaded.run_dir / f"{head_stem(inputs)}.pt"
    if out is not None:
        check_writable(target, "re-ranking head")
    config = RerankTrainConfig(
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        blend=blend,
        blend_evidence=blend_evidence,
        device=device,
        progress=False,
    )
    settings = {
        "inputs": tuple(inputs),
        "k": k,
        "mining": mining,
        "negative_radius": negative_radius,
        "across_campaigns": across_campaigns,
    }
    with held(
        lock_folder(loaded.run_dir, "run", force=force),
        lock_file(target, "re-ranking head", force=force),
    ):
        return _train_head(loaded, target, data_root, sensor, settings, config, echo)


def _train_head(
    loaded: LoadedRun,
    target: Path,
    data_root: Path | None,
    sensor: str | None,
    settings: dict,
    config: RerankTrainConfig,
    echo: Echo,
) -> Path:
    manifest = load_scans(loaded.config, data_root, sensor)
    train = training_scans(loaded.config, manifest)
    if not len(train):
        raise ConfigError("no training scans of the run to mine re-ranking candidates from")
    if train.num_sequences() < 2:
        # a query never mines its own run: one training run (a stage with run1 only)
        # borrows the training runs of the other stages, never a test run
        wider = training_scans(loaded.config, manifest, every_stage=True)
        if wider.num_sequences() >= 2:
            train = wider
            echo("mining on the training runs of every stage (the run's own selection holds one)")
    mining = settings["mining"]
    if mining == "held_out" and loaded.validation_zones is None:
        echo(
            "mining: the backbone trained without validation zones, so no scan is held out; "
            "mining its training scans instead"
        )
        mining = "train"
    split = head_queries(train, loaded.validation_zones, mining)
    echo(split.note)
    # the whole scan set is described once and shared with `evaluate` (same cache entry)
    descriptors = describe_cached(loaded, manifest, echo)
    geometry = None
    if GEOMETRY_INPUT in settings["inputs"]:
        geometry = scan_context_cached_for(loaded, manifest)
    across = bool(settings["across_campaigns"])

    def fit(across_campaigns: bool):
        return train_rerank_head(
            manifest,
            descriptors,
            split.train,
            train,
            split.validation,
            inputs=settings["inputs"],
            k=settings["k"],
            positive_radius=loaded.config.data.positive_radius,
            negative_radius=settings["negative_radius"],
            across_campaigns=across_campaigns,
            config=config,
            geometry=geometry,
        )

    try:
        head, report = fit(across)
    except RetrievalError:
        if across:
            raise
        # a campaign with one training run: its queries borrow the stage's other campaigns
        echo("mining: a campaign holds one training run; other campaigns join the database")
        across = True
        head, report = fit(across)
    save_head(target, head)
    summary = {
        **report.to_dict(),
        "mining": mining,
        "mined_on": split.note,
        "across_campaigns": across,
    }
    atomic_write_text(target.with_suffix(".json"), json.dumps(summary, indent=2) + "\n")
    echo(report.summary())
    echo(f"re-ranking head saved to {target}")
    return target
