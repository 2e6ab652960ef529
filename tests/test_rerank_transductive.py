"""The transductive diagnostic: which queries it fits, and its scores against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from campaign_manifests import campaign_manifest
from synthetic_descriptors import place_descriptors
from vinelpr.errors import VinelprError
from vinelpr.rerank import RerankTrainConfig
from vinelpr.rerank.transductive import split_fitted_held, transductive_diagnostic


def test_split_fits_one_side_and_drops_held_queries_near_it() -> None:
    # two rows 2.5 m apart along y (0..27 m), driven up and back: the halves are split
    # along the rows, not in time
    y = np.concatenate([np.arange(10) * 3.0, np.arange(10)[::-1] * 3.0])
    x = np.repeat([0.0, 2.5], 10)
    queries = campaign_manifest(np.array(["run2"] * 20), x, y)
    fitted, held, dropped = split_fitted_held(queries, guard=10.0)
    assert sorted(set(fitted.northing - 4_000_000.0)) == [0, 3, 6, 9, 12]
    # 15, 18 and 21 m lie within 10 m of the fitted scans at 12 m; 24 and 27 do not
    assert sorted(held.northing - 4_000_000.0) == [24, 24, 27, 27]
    assert len(fitted) == 10 and dropped == 6
    _, held_all, none = split_fitted_held(queries, guard=0.0)
    assert len(held_all) == 10 and none == 0
    with pytest.raises(VinelprError, match="guard"):
        split_fitted_held(queries, guard=-1.0)


def test_retrieval_scores_match_a_brute_force_search() -> None:
    x = np.concatenate([np.arange(60) * 2.0, np.arange(60) * 2.0 + 0.7])
    runs = np.array(["run1"] * 60 + ["run2"] * 60)
    manifest = campaign_manifest(runs, x, np.zeros(120))
    descriptors = place_descriptors(manifest.positions(), dim=32, noise=0.3, seed=3)
    database = manifest.select(runs == "run1")
    queries = manifest.select(runs == "run2")
    config = RerankTrainConfig(steps=60, batch_size=128, progress=False)
    result = transductive_diagnostic(manifest, descriptors, queries, database, k=10, config=config)
    fitted, held, dropped = split_fitted_held(queries, guard=10.0)
    assert (result.fitted_queries, result.held_queries, result.dropped_queries) == (
        len(fitted),
        len(held),
        dropped,
    )

    def brute_force(part_rows: np.ndarray) -> float:
        db_rows = np.flatnonzero(runs == "run1")
        hits = []
        for row in part_rows:
            gaps = np.linalg.norm(descriptors[db_rows] - descriptors[row], axis=1)
            nearest = db_rows[np.argmin(gaps)]
            hits.append(abs(x[nearest] - x[row]) <= 5.0)
        return 100.0 * float(np.mean(hits))

    fitted_rows = np.flatnonzero(np.isin(manifest.path, fitted.path))
    held_rows = np.flatnonzero(np.isin(manifest.path, held.path))
    assert len(fitted_rows) == 30 and len(held_rows) == 25  # 5 within 10 m of the fitted
    assert result.retrieval_fitted == pytest.approx(brute_force(fitted_rows))
    assert result.retrieval_held == pytest.approx(brute_force(held_rows))
    assert 0.0 <= result.head_fitted <= 100.0 and 0.0 <= result.head_held <= 100.0
    assert "held out" in result.summary()
