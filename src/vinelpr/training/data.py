"""The scans a run trains and validates on, and their clouds, cached across epochs.

:func:`prepare_data` reads the dataset named by ``data.root``, keeps the selected
sensor and training split (``selection``), samples a scan every
``data.resample_distance`` metres, holds validation zones out (``validation``) and
computes the GPS positives / negatives of the remaining training scans.

:class:`CloudStore` turns scan files into what the loop needs: the cleaned, normalised
cloud (before augmentation and quantisation, for training) and the exact model input
:func:`vinelpr.preprocess.backbone.preprocess_cloud` gives (for validation). Both are
cached on disk per preprocessing configuration with :class:`CloudCache`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.datasets import Manifest, TrainingPairs, load_dataset, resample_by_distance
from vinelpr.datasets.loader import detect_layout
from vinelpr.datasets.neighbours import training_pairs
from vinelpr.datasets.splits import (
    default_zone_centres,
    sequences_train,
    share_limited_radius,
    tempo_vine_train,
    zone_mask,
    zone_split,
)
from vinelpr.errors import ConfigError, DatasetError, VinelprError
from vinelpr.io import read_cloud
from vinelpr.preprocess.backbone import (
    ModelInput,
    ModelInputConfig,
    normalize_with,
    preprocess_cloud,
    quantize_normalized,
    sample_fixed_size,
)
from vinelpr.preprocess.cache import CloudCache, default_cache_dir
from vinelpr.preprocess.clean import clean_cloud
from vinelpr.training.config import SelectionConfig, TrainingRunConfig

__all__ = [
    "CloudStore",
    "TrainingData",
    "input_from_normalized",
    "prepare_data",
    "training_split",
]

Reader = Callable[[str], np.ndarray]


def _default_reader(path: str) -> np.ndarray:

    return read_cloud(path)


def normalized_cloud(points: np.ndarray, config: ModelInputConfig) -> np.ndarray:
    """Clean and normalise a metric cloud (x, y, z, plus intensity when it is used)."""
    cleaned, _ = clean_cloud(
        points, min_range=config.min_range, max_range=config.cloud.max_range, name="cloud"
    )
    columns = 4 if config.cloud.use_intensity and cleaned.shape[1] > 3 else 3
    normalized = normalize_with(cleaned[:, :columns], config.cloud)
    return normalized.astype(np.float32)


def input_from_normalized(
    points: np.ndarray, config: ModelInputConfig, rng: np.random.Generator | None = None
) -> ModelInput:
    """The model input of an (augmented) normalised cloud: quantised voxels, or a
    fixed-size point sample drawn with ``rng``."""
    if config.kind == "sparse":
        cloud = config.cloud
        coords, feats = quantize_normalized(
            points, cloud.quantization, cloud.use_intensity, cloud.use_range
        )
        return ModelInput("sparse", coords=coords, feats=feats)
    if config.kind == "points":
        seed = int(rng.integers(2**32)) if rng is not None else 0
        sampled = sample_fixed_size(points[:, :3], config.num_points, seed)
        return ModelInput("points", points=sampled.astype(np.float32))
    raise ConfigError(f"models with input kind {config.kind!r} are not trained")


class CloudStore:
    """Scan files -> normalised clouds and model inputs, cached on disk when ``cache_root``
    is given (one cache folder per preprocessing configuration)."""

    def __init__(
        self,
        paths: Sequence[str],
        config: ModelInputConfig,
        cache_root: Path | None = None,
        reader: Reader | None = None,
        force: bool = False,
    ) -> None:
        self.paths = [str(p) for p in paths]
        self.config = config
        self.reader = reader or _default_reader
        settings = config.model_dump(mode="json")
        self._normalized_cache = (
            CloudCache(cache_root, settings, namespace="train_normalized", force=force)
            if cache_root
            else None
        )
        self._input_cache = (
            CloudCache(cache_root, settings, namespace="model_input", force=force)
            if cache_root
            else None
        )

    def __len__(self) -> int:
        return len(self.paths)

    def _compute(
        self, index: int, make: Callable[[np.ndarray], dict[str, np.ndarray]]
    ) -> Callable[[], dict[str, np.ndarray]]:
        """Read scan ``index`` and turn it into arrays; errors name the file."""
        path = self.paths[index]

        def compute() -> dict[str, np.ndarray]:
            try:
                return make(self.reader(path))
            except VinelprError as exc:
                raise DatasetError(f"{path}: {exc}") from exc

        return compute

    def normalized(self, index: int) -> np.ndarray:
        """The cleaned, normalised cloud of scan ``index`` (float32 (N, 3 or 4))."""
        compute = self._compute(index, lambda p: {"points": normalized_cloud(p, self.config)})
        if self._normalized_cache is None:
            return compute()["points"]
        return self._normalized_cache.get_or_compute(self.paths[index], compute)["points"]

    def model_input(self, index: int) -> ModelInput:
        """Exactly :func:`preprocess_cloud` of scan ``index`` (no augmentation)."""
        compute = self._compute(index, lambda p: preprocess_cloud(p, self.config).arrays())
        if self._input_cache is None:
            arrays = compute()
        else:
            arrays = self._input_cache.get_or_compute(self.paths[index], compute)
        return ModelInput.from_arrays(self.config.kind, arrays)


@dataclass(frozen=True)
class TrainingData:
    """Training scans with their GPS pairs, and the held-out validation scans."""

    train: Manifest
    pairs: TrainingPairs
    validation: Manifest | None
    validation_centres: np.ndarray | None
    validation_radius: float = 0.0
    notes: list[str] = field(default_factory=list)

    def validation_zones(self) -> dict[str, Any] | None:
        """The held-out zones as plain values (stored with checkpoints), or None."""
        if self.validation_centres is None:
            return None
        return {
            "centres": np.asarray(self.validation_centres, float).tolist(),
            "radius": float(self.validation_radius),
        }


def load_configured_dataset(config: TrainingRunConfig) -> Manifest:
    """The dataset of ``config.data`` (root, layout, GPS time gap), every sensor."""
    root = config.data.root
    if root is None:
        raise ConfigError("data.root: the dataset to train on is required")
    layout = config.data.layout
    detected = detect_layout(root) if layout == "auto" else layout
    data = config.data
    options: dict[str, object] = {"max_gap": data.gps_max_gap_s}
    if detected in ("tempo_vine", "blt"):
        options.update(
            zone=data.zone, allow_mixed_zones=data.allow_mixed_zones, max_speed=data.gps_max_speed
        )
    if detected == "generic":
        options.update({k: v for k, v in (("scans", data.scans), ("poses", data.poses)) if v})
        options["shared_frame"] = data.shared_frame
    elif data.scans or data.poses or data.shared_frame:
        raise ConfigError(
            f"data.scans, data.poses and data.shared_frame apply to generic sequences, "
            f"not {detected}"
        )
    if detected == "manifest":
        options = {}
    return load_dataset(root, layout=detected, warn=False, **options)


def training_split(
    manifest: Manifest,
    selection: SelectionConfig,
    zone_centres: np.ndarray | None = None,
    *,
    every_stage: bool = False,
) -> Manifest:
    """The scans of ``manifest`` (one sensor) that ``selection`` trains on: its split (the
    training runs, or the scans outside the test zones) and its site, stage and campaign
    choice (``every_stage``: the site choice only).

    Test zones are ``zone_centres``, else the configured ones, else chosen from
    ``manifest`` (so pass the centres when ``manifest`` is not the whole sensor's scans).
    """
    chosen = manifest
    if selection.split == "tempo_vine":
        chosen = tempo_vine_train(chosen, runs=selection.runs)
    elif selection.split == "sequences":
        chosen = sequences_train(chosen)
    elif selection.split == "zones":
        centres = zone_centres
        if centres is None and selection.test_zone_centres is not None:
            centres = np.array(selection.test_zone_centres)
        chosen = zone_split(
            chosen, centres, radius=selection.test_zone_radius, num_zones=selection.test_zones
        ).train
    choices = [("site", selection.sites)]
    if not every_stage:
        choices += [("stage", selection.stages), ("campaign", selection.campaigns)]
    for column, values in choices:
        if values is not None:
            chosen = chosen.where(**{column: list(values)})
    return chosen


def _select(manifest: Manifest, config: TrainingRunConfig) -> Manifest:
    sel = config.selection
    sensors = manifest.unique("sensor").tolist()
    chosen = manifest.where(sensor=sel.sensor)
    if not len(chosen):
        raise ConfigError(
            f"selection.sensor: no scans of sensor {sel.sensor!r} in {config.data.root}; "
            f"sensors there: {sensors} (make a fused one with `vinelpr fuse`)"
        )
    runs = sorted(chosen.unique("run").tolist())
    chosen = training_split(chosen, sel)
    if not len(chosen):
        hint = ""
        if sel.split == "tempo_vine" and not set(sel.runs) & set(runs):
            hint = (
                f"; the tempo_vine split trains on the runs {sel.runs} but the data's runs "
                f"are {runs}: set selection.split (zones, sequences or all) or selection.runs"
            )
        raise ConfigError(
            f"selection: no {sel.sensor} scans left after the {sel.split} split and the "
            f"run/site/stage/campaign selection{hint}"
        )
    return chosen


def follow_layout(config: TrainingRunConfig, manifest: Manifest) -> TrainingRunConfig:
    """``config`` with the selection defaults it leaves unset chosen from the data: the
    data's one sensor when the default sensor is absent, and the split of the data's
    layout (``zones`` for BLT; for generic sequences ``sequences`` when there are
    several, else ``zones``). Explicit settings are kept."""
    selection = config.selection
    given = selection.model_fields_set
    update: dict[str, Any] = {}
    sensors = manifest.unique("sensor").tolist()
    if "sensor" not in given and selection.sensor not in sensors and len(sensors) == 1:
        update["sensor"] = sensors[0]
    layouts = set(manifest.unique("dataset").tolist())
    if "split" not in given and layouts and "tempo_vine" not in layouts:
        sensor = update.get("sensor", selection.sensor)
        runs = manifest.where(sensor=sensor).unique("run")
        several = len(runs) > 1 and layouts == {"generic"}
        update["split"] = "sequences" if several else "zones"
    if not update:
        return config
    return config.model_copy(update={"selection": selection.model_copy(update=update)})


def prepare_data(config: TrainingRunConfig, manifest: Manifest | None = None) -> TrainingData:
    """Select, resample and split the scans of ``config.data.root`` (or of ``manifest``,
    that dataset already loaded) for training."""
    loaded = manifest if manifest is not None else load_configured_dataset(config)
    manifest = _select(loaded, config)
    manifest = resample_by_distance(manifest, config.data.resample_distance)
    notes = [f"{len(manifest)} {config.selection.sensor} scans selected"]
    validation = centres = None
    validation_radius = 0.0
    if config.validation.enabled and manifest.num_sequences() < 2:
        # retrieval validation needs a second traversal of the same place
        notes.append(
            "validation: off, the selection holds one sequence (validation needs two: "
            "other runs or campaigns); best.pt is the newest epoch"
        )
    elif config.validation.enabled:
        val = config.validation
        centres = default_zone_centres(manifest, num_zones=val.zones, radius=val.zone_radius)
        radius = share_limited_radius(manifest.positions(), centres, val.zone_radius, val.max_share)
        inside = zone_mask(manifest.positions(), centres, radius)
        total = len(manifest)
        validation, manifest = manifest.select(inside), manifest.select(~inside)
        sequences = validation.num_sequences()
        if sequences < 2:
            raise ConfigError(
                f"validation: the {len(centres)} zone(s) of {radius:.3g} m (at most "
                f"{val.max_share:.0%} of the scans) hold scans of {sequences} sequence(s); "
                f"validation needs two (other runs or campaigns), raise validation.max_share "
                f"or set validation.enabled=false"
            )
        validation_radius = radius
        notes.append(
            f"validation: {len(validation)} scans ({len(validation) / total:.1%} of "
            f"{total}) in {len(centres)} zone(s) of {radius:.3g} m, {sequences} sequences"
        )
    if not len(manifest):
        raise ConfigError("no training scans left outside the validation zones")
    pairs = training_pairs(manifest, config.data.positive_radius, config.data.negative_radius)
    with_positive = sum(1 for p in pairs.positives if len(p))
    notes.append(f"training: {len(manifest)} scans, {with_positive} with a positive")
    return TrainingData(manifest, pairs, validation, centres, validation_radius, notes)


def cache_root(config: TrainingRunConfig) -> Path | None:
    """The preprocessing cache folder of a run, or None when caching is off."""
    if not config.train.use_cache:
        return None
    return config.train.cache_dir or default_cache_dir()
