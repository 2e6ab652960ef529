"""Building and extending map bundles from a trained run and a dataset.

The map scans are chosen exactly as ``vinelpr evaluate`` chooses its database: the
run's dataset settings (layout, GPS gap, resampling every ``data.resample_distance``
metres) and sensor, then the requested runs / campaigns / stages / sites. They are
described with the run's own :class:`~vinelpr.models.ModelDescriber`, so a bundle's
descriptors are the offline pipeline's.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vinelpr.config import FusionConfig
from vinelpr.datasets import Manifest, read_calibration_yaml
from vinelpr.errors import BundleError, ConfigError
from vinelpr.fusion.dataset import STATS_FILE, relative_extrinsic
from vinelpr.localize.bundle import MapBundle, MapDatabase, read_bundle, write_bundle
from vinelpr.locking import held, lock_file, lock_folder
from vinelpr.models import DescriptorSpec, ModelDescriber, describe_manifest
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.rerank import load_head
from vinelpr.rerank.geometry import scan_context_matrices
from vinelpr.retrieval import build_index
from vinelpr.retrieval.sets import manifest_rows
from vinelpr.training import TrainingRunConfig
from vinelpr.training.runs import (
    LoadedRun,
    describe_cached,
    load_run,
    load_scans,
    scan_context_cached_for,
)
from vinelpr.utils import check_writable

__all__ = ["DEFAULT_MAP_RUNS", "build_map", "distance_scale", "extend_map", "map_database"]

DEFAULT_MAP_RUNS: tuple[str, ...] = ("run1", "run3")
Echo = Callable[[str], None]


def distance_scale(descriptors: np.ndarray, sample: int = 2000, seed: int = 0) -> float:
    """Median distance from a map descriptor to its nearest other map descriptor.

    It sets the scale of the distance-based confidence (0.5 at this distance); up to
    ``sample`` rows are used. 1.0 for maps of fewer than two scans or a zero median.
    """
    n = len(descriptors)
    if n < 2:
        return 1.0
    rows = np.arange(n)
    if n > sample:
        rows = np.sort(np.random.default_rng(seed).choice(n, size=sample, replace=False))
    found = build_index(descriptors, "numpy").search(descriptors[rows], 2)
    others = np.where(found.ids[:, 0] == rows, found.distances[:, 1], found.distances[:, 0])
    median = float(np.median(others))
    return median if np.isfinite(median) and median > 0 else 1.0


def map_database(
    manifest: Manifest,
    descriptors: np.ndarray,
    root: Path | None,
    scan_context: np.ndarray | None = None,
) -> MapDatabase:
    """A :class:`MapDatabase` of the manifest's rows and their descriptors."""
    zones = manifest.unique("zone").tolist()
    if len(zones) > 1:
        raise ConfigError(f"map scans lie in several UTM zones {zones}: build one map per zone")
    paths = [
        os.path.relpath(p, root) if root is not None else str(p)
        for p in manifest.column("path").tolist()
    ]
    return MapDatabase(
        descriptors=np.asarray(descriptors, dtype=np.float32),
        ids=np.arange(len(manifest), dtype=np.int64),
        easting=manifest.easting,
        northing=manifest.northing,
        timestamp=manifest.timestamp,
        site=manifest.site,
        campaign=manifest.campaign,
        stage=manifest.stage,
        run=manifest.run,
        sensor=manifest.sensor,
        path=np.asarray(paths, dtype=np.str_),
        zone=str(zones[0]) if zones else "",
        scan_context=scan_context,
    )


def _select(
    manifest: Manifest,
    runs: Sequence[str] | None,
    campaigns: Sequence[str] | None,
    stages: Sequence[str] | None,
    sites: Sequence[str] | None,
) -> Manifest:
    chosen = manifest
    for column, values in (
        ("run", runs),
        ("campaign", campaigns),
        ("stage", stages),
        ("site", sites),
    ):
        if values is not None:
            chosen = chosen.where(**{column: list(values)})
    if not len(chosen):
        raise ConfigError(
            f"no map scans for runs={runs} campaigns={campaigns} stages={stages} sites={sites}; "
            f"the dataset has runs {manifest.unique('run').tolist()}, campaigns "
            f"{manifest.unique('campaign').tolist()}"
        )
    return chosen


def _fusion_settings(config: TrainingRunConfig, root: Path) -> tuple[dict[str, Any], np.ndarray]:
    """Fusion config used for the dataset's ``fused`` scans and its Livox<-Velodyne extrinsic.

    The config recorded by ``vinelpr fuse`` in ``fusion_stats.json`` wins over the run's
    ``fusion`` section (it is what the training scans were really fused with).
    """
    fusion = config.fusion.model_dump(mode="json")
    stats = root / STATS_FILE
    if stats.is_file():
        try:
            recorded = json.loads(stats.read_text(encoding="utf-8")).get("config")
        except ValueError as exc:
            raise ConfigError(f"{stats}: not valid JSON: {exc}") from None
        if isinstance(recorded, dict):
            fusion = FusionConfig.model_validate(recorded).model_dump(mode="json")
    return fusion, relative_extrinsic(read_calibration_yaml(root))


def _data_config(stored: dict[str, Any], root: Path, sensor: str) -> TrainingRunConfig:
    data = {**stored, "root": str(root)}
    return TrainingRunConfig.model_validate({"data": data, "selection": {"sensor": sensor}})


def build_map(
    run_or_checkpoint: str | Path,
    data_root: str | Path | None = None,
    *,
    runs: Sequence[str] | Literal["auto"] | None = "auto",
    campaigns: Sequence[str] | None = None,
    stages: Sequence[str] | None = None,
    sites: Sequence[str] | None = None,
    sensor: str | None = None,
    rerank_head: str | Path | None = None,
    rerank_k: int = 25,
    out: str | Path | None = None,
    device: str = "cpu",
    echo: Echo | None = None,
    force: bool = False,
) -> MapBundle:
    """Describe the chosen scans with a trained run and make a bundle (written to ``out``).

    ``data_root`` defaults to the run's ``data.root``; ``sensor`` to the run's sensor.
    ``runs="auto"`` maps TEMPO-VINE's database runs (run1, run3) and every run of other
    layouts (None: every run).
    A ``fused`` map records the fusion config and extrinsic so that live Livox +
    Velodyne pairs are fused as the map scans were. ``out`` is checked to be writable
    before any scan is described; it and the run folder (its descriptor cache) are
    locked meanwhile (``force`` breaks stale locks).
    """
    if out is not None:
        check_writable(out, "map bundle")
    loaded = load_run(run_or_checkpoint, device)
    locks = [lock_folder(loaded.run_dir, "run", force=force)]
    if out is not None:
        locks.append(lock_file(out, "map bundle", force=force))
    with held(*locks):
        return _build(
            loaded, data_root, runs, campaigns, stages, sites, sensor, rerank_head, rerank_k,
            out, device, echo,
        )  # fmt: skip


def _build(
    loaded: LoadedRun,
    data_root: str | Path | None,
    runs: Sequence[str] | Literal["auto"] | None,
    campaigns: Sequence[str] | None,
    stages: Sequence[str] | None,
    sites: Sequence[str] | None,
    sensor: str | None,
    rerank_head: str | Path | None,
    rerank_k: int,
    out: str | Path | None,
    device: str,
    echo: Echo | None,
) -> MapBundle:
    config = loaded.config
    root = Path(data_root) if data_root is not None else config.data.root
    manifest = load_scans(config, Path(root) if root is not None else None, sensor)
    if runs == "auto":
        tempo_vine = "tempo_vine" in manifest.unique("dataset").tolist()
        runs = DEFAULT_MAP_RUNS if tempo_vine else None
    chosen = _select(manifest, runs, campaigns, stages, sites)
    map_sensor = str(chosen.sensor[0])
    root = Path(config.data.root if root is None else root)
    head = load_head(rerank_head, device) if rerank_head is not None else None
    descriptors = describe_cached(loaded, chosen, echo)
    if head is not None and head.descriptor_dim != descriptors.shape[1]:
        raise ConfigError(
            f"re-ranking head {rerank_head} takes {head.descriptor_dim}-d descriptors; the "
            f"model gives {descriptors.shape[1]}"
        )
    scan_context = None
    if head is not None and head.uses_geometry:
        # the rows of the scan set's cache, which training the head wrote
        scan_context = scan_context_cached_for(loaded, manifest)[manifest_rows(manifest, chosen)]
    fusion, extrinsic = (None, None)
    if map_sensor == "fused":
        fusion, extrinsic = _fusion_settings(config, root)
    model = loaded.describer.model
    data_settings = config.data.model_dump(mode="json", exclude={"root"})
    bundle = MapBundle(
        model_name=str(model.name),
        model_config=model.config_dict(),
        state_dict={k: v.detach().cpu() for k, v in model.state_dict().items()},
        input_config=loaded.describer.input_config.model_dump(mode="json"),
        descriptor=loaded.describer.descriptor.to_dict(),
        sensor=map_sensor,
        database=map_database(chosen, descriptors, root, scan_context),
        fusion=fusion,
        extrinsic=extrinsic,
        head=head,
        rerank_k=int(rerank_k),
        distance_scale=distance_scale(descriptors),
        source={
            "run": loaded.run_dir.name,
            "checkpoint": loaded.checkpoint.name,
            "data": data_settings,
            "rerank_head": None if rerank_head is None else Path(rerank_head).name,
        },
    )
    if out is not None:
        write_bundle(out, bundle)
        if echo is not None:
            echo(f"map of {len(chosen)} scans written to {out}")
    return bundle


def extend_map(
    bundle_path: str | Path,
    data_root: str | Path,
    *,
    runs: Sequence[str] | None,
    campaigns: Sequence[str] | None = None,
    stages: Sequence[str] | None = None,
    sites: Sequence[str] | None = None,
    out: str | Path | None = None,
    device: str = "cpu",
    echo: Echo | None = None,
    force: bool = False,
) -> MapBundle:
    """Add the scans of new runs, described by the bundle's own model; old scans are kept
    byte for byte. A run already in the map (same site, campaign and run) is refused.
    Written to ``out`` (default: the bundle itself, atomically), which is checked to be
    writable first and locked meanwhile (``force`` breaks a stale lock)."""
    target = Path(out) if out is not None else Path(bundle_path)
    check_writable(target, "map bundle")
    with lock_file(target, "map bundle", force=force):
        return _extend(bundle_path, data_root, runs, campaigns, stages, sites, target, device, echo)


def _extend(
    bundle_path: str | Path,
    data_root: str | Path,
    runs: Sequence[str] | None,
    campaigns: Sequence[str] | None,
    stages: Sequence[str] | None,
    sites: Sequence[str] | None,
    target: Path,
    device: str,
    echo: Echo | None,
) -> MapBundle:
    bundle = read_bundle(bundle_path)
    root = Path(data_root)
    config = _data_config(bundle.source.get("data") or {}, root, bundle.sensor)
    chosen = _select(load_scans(config, root, bundle.sensor), runs, campaigns, stages, sites)
    new_keys = {
        f"{s}/{c}/{r}" for s, c, r in zip(chosen.site, chosen.campaign, chosen.run, strict=True)
    }
    present = sorted(new_keys & set(bundle.database.run_keys().tolist()))
    if present:
        raise BundleError(f"{bundle_path}: run(s) {present} already in the map; not added twice")
    if bundle.sensor == "fused" and bundle.extrinsic is not None:
        _, extrinsic = _fusion_settings(config, root)
        if not np.allclose(extrinsic, bundle.extrinsic, atol=1e-6):
            raise BundleError(
                f"{root}: its Livox<-Velodyne extrinsic differs from the map's; the new scans "
                "were fused differently"
            )
    describer = ModelDescriber(
        bundle.build_model(device),
        ModelInputConfig.model_validate(bundle.input_config),
        device=device,
        descriptor=DescriptorSpec.from_dict(bundle.descriptor),
    )
    if echo is not None:
        echo(f"describing {len(chosen)} new scans ...")
    descriptors = describe_manifest(describer, chosen)
    scan_context = None
    if bundle.database.scan_context is not None:
        scan_context = scan_context_matrices(chosen.column("path").tolist())
    bundle.database = bundle.database.append(map_database(chosen, descriptors, root, scan_context))
    write_bundle(target, bundle)
    if echo is not None:
        echo(f"map now holds {len(bundle.database)} scans: written to {target}")
    return bundle
