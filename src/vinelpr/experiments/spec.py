"""Experiment specifications: the YAML files of an experiments folder.

The folder is found by :func:`experiments_folder`, in this order:

1. the folder given explicitly (``--experiments DIR``, ``folder=``);
2. ``configs/experiments`` in the working directory, when it holds a ``common.yaml``
   (a checkout, or a copy a user edits);
3. the copy shipped inside the package (:data:`PACKAGED_EXPERIMENTS`), so an
   installed ``vinelpr`` runs its experiments from any folder.

An experiment file names its ``kind`` (the table or figure of the paper it
reproduces) and the parameters of that kind (methods, sensors, stages, ...). The
folder's ``common.yaml`` holds what every experiment shares: each method's base
training configuration and the *scales* (``full``, ``demo``, ``tiny``), i.e. the
configuration overrides that size the networks and the training to the hardware.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from vinelpr.config import StrictModel, format_validation_error, read_yaml_mapping
from vinelpr.errors import ConfigError

#: The re-ranking head's input names (``vinelpr.rerank.INPUT_NAMES``, written out here so
#: that reading a specification does not load torch).
HEAD_INPUT_NAMES: tuple[str, ...] = ("q", "d", "q*d", "q-d", "sc")

__all__ = [
    "PACKAGED_CONFIGS",
    "PACKAGED_EXPERIMENTS",
    "SUITE",
    "CommonSpec",
    "ExperimentSpec",
    "MethodSpec",
    "RerankSettings",
    "ScaleSpec",
    "SimulateSpec",
    "available_experiments",
    "experiment_kinds",
    "experiments_folder",
    "load_common",
    "load_experiment",
]

#: The training configurations shipped with the package (``configs/`` of a checkout
#: is a link to this folder).
PACKAGED_CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: The experiment specifications shipped with the package.
PACKAGED_EXPERIMENTS = PACKAGED_CONFIGS / "experiments"

#: The kind of an experiment that runs others (its ``include``, in order); every other
#: kind names a function of :data:`vinelpr.experiments.catalog.EXPERIMENTS`.
SUITE = "suite"


def experiment_kinds() -> tuple[str, ...]:
    """Every valid ``kind``: the catalog's experiments, then ``suite``."""
    # imported here: the catalog imports this module (and the workspace behind it)
    from vinelpr.experiments.catalog import EXPERIMENTS

    return (*EXPERIMENTS, SUITE)


DatasetKind = Literal["tempo_vine", "blt"]


class MethodSpec(StrictModel):
    """A learned method: its display label and base training configuration (a path
    relative to the experiments folder)."""

    label: str
    config: Path


class SimulateSpec(StrictModel):
    """The simulated dataset a scale uses when no data folder is given.

    ``preset``: a simulator preset; ``campaigns``: a subset of campaign (or session)
    ids; ``set``: simulator configuration overrides (``trajectory.scan_spacing_m=4``).
    """

    preset: str
    campaigns: list[str] | None = None
    set: list[str] = Field(default_factory=list)


class RerankSettings(StrictModel):
    """How re-ranking heads are trained (METHOD.md section 5; see
    :func:`vinelpr.training.runs.train_run_rerank_head`)."""

    steps: int = Field(3000, ge=1)
    k: int = Field(25, ge=1)
    batch_size: int = Field(1024, ge=1)
    lr: float = Field(1e-3, gt=0.0)
    mining: Literal["held_out", "train"] = "train"
    negative_radius: float | None = Field(None, gt=0.0)
    across_campaigns: bool = False
    blend_evidence: float = Field(1.0, ge=0.0, le=100.0)


class ScaleSpec(StrictModel):
    """Sizes of one scale: training overrides for every method and per method, the
    simulated datasets, re-ranking training and the number of scans timed."""

    simulate: SimulateSpec
    simulate_blt: SimulateSpec
    train: list[str] = Field(default_factory=list)
    methods: dict[str, list[str]] = Field(default_factory=dict)
    rerank: RerankSettings = Field(default_factory=RerankSettings)
    latency_scans: int = Field(16, ge=1)


class CommonSpec(StrictModel):
    """``common.yaml``: methods, per-dataset overrides and scales."""

    methods: dict[str, MethodSpec]
    datasets: dict[DatasetKind, list[str]] = Field(default_factory=dict)
    scales: dict[str, ScaleSpec]
    folder: Path = Path(".")

    def method(self, name: str) -> MethodSpec:
        """The method called ``name`` (ConfigError naming the known ones)."""
        if name not in self.methods:
            raise ConfigError(f"unknown method {name!r}; known: {sorted(self.methods)}")
        return self.methods[name]

    def scale(self, name: str) -> ScaleSpec:
        """The scale called ``name`` (ConfigError naming the known ones)."""
        if name not in self.scales:
            raise ConfigError(f"unknown scale {name!r}; known: {sorted(self.scales)}")
        return self.scales[name]

    def method_config(self, name: str) -> Path:
        """Absolute path of a method's base training configuration."""
        return (self.folder / self.method(name).config).resolve()


class ExperimentSpec(StrictModel):
    """One experiment (one table or figure of the paper).

    Fields a kind does not use are ignored by it; the defaults are the paper's.
    ``stages``: None means every stage. ``cross_sensor``: (train, test) sensor pairs.
    ``rerank_inputs``: the head input sets compared (an empty list = no re-ranking).
    ``include``: the experiments a ``suite`` runs, in order.
    """

    name: str
    title: str
    kind: str
    description: str = ""
    dataset: DatasetKind = "tempo_vine"
    protocol: Literal["tempo_vine", "zones"] = "tempo_vine"
    methods: list[str] = Field(default_factory=lambda: ["minkunext_vine"])
    sensors: list[str] = Field(default_factory=lambda: ["livox", "velodyne", "fused"])
    stages: list[str] | None = None
    cross_sensor: list[tuple[str, str]] = Field(default_factory=list)
    rerank_inputs: list[list[str]] = Field(default_factory=list)
    variants: list[Literal["model_transfer", "map_transfer"]] = Field(
        default_factory=lambda: ["model_transfer", "map_transfer"]
    )
    handcrafted: list[Literal["scancontext"]] = Field(default_factory=list)
    include: list[str] = Field(default_factory=list)
    folder: Path = Path(".")

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, kind: str) -> str:
        kinds = experiment_kinds()
        if kind not in kinds:
            raise ValueError(f"unknown experiment kind {kind!r}; known: {', '.join(kinds)}")
        return kind

    @model_validator(mode="after")
    def _check(self) -> ExperimentSpec:
        if self.kind == SUITE and not self.include:
            raise ValueError("a suite needs `include`: the experiments it runs")
        for inputs in self.rerank_inputs:
            if not {"q", "d"} <= set(inputs) or not set(inputs) <= set(HEAD_INPUT_NAMES):
                raise ValueError(f"rerank_inputs {inputs}: q and d plus any of q*d, q-d, sc")
        return self


def _validate(model: type[StrictModel], data: dict[str, Any], path: Path) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{path}: {format_validation_error(exc)}") from None


def experiments_folder(folder: str | Path | None = None) -> Path:
    """The experiments folder to use: ``folder`` when given, else
    ``./configs/experiments`` when it holds a ``common.yaml``, else the packaged copy."""
    if folder is not None:
        return Path(folder)
    local = Path("configs") / "experiments"
    if (local / "common.yaml").is_file():
        return local
    return PACKAGED_EXPERIMENTS


def available_experiments(folder: str | Path | None = None) -> list[str]:
    """Names of the experiment files in ``folder`` (``common.yaml`` excluded; default:
    :func:`experiments_folder`)."""
    base = experiments_folder(folder)
    return sorted(p.stem for p in base.glob("*.yaml") if p.stem != "common")


def load_experiment(name_or_path: str | Path, folder: str | Path | None = None) -> ExperimentSpec:
    """An experiment by name (``<name>.yaml`` in :func:`experiments_folder`) or by path
    to its YAML file.

    The file's ``name`` must match its file name, so reports and caches never mix
    two experiments.
    """
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml"):
        path = candidate
    else:
        base = experiments_folder(folder)
        path = base / f"{name_or_path}.yaml"
        if not path.is_file():
            known = available_experiments(base) if base.is_dir() else []
            where = f"known: {', '.join(known)}" if known else f"{base} does not exist"
            raise ConfigError(
                f"no experiment {str(name_or_path)!r} in {base} ({where}); give a YAML "
                "path or pass --experiments DIR"
            )
    data = read_yaml_mapping(path, "experiment")
    data.setdefault("folder", str(path.parent.resolve()))
    spec = _validate(ExperimentSpec, data, path)
    if spec.name != path.stem:
        raise ConfigError(f"{path}: name {spec.name!r} differs from the file name {path.stem!r}")
    return spec


def load_common(folder: str | Path) -> CommonSpec:
    """``common.yaml`` of an experiments folder."""
    path = Path(folder) / "common.yaml"
    data = read_yaml_mapping(path, "experiment")
    data.setdefault("folder", str(path.parent.resolve()))
    return _validate(CommonSpec, data, path)
