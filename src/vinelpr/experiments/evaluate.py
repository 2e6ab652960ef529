"""Evaluate a trained run with a protocol: the glue behind ``vinelpr evaluate``.

A *protocol* turns a run's scans into (database, query) pairs: ``tempo_vine`` (per
campaign, run2 against run1 + run3), ``zones`` (BLT test zones, each session against
the others), ``sequences`` (generic sequences: some sequences against others) or
``loop_closure`` (within each sequence, every scan against the scans at least T s
older). ``auto`` follows the run's training split, so the queries are scans the model
never trained on. Loading the run, its scans and their cached descriptors is
:mod:`vinelpr.training.runs`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.datasets import Manifest
from vinelpr.datasets.splits import (
    EvalPair,
    cross_sequence_pair,
    cross_stage_pair,
    loop_closure_pairs,
    query_sequence,
    tempo_vine_test_pairs,
    zone_split,
)
from vinelpr.errors import ConfigError
from vinelpr.locking import lock_folder
from vinelpr.rerank import RerankTrainConfig, load_head
from vinelpr.rerank.geometry import GEOMETRY_INPUT
from vinelpr.rerank.transductive import TransductiveResult, transductive_diagnostic
from vinelpr.retrieval import EvaluationResult, evaluate_protocol, save_evaluation
from vinelpr.retrieval.heading import recall_by_direction
from vinelpr.retrieval.report import manifest_zone
from vinelpr.training.config import TrainingRunConfig
from vinelpr.training.runs import (
    LoadedRun,
    describe_cached,
    load_run,
    load_scans,
    resolve_run_folder,
    scan_context_cached_for,
    test_zone_centres,
)

__all__ = [
    "PROTOCOLS",
    "auto_protocol",
    "evaluate_run",
    "evaluation_pairs",
    "protocol_pairs",
    "transductive_run",
]

PROTOCOLS = ("tempo_vine", "zones", "sequences", "loop_closure")
#: Default minimum age (s) of the database scans of a loop-closure query.
DEFAULT_LOOP_AGE_S = 30.0
Echo = Callable[[str], None]


def evaluation_pairs(
    manifest: Manifest,
    protocol: str = "tempo_vine",
    zone_radius: float = 15.0,
    zone_centres: np.ndarray | None = None,
    *,
    database: Sequence[str] = (),
    queries: Sequence[str] = (),
    min_age_s: float = DEFAULT_LOOP_AGE_S,
) -> list[EvalPair]:
    """(database, query) pairs of a protocol.

    ``tempo_vine``: per campaign, run2 against run1 + run3. ``zones`` (BLT): the scans
    inside the test zones (``zone_centres``, else chosen from ``manifest``); each
    session's scans are queries against the other sessions'. ``sequences``: the runs
    ``queries`` against the runs ``database`` (either defaults to the runs the other
    leaves; both default to the last run against the others). ``loop_closure``: within
    each run, every scan against the scans at least ``min_age_s`` older.
    """
    if (database or queries) and protocol != "sequences":
        raise ConfigError("--database / --queries choose sequences for protocol 'sequences'")
    if protocol == "tempo_vine":
        pairs = tempo_vine_test_pairs(manifest)
    elif protocol == "zones":
        test = zone_split(manifest, zone_centres, radius=zone_radius).test
        pairs = []
        for run in test.unique("run").tolist():
            queries_, database_ = test.where(run=run), test.select(test.run != run)
            if len(queries_) and len(database_):
                pairs.append(EvalPair(f"session {run}", database_, queries_))
    elif protocol == "sequences":
        runs = manifest.unique("run").tolist()
        chosen_queries = list(queries) or (
            [r for r in runs if r not in database] if database else [query_sequence(manifest)]
        )
        chosen_database = list(database) or [r for r in runs if r not in chosen_queries]
        pairs = [cross_sequence_pair(manifest, chosen_database, chosen_queries)]
    elif protocol == "loop_closure":
        pairs = loop_closure_pairs(manifest, min_age_s)
    else:
        raise ConfigError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if not pairs:
        raise ConfigError(f"protocol {protocol}: the dataset has no (database, query) pair")
    return pairs


def auto_protocol(config: TrainingRunConfig, manifest: Manifest) -> str:
    """The protocol that tests what the run's split held out: ``tempo_vine``, ``zones``
    or ``sequences`` after those splits; after ``all`` (nothing held out), the TEMPO-VINE
    protocol on TEMPO-VINE data, else ``sequences`` or, for one sequence, ``loop_closure``."""
    split = config.selection.split
    runs = manifest.unique("run").tolist()
    if split == "zones" and len(runs) < 2:
        return "loop_closure"  # within the held-out zones of the one sequence
    if split in ("tempo_vine", "zones", "sequences"):
        return split
    if "tempo_vine" in manifest.unique("dataset").tolist():
        return "tempo_vine"
    return "sequences" if len(runs) > 1 else "loop_closure"


def protocol_pairs(
    config: TrainingRunConfig,
    manifest: Manifest,
    protocol: str = "tempo_vine",
    stages: Sequence[str] | None = None,
    map_transfer: tuple[str, str] | None = None,
    *,
    database: Sequence[str] = (),
    queries: Sequence[str] = (),
    min_age_s: float = DEFAULT_LOOP_AGE_S,
) -> list[EvalPair]:
    """The evaluation pairs of a run's scans: the protocol's pairs (``auto``: see
    :func:`auto_protocol`) restricted to ``stages``, or with ``map_transfer`` =
    (database stage, query stage) the "old map" pair (database runs of one stage, query
    runs of the other)."""
    if map_transfer is not None:
        return [cross_stage_pair(manifest, *map_transfer)]
    if stages is not None:
        manifest = manifest.where(stage=list(stages))
        if not len(manifest):
            raise ConfigError(f"no scans of the stages {list(stages)}")
    if protocol == "auto":
        protocol = auto_protocol(config, manifest)
    sel = config.selection
    if protocol == "zones":
        return evaluation_pairs(manifest, "zones", sel.test_zone_radius, test_zone_centres(config))
    if protocol == "loop_closure" and sel.split == "zones":
        # only the held-out zones: queries and database the model never trained on
        centres = test_zone_centres(config)
        manifest = zone_split(manifest, centres, radius=sel.test_zone_radius).test
    return evaluation_pairs(
        manifest, protocol, database=database, queries=queries, min_age_s=min_age_s
    )


def evaluate_run(
    run_or_checkpoint: str | Path,
    *,
    data_root: Path | None = None,
    sensor: str | None = None,
    protocol: str = "auto",
    rerank_head: str | Path | None = None,
    out_dir: Path | None = None,
    device: str = "cpu",
    echo: Echo = print,
    force: bool = False,
    database: Sequence[str] = (),
    queries: Sequence[str] = (),
    min_age_s: float = DEFAULT_LOOP_AGE_S,
) -> EvaluationResult:
    """Evaluate a run with the protocol (see :func:`protocol_pairs`); write JSON, CSV and
    plots; return the result. The run folder is locked meanwhile (``force`` breaks a
    stale lock). A folder of named models (the demo's output) takes the one of
    ``sensor``."""
    loaded = load_run(resolve_run_folder(run_or_checkpoint, sensor), device)
    choice = {"database": database, "queries": queries, "min_age_s": min_age_s}
    with lock_folder(loaded.run_dir, "run", force=force):
        return _evaluate(
            loaded, data_root, sensor, protocol, rerank_head, out_dir, device, echo, choice
        )


def _evaluate(
    loaded: LoadedRun,
    data_root: Path | None,
    sensor: str | None,
    protocol: str,
    rerank_head: str | Path | None,
    out_dir: Path | None,
    device: str,
    echo: Echo,
    choice: dict[str, Any],
) -> EvaluationResult:
    manifest = load_scans(loaded.config, data_root, sensor)
    pairs = protocol_pairs(loaded.config, manifest, protocol, **choice)
    descriptors = describe_cached(loaded, manifest, echo)
    head = load_head(rerank_head, device) if rerank_head is not None else None
    geometry = None
    if head is not None and head.uses_geometry:
        geometry = scan_context_cached_for(loaded, manifest)
    result = evaluate_protocol(manifest, descriptors, pairs, geometry, rerank_head=head)
    target = out_dir or loaded.run_dir / ("evaluation_rerank" if head else "evaluation")
    sensor_name = sensor or str(loaded.config.selection.sensor)
    save_evaluation(
        result, target, zone=manifest_zone(manifest), sensor=sensor_name,
        subject=f"{loaded.config.model.name} (run {loaded.run_dir.name}) on {sensor_name} scans",
    )  # fmt: skip
    echo(result.table())
    echo(recall_by_direction(result.pairs, reranked=head is not None).line())
    echo(f"written to {target}")
    return result


def transductive_run(
    run_or_checkpoint: str | Path,
    *,
    data_root: Path | None = None,
    sensor: str | None = None,
    protocol: str = "auto",
    inputs: Sequence[str] = ("q", "d"),
    k: int = 25,
    steps: int = 3000,
    seed: int = 0,
    device: str = "cpu",
    echo: Echo = print,
    force: bool = False,
) -> list[tuple[str, TransductiveResult]]:
    """The transductive diagnostic (:mod:`vinelpr.rerank.transductive`) on every
    (database, query) pair of a run's protocol: a head fitted on the first half of the
    pair's queries with their ground truth, scored on both halves. Never part of
    ``evaluate``; it shows what fitting the evaluated queries would report. The run
    folder is locked meanwhile, as by ``evaluate`` (its descriptor cache is written
    there); ``force`` breaks a stale lock."""
    if GEOMETRY_INPUT in inputs:
        raise ConfigError(
            "the transductive diagnostic fits the paper's descriptor inputs (q, d, q*d, q-d); "
            "leave out 'sc'"
        )
    loaded = load_run(resolve_run_folder(run_or_checkpoint, sensor), device)
    with lock_folder(loaded.run_dir, "run", force=force):
        manifest = load_scans(loaded.config, data_root, sensor)
        if protocol == "auto":
            protocol = auto_protocol(loaded.config, manifest)
        if protocol == "loop_closure":
            raise ConfigError(
                "the transductive diagnostic needs queries and database of other runs"
            )
        pairs = protocol_pairs(loaded.config, manifest, protocol)
        descriptors = describe_cached(loaded, manifest, echo)
    config = RerankTrainConfig(steps=steps, seed=seed, device=device, progress=False)
    results = []
    for pair in pairs:
        result = transductive_diagnostic(
            manifest,
            descriptors,
            pair.queries,
            pair.database,
            inputs=inputs,
            k=k,
            positive_radius=loaded.config.data.positive_radius,
            config=config,
        )
        echo(f"{pair.name}:")
        echo(result.summary())
        results.append((pair.name, result))
    return results
