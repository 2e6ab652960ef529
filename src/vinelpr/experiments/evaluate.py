"""Evaluate a trained run with a protocol: the glue behind ``vinelpr evaluate``.

A *protocol* turns a run's scans into (database, query) pairs: ``tempo_vine`` (per
campaign, run2 against run1 + run3) or ``zones`` (BLT test zones, each session against
the others). Loading the run, its scans and their cached descriptors is
:mod:`vinelpr.training.runs`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from vinelpr.datasets import Manifest
from vinelpr.datasets.splits import EvalPair, cross_stage_pair, tempo_vine_test_pairs, zone_split
from vinelpr.errors import ConfigError
from vinelpr.locking import lock_folder
from vinelpr.rerank import load_head
from vinelpr.retrieval import EvaluationResult, evaluate_protocol, save_evaluation
from vinelpr.retrieval.report import manifest_zone
from vinelpr.training.config import TrainingRunConfig
from vinelpr.training.runs import (
    LoadedRun,
    describe_cached,
    load_run,
    load_scans,
    resolve_run_folder,
    test_zone_centres,
)

__all__ = ["PROTOCOLS", "evaluate_run", "evaluation_pairs", "protocol_pairs"]

PROTOCOLS = ("tempo_vine", "zones")
Echo = Callable[[str], None]


def evaluation_pairs(
    manifest: Manifest,
    protocol: str = "tempo_vine",
    zone_radius: float = 15.0,
    zone_centres: np.ndarray | None = None,
) -> list[EvalPair]:
    """(database, query) pairs of a protocol.

    ``tempo_vine``: per campaign, run2 against run1 + run3. ``zones`` (BLT): the scans
    inside the test zones (``zone_centres``, else chosen from ``manifest``); each
    session's scans are queries against the other sessions'.
    """
    if protocol == "tempo_vine":
        pairs = tempo_vine_test_pairs(manifest)
    elif protocol == "zones":
        test = zone_split(manifest, zone_centres, radius=zone_radius).test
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


def protocol_pairs(
    config: TrainingRunConfig,
    manifest: Manifest,
    protocol: str = "tempo_vine",
    stages: Sequence[str] | None = None,
    map_transfer: tuple[str, str] | None = None,
) -> list[EvalPair]:
    """The evaluation pairs of a run's scans: the protocol's pairs restricted to
    ``stages``, or with ``map_transfer`` = (database stage, query stage) the "old map"
    pair (database runs of one stage, query runs of the other)."""
    if map_transfer is not None:
        return [cross_stage_pair(manifest, *map_transfer)]
    if stages is not None:
        manifest = manifest.where(stage=list(stages))
        if not len(manifest):
            raise ConfigError(f"no scans of the stages {list(stages)}")
    if protocol == "zones":
        sel = config.selection
        return evaluation_pairs(manifest, "zones", sel.test_zone_radius, test_zone_centres(config))
    return evaluation_pairs(manifest, protocol)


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
    force: bool = False,
) -> EvaluationResult:
    """Evaluate a run with the protocol; write JSON, CSV and plots; return the result.
    The run folder is locked meanwhile (``force`` breaks a stale lock). A folder of named
    models (the demo's output) takes the one of ``sensor``."""
    loaded = load_run(resolve_run_folder(run_or_checkpoint, sensor), device)
    with lock_folder(loaded.run_dir, "run", force=force):
        return _evaluate(loaded, data_root, sensor, protocol, rerank_head, out_dir, device, echo)


def _evaluate(
    loaded: LoadedRun,
    data_root: Path | None,
    sensor: str | None,
    protocol: str,
    rerank_head: str | Path | None,
    out_dir: Path | None,
    device: str,
    echo: Echo,
) -> EvaluationResult:
    manifest = load_scans(loaded.config, data_root, sensor)
    pairs = protocol_pairs(loaded.config, manifest, protocol)
    descriptors = describe_cached(loaded, manifest, echo)
    head = load_head(rerank_head, device) if rerank_head is not None else None
    result = evaluate_protocol(manifest, descriptors, pairs, rerank_head=head)
    target = out_dir or loaded.run_dir / ("evaluation_rerank" if head else "evaluation")
    sensor_name = sensor or str(loaded.config.selection.sensor)
    save_evaluation(
        result, target, zone=manifest_zone(manifest), sensor=sensor_name,
        subject=f"{loaded.config.model.name} (run {loaded.run_dir.name}) on {sensor_name} scans",
    )  # fmt: skip
    echo(result.table())
    echo(f"written to {target}")
    return result
