"""The handcrafted baseline in the experiments: Scan Context under the same protocol."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from vinelpr.experiments.evaluate import protocol_pairs
from vinelpr.io import read_cloud
from vinelpr.models import ScanContext
from vinelpr.retrieval.metrics import evaluate_ranking, one_percent_n
from vinelpr.retrieval.results import EvaluationResult, PairEvaluation
from vinelpr.retrieval.sets import DescriptorSet, ManifestLookup
from vinelpr.training.runs import load_scans

__all__ = ["evaluate_scancontext"]


def evaluate_scancontext(
    config: Any,
    sensor: str,
    stages: Sequence[str] | None = None,
    protocol: str = "tempo_vine",
    max_n: int = 10,
) -> Any:
    """Evaluate Scan Context on a training configuration's dataset and protocol pairs.

    Retrieval is Scan Context's own two-stage search (ring-key shortlist, then the
    column-shift distance), so recall is reported up to ``max_n`` (its shortlist; raised
    per pair when Recall@1 % needs more).
    """
    manifest = load_scans(config, None, sensor)
    pairs = protocol_pairs(config, manifest, protocol, stages)
    describer = ScanContext()
    paths = manifest.column("path").tolist()
    descriptors = describer.describe_clouds(read_cloud(str(p)) for p in paths)
    flat = descriptors.reshape(len(descriptors), -1).astype(np.float32)
    lookup = ManifestLookup(manifest)
    evaluations = []
    for pair in pairs:
        db_rows, q_rows = lookup.rows(pair.database), lookup.rows(pair.queries)
        k = max(max_n, one_percent_n(len(db_rows)))
        search = ScanContext(num_candidates=k).build_database(descriptors[db_rows])
        found = search.query(descriptors[q_rows], k=k)
        database = DescriptorSet.from_rows(manifest, flat, db_rows)
        queries = DescriptorSet.from_rows(manifest, flat, q_rows)
        ranking = evaluate_ranking(
            found.indices,
            database.positions,
            queries.positions,
            max_n=max_n,
            distances=found.distances.astype(np.float32),
        )
        evaluations.append(PairEvaluation(pair.name, database, queries, ranking))
    return EvaluationResult(pairs=evaluations, radius=5.0, max_n=max_n, backend="scancontext")
