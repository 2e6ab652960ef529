"""Typed configuration of a training run (METHOD.md section 4 defaults).

:class:`TrainingRunConfig` extends :class:`vinelpr.config.VinelprConfig` (run, data,
fusion, preprocess) with the sections ``model``, ``selection``, ``train``, ``loss``,
``augment`` and ``validation``. Load it with::

    from vinelpr.config import load_config
    config = load_config("configs/minkunext_vine_livox.yaml", ["train.epochs=5"],
                         schema=TrainingRunConfig)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from vinelpr.config import StrictModel, VinelprConfig
from vinelpr.datasets.layouts import canonical_name
from vinelpr.errors import DatasetError
from vinelpr.model_names import MODEL_NAMES

__all__ = [
    "AugmentConfig",
    "ContrastiveOptions",
    "LossConfig",
    "MatryoshkaOptions",
    "ModelSection",
    "QuadrupletOptions",
    "SelectionConfig",
    "SmoothAPOptions",
    "TrainConfig",
    "TrainingRunConfig",
    "TripletOptions",
    "ValidationConfig",
]


#: A name of :data:`vinelpr.model_names.MODEL_NAMES`; an unknown one fails validation
#: with the list of names.
ModelName = Literal[MODEL_NAMES]  # type: ignore[valid-type]


class ModelSection(StrictModel):
    """Which backbone to train (a name of :data:`vinelpr.model_names.MODEL_NAMES`);
    ``options`` are fields of the model's own configuration (e.g. ``encoder_channels``,
    ``descriptor_dim``), validated when it is built."""

    name: ModelName = "minkunext_vine"
    options: dict[str, Any] = Field(default_factory=dict)


class SelectionConfig(StrictModel):
    """Which scans train the model.

    ``split``: ``tempo_vine`` keeps the training runs ``runs`` (run1 and run3);
    ``zones`` keeps the scans outside the test zones (BLT protocol: ``test_zones`` discs
    of ``test_zone_radius`` m, centres chosen deterministically from the selected
    sensor's scans unless ``test_zone_centres`` gives them); ``sequences`` keeps every
    sequence but the last (by name), which evaluation holds out as queries; ``all``
    keeps everything. ``stages`` / ``campaigns`` / ``sites`` restrict further (None = all).

    Left unset, ``sensor`` and ``split`` follow the data (see
    :func:`vinelpr.training.data.follow_layout`): a dataset with one sensor trains on
    it; a BLT export uses ``zones``; generic sequences use ``sequences`` when there are
    several, else ``zones``.
    """

    sensor: str = "livox"
    split: Literal["tempo_vine", "zones", "sequences", "all"] = "tempo_vine"
    runs: list[str] = Field(default_factory=lambda: ["run1", "run3"])
    test_zones: int = Field(4, ge=1)
    test_zone_radius: float = Field(15.0, gt=0.0, le=100_000.0)
    test_zone_centres: list[tuple[float, float]] | None = None
    stages: list[str] | None = None
    campaigns: list[str] | None = None
    sites: list[str] | None = None


class TrainConfig(StrictModel):
    """Optimisation, batches, devices, checkpoints and logging."""

    epochs: int = Field(200, ge=1)
    batch_size: int = Field(2048, ge=4, description="clouds per batch (pairs x 2)")
    batch_size_limit: int | None = Field(
        None, ge=4, description="largest batch after expansion; None = batch_size (off)"
    )
    batch_expansion_rate: float = Field(1.4, ge=1.0)
    batch_expansion_threshold: float = Field(
        0.7, ge=0.0, le=1.0, description="expand when the active fraction falls below this"
    )
    max_batches_per_epoch: int | None = Field(None, ge=1)
    multistage: bool = True
    chunk_size: int = Field(128, ge=1, description="clouds per forward chunk (multistage)")
    lr: float = Field(1e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(1e-4, ge=0.0, le=1.0)
    milestones: list[int] = Field(default_factory=lambda: [75, 150])
    gamma: float = Field(0.1, gt=0.0, le=1.0)
    on_nonfinite: Literal["error", "skip"] = Field(
        "error",
        description="a step whose loss or gradient is NaN/inf: stop with an error, or skip "
        "it (counted in the metrics as nonfinite_steps)",
    )
    early_stop_patience: int | None = Field(
        None, ge=1, description="stop after this many validations without improvement"
    )
    early_stop_metric: Literal["recall_at_1", "recall_at_1pct"] = "recall_at_1"
    device: str = Field("auto", description="auto, cpu, cuda or cuda:N")
    cache_dir: Path | None = Field(None, description="preprocessing cache (None: default)")
    use_cache: bool = True
    progress: bool = True
    tensorboard: bool = True

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        if self.batch_size_limit is not None and self.batch_size_limit < self.batch_size:
            raise ValueError(
                f"batch_size_limit {self.batch_size_limit} < batch_size {self.batch_size}"
            )
        if sorted(self.milestones) != self.milestones or any(m < 1 for m in self.milestones):
            raise ValueError(f"milestones must be increasing positive epochs: {self.milestones}")
        return self


class SmoothAPOptions(StrictModel):
    """Truncated Smooth-AP."""

    tau: float = Field(0.01, gt=0.0)
    positives_per_query: int = Field(4, ge=1)
    active_threshold: float = Field(0.01, gt=0.0, lt=1.0)


class TripletOptions(StrictModel):
    """Batch-hard triplet loss."""

    margin: float = Field(0.2, gt=0.0)
    average_nonzero: bool = True


class ContrastiveOptions(StrictModel):
    """Batch-hard contrastive loss."""

    pos_margin: float = Field(0.0, ge=0.0)
    neg_margin: float = Field(0.5, gt=0.0)
    hard_mining: bool = True
    average_nonzero: bool = True


class QuadrupletOptions(StrictModel):
    """PointNetVLAD's lazy quadruplet loss."""

    alpha: float = Field(0.5, gt=0.0)
    beta: float = Field(0.2, gt=0.0)


class MatryoshkaOptions(StrictModel):
    """Matryoshka prefixes (each L2-normalised) and their weights."""

    enabled: bool = True
    dims: list[int] = Field(default_factory=lambda: [64, 128, 192])
    weights: list[float] = Field(default_factory=lambda: [1.0, 0.5, 0.25])

    @model_validator(mode="after")
    def _check(self) -> MatryoshkaOptions:
        if len(self.dims) != len(self.weights) or not self.dims:
            raise ValueError(f"{len(self.dims)} dims but {len(self.weights)} weights")
        return self


class LossConfig(StrictModel):
    """The loss; only the options block of the chosen ``name`` is used.

    ``normalize``: L2-normalise descriptors before a loss without Matryoshka.
    """

    name: Literal["truncated_smooth_ap", "triplet", "contrastive", "lazy_quadruplet"] = (
        "truncated_smooth_ap"
    )
    smooth_ap: SmoothAPOptions = Field(default_factory=SmoothAPOptions)
    triplet: TripletOptions = Field(default_factory=TripletOptions)
    contrastive: ContrastiveOptions = Field(default_factory=ContrastiveOptions)
    lazy_quadruplet: QuadrupletOptions = Field(default_factory=QuadrupletOptions)
    matryoshka: MatryoshkaOptions = Field(default_factory=MatryoshkaOptions)
    normalize: bool = False

    def options(self) -> dict[str, Any]:
        """Keyword arguments of the chosen loss."""
        block = {
            "truncated_smooth_ap": self.smooth_ap,
            "triplet": self.triplet,
            "contrastive": self.contrastive,
            "lazy_quadruplet": self.lazy_quadruplet,
        }[self.name]
        return block.model_dump()


class AugmentConfig(StrictModel):
    """Training augmentation in normalised units (METHOD.md section 4).

    Per cloud: jitter N(0, jitter_sigma) clipped at +-jitter_clip; remove a random
    fraction U(0, remove_points_max) of the points; translate by
    translation_sigma * N(0, 1); with probability block_p remove a random xy block
    (area block_scale of the bounding box, aspect block_ratio). Per batch: rotate about
    z by U(-rotation_max_deg, rotation_max_deg) and flip x with probability flip_x_p or
    else y with probability flip_y_p (one draw, as in the MinkLoc3D reference).
    """

    enabled: bool = True
    jitter_sigma: float = Field(0.001, ge=0.0)
    jitter_clip: float = Field(0.002, ge=0.0)
    remove_points_max: float = Field(0.1, ge=0.0, lt=1.0)
    translation_sigma: float = Field(0.01, ge=0.0)
    block_p: float = Field(0.4, ge=0.0, le=1.0)
    block_scale: tuple[float, float] = (0.02, 0.33)
    block_ratio: tuple[float, float] = (0.3, 3.3)
    rotation_max_deg: float = Field(5.0, ge=0.0, le=180.0)
    flip_x_p: float = Field(0.25, ge=0.0, le=1.0)
    flip_y_p: float = Field(0.25, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _check(self) -> AugmentConfig:
        if self.flip_x_p + self.flip_y_p > 1.0:
            raise ValueError("flip_x_p + flip_y_p must be <= 1 (one flip per batch at most)")
        for name in ("block_scale", "block_ratio"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"{name} must be 0 < low <= high, got {(low, high)}")
        if self.block_scale[1] > 1.0:
            raise ValueError(f"block_scale must stay <= 1, got {self.block_scale}")
        return self


class ValidationConfig(StrictModel):
    """Validation on held-out zones of the training scans.

    ``zones`` discs of ``zone_radius`` m (centres chosen deterministically among the
    training scans) are held out of training; the radius shrinks so that the discs hold
    at most ``max_share`` of the training scans. Every held-out scan is a query against
    the held-out scans of the other sequences (other runs or campaigns); Recall@1 and
    Recall@1% are pooled over all queries (true match within ``radius`` m).
    """

    enabled: bool = True
    zones: int = Field(2, ge=1)
    zone_radius: float = Field(10.0, gt=0.0, le=100_000.0)
    max_share: float = Field(
        0.15, gt=0.0, le=1.0, description="largest share of the training scans held out"
    )
    radius: float = Field(5.0, gt=0.0, le=100_000.0)
    every: int = Field(1, ge=1, description="validate every N epochs (and the last)")
    batch_size: int = Field(32, ge=1)


class TrainingRunConfig(VinelprConfig):
    """Everything ``vinelpr train`` reads."""

    model: ModelSection = Field(default_factory=ModelSection)
    selection: SelectionConfig = Field(default_factory=SelectionConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    loss: LossConfig = Field(default_factory=LossConfig)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    validation: ValidationConfig = Field(default_factory=ValidationConfig)

    @model_validator(mode="after")
    def _known_layout(self) -> TrainingRunConfig:
        """``data.layout`` is ``auto`` or a registered layout, in its one spelling."""
        try:
            name = canonical_name(self.data.layout)
        except DatasetError as exc:
            raise ValueError(f"data.layout: {exc}") from None
        if name != self.data.layout:
            self.data.layout = name
        return self
