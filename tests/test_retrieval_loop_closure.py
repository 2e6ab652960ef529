"""Within-sequence loop closure and cross-sequence pairs, checked by hand and by brute force."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.splits import (
    cross_sequence_pair,
    loop_closure_pairs,
    query_sequence,
    sequences_train,
)
from vinelpr.errors import DatasetError
from vinelpr.retrieval.evaluation import (
    _search_older,  # the masked search itself
    evaluate_protocol,
    protocol_pairs,
)
from vinelpr.training.config import TrainingRunConfig
from vinelpr.training.data import follow_layout

S = 1_000_000_000


def _sequence(
    xs: list[float], run: str = "seq", period_s: float = 10.0, site: str = ""
) -> Manifest:
    n = len(xs)
    return Manifest(
        dataset="generic",
        site=site,
        campaign="",
        date="",
        stage="",
        run=run,
        sensor="lidar",
        timestamp=np.arange(n, dtype=np.int64) * int(period_s * S),
        path=np.array([f"{run}/{k}.pcd" for k in range(n)]),
        easting=np.asarray(xs, dtype=float),
        northing=np.zeros(n),
        zone="",
        gps_status=-1,
    )


def test_out_and_back_by_hand() -> None:
    # out along x and back: scans 6..9 revisit scans 3..0; scans 3..5 have nothing
    # old enough (>= 30 s) within 5 m, so only 6..9 count
    xs = [0, 10, 20, 30, 40, 40, 30, 20, 10, 0]
    manifest = _sequence(xs)
    (pair,) = loop_closure_pairs(manifest, min_age_s=30.0)
    assert pair.queries.timestamp.tolist() == [k * 10 * S for k in range(3, 10)]
    descriptors = np.column_stack([np.asarray(xs, float) / 10.0, np.zeros(len(xs))])
    result = evaluate_protocol(manifest, descriptors.astype(np.float32), [pair], max_n=2)
    evaluation = result.pairs[0].baseline
    assert evaluation.evaluated.tolist() == [False, False, False, True, True, True, True]
    assert evaluation.result.recall_at_1 == 100.0 and evaluation.result.num_queries == 4
    # query 6 (x = 30 m, t = 60 s) finds scan 3; it never sees itself or scans 4, 5
    assert evaluation.ids[3, 0] == 3 and evaluation.ids[3].max() <= 3
    # query 3 (t = 30 s) sees scan 0 only
    assert evaluation.ids[0].tolist()[:1] == [0] and set(evaluation.ids[0, 1:]) <= {-1}


def test_masked_search_equals_brute_force() -> None:
    rng = np.random.default_rng(3)
    manifest = _sequence(list(rng.uniform(0, 50, 60)), period_s=1.7)
    descriptors = rng.normal(size=(60, 8)).astype(np.float32)
    (pair,) = protocol_pairs(manifest, descriptors, loop_closure_pairs(manifest, 20.0))
    found = _search_older(pair, k=5, block=7)
    db_t, q_t = pair.database.timestamps, pair.queries.timestamps
    for i in range(len(pair.queries)):
        allowed = np.flatnonzero(db_t <= q_t[i] - 20 * S)
        d = ((pair.database.descriptors[allowed] - pair.queries.descriptors[i]) ** 2).sum(1)
        expected = allowed[np.argsort(d, kind="stable")][:5]
        got = found.ids[i][found.ids[i] >= 0]
        np.testing.assert_array_equal(got, expected)


def test_cross_sequence_pairs_and_the_sequences_split() -> None:
    separate = Manifest.concat([_sequence([0, 1], "a"), _sequence([0, 1], "b")])
    with pytest.raises(DatasetError, match=r"not in one frame.*shared_frame"):
        cross_sequence_pair(separate, ["a"], ["b"])  # each SLAM run has its own origin
    manifest = Manifest.concat(
        [_sequence([0, 1, 2], name, site="farm") for name in ("a", "b")]
        + [_sequence([0, 1], "c", site="farm")]
    )
    assert query_sequence(manifest) == "c"
    assert sorted(set(sequences_train(manifest).run)) == ["a", "b"]
    pair = cross_sequence_pair(manifest, ["a", "b"], ["c"])
    assert len(pair.database) == 6 and len(pair.queries) == 2
    with pytest.raises(DatasetError, match="no sequence named"):
        cross_sequence_pair(manifest, ["a"], ["z"])
    with pytest.raises(DatasetError, match="both database and queries"):
        cross_sequence_pair(manifest, ["a"], ["a"])
    with pytest.raises(DatasetError, match="needs two sequences"):
        query_sequence(_sequence([0, 1], "only"))


def test_training_selection_follows_the_layout() -> None:
    generic = Manifest.concat([_sequence([0, 1, 2], "a"), _sequence([0, 1, 2], "b")])
    config = follow_layout(TrainingRunConfig(), generic)
    assert (config.selection.sensor, config.selection.split) == ("lidar", "sequences")
    single = follow_layout(TrainingRunConfig(), _sequence([0, 1, 2], "a"))
    assert single.selection.split == "zones"
    explicit = TrainingRunConfig.model_validate({"selection": {"sensor": "x", "split": "all"}})
    assert follow_layout(explicit, generic).selection == explicit.selection
    # a TEMPO-VINE dataset keeps the paper's defaults
    tempo = _sequence([0, 1], "run1").replace(dataset="tempo_vine", sensor="livox")
    assert follow_layout(TrainingRunConfig(), tempo) == TrainingRunConfig()
