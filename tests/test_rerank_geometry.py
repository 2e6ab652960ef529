"""The re-ranking head's geometric input ("sc"): the pairs' Scan Context distance, checked
against a brute-force Scan Context distance written out here, through mining, training,
the search's re-ordering and the cache of the scans' matrices."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from synthetic_descriptors import place_descriptors
from vinelpr.experiments.spec import HEAD_INPUT_NAMES
from vinelpr.io import read_cloud, write_cloud
from vinelpr.models import ScanContext
from vinelpr.rerank import (
    INPUT_NAMES,
    RerankHead,
    RerankTrainConfig,
    mine_candidates,
    roc_auc,
    train_head,
)
from vinelpr.rerank import geometry as geometry_module
from vinelpr.rerank.geometry import pair_geometry, scan_context_cached
from vinelpr.retrieval import DescriptorSet, RetrievalError
from vinelpr.retrieval.index import SearchResult
from vinelpr.retrieval.ranking import rerank_search

RINGS, SECTORS = 20, 60
FAST = RerankTrainConfig(steps=300, batch_size=256, eval_every=50, progress=False)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def brute_force_distance(a: np.ndarray, b: np.ndarray) -> float:
    """1 - max over every column shift s of the mean cosine of the column pairs
    (a[:, j], b[:, j - s]) where both columns are non-empty (Kim & Kim 2018)."""
    best = -np.inf
    for shift in range(a.shape[1]):
        rolled = np.roll(b, shift, axis=1)
        sims = []
        for j in range(a.shape[1]):
            na, nb = np.linalg.norm(a[:, j]), np.linalg.norm(rolled[:, j])
            if na > 0 and nb > 0:
                sims.append(float(a[:, j] @ rolled[:, j]) / (na * nb))
        best = max(best, float(np.mean(sims)) if sims else 0.0)
    return 1.0 - best


def place_matrices(x: np.ndarray, seed: int = 0, noise: float = 0.02) -> np.ndarray:
    """(N, 20, 60) Scan Context-like matrices that change smoothly with the position x
    along a lane, each rolled by a random yaw (whole sectors) and slightly noisy."""
    rng = np.random.default_rng(seed)
    frequency = rng.uniform(0.05, 0.4, size=(RINGS, SECTORS))
    phase = rng.uniform(0, 2 * np.pi, size=(RINGS, SECTORS))
    clean = 1.5 + np.sin(frequency * np.asarray(x, float)[:, None, None] + phase)
    jitter = np.random.default_rng(seed + 1)
    noisy = clean + jitter.normal(scale=noise, size=clean.shape)
    shifts = jitter.integers(0, SECTORS, size=len(clean))
    return np.stack([np.roll(m, s, axis=1) for m, s in zip(noisy, shifts, strict=True)]).astype(
        np.float32
    )


def lane(offsets, noise_seed: int, descriptor_noise: float) -> DescriptorSet:
    """Runs along one 80 m lane, one scan per metre, noisy descriptors and exact-ish
    Scan Context matrices of their positions."""
    length = 80
    xy = np.concatenate(
        [
            np.column_stack([np.arange(length) + 0.3 * i, np.full(length, o)])
            for i, o in enumerate(offsets)
        ]
    )
    runs = np.repeat([f"run{i + 1}" for i in range(len(offsets))], length)
    desc = place_descriptors(
        xy, dim=16, length_scale=6.0, noise=descriptor_noise, noise_seed=noise_seed
    )
    matrices = place_matrices(xy[:, 0], noise=0.02)
    return DescriptorSet.from_arrays(desc, xy, runs=runs, geometry=matrices)


def test_pair_geometry_matches_the_brute_force_distance():
    rng = np.random.default_rng(3)
    base = np.abs(rng.normal(size=(6, RINGS, SECTORS))).astype(np.float32)
    base[:, :, rng.integers(0, SECTORS, 5)] = 0.0  # a few empty columns
    # candidates: the same matrices rolled by known yaws, lightly perturbed, and strangers
    rolled = np.stack([np.roll(m, 7 * i, axis=1) for i, m in enumerate(base)])
    rolled = rolled + rng.normal(scale=0.01, size=rolled.shape).astype(np.float32) * (rolled > 0)
    strangers = np.abs(rng.normal(size=(6, RINGS, SECTORS))).astype(np.float32)
    candidates = np.stack([rolled, strangers], axis=1)  # (6, 2, R, S)
    got = pair_geometry(base[:, None], candidates)
    assert got.shape == (6, 2) and got.dtype == np.float32
    for i in range(6):
        # the fast search (sector-key alignment +-3 shifts) finds the true yaw
        assert got[i, 0] == pytest.approx(brute_force_distance(base[i], rolled[i]), abs=1e-5)
        assert got[i, 1] >= brute_force_distance(base[i], strangers[i]) - 1e-5
    assert (got[:, 0] < 0.01).all() and (got[:, 1] > got[:, 0]).all()
    with pytest.raises(RetrievalError, match="Scan Context matrices"):
        pair_geometry(base[:, :5], candidates)


def test_the_head_takes_one_more_input_and_insists_on_it():
    head = RerankHead(descriptor_dim=8, inputs=["sc", "d", "q"])
    assert head.inputs == ("q", "d", "sc") and head.uses_geometry
    assert head.in_features == 17 and head.mlp[0].in_features == 17
    assert not RerankHead(descriptor_dim=8).uses_geometry
    q, d = torch.randn(4, 8), torch.randn(4, 8)
    geometry = torch.rand(4)
    features = head.features(q, d, geometry)
    torch.testing.assert_close(features, torch.cat([q, d, geometry[:, None]], dim=1))
    with pytest.raises(RetrievalError, match="Scan Context distances"):
        head(q, d)
    with pytest.raises(RetrievalError, match="Scan Context matrices"):
        head.score_candidates(q.numpy(), d.numpy()[:, None])
    assert set(HEAD_INPUT_NAMES) == set(INPUT_NAMES)


def test_score_candidates_uses_the_pairs_scan_context_distance():
    torch.manual_seed(0)
    head = RerankHead(descriptor_dim=16, inputs=["q", "d", "sc"])
    queries = lane([0.0], noise_seed=1, descriptor_noise=0.1)
    database = lane([0.4], noise_seed=2, descriptor_noise=0.1)
    ids = np.array([[0, 5, 40], [3, 2, 70]])
    q_rows = np.array([1, 60])
    scores = head.score_candidates(
        queries.descriptors[q_rows],
        database.descriptors[ids],
        queries.geometry[q_rows],
        database.geometry[ids],
    )
    distances = np.array(
        [
            [ScanContext().distance(queries.geometry[q], database.geometry[c]) for c in ids[row]]
            for row, q in enumerate(q_rows)
        ]
    )
    logits = head.candidate_logits(
        queries.descriptors[q_rows], database.descriptors[ids], distances
    )
    np.testing.assert_allclose(scores, 1 / (1 + np.exp(-logits)), rtol=1e-5)
    # the re-ordering passes each candidate's matrix on (the search's own ids)
    found = SearchResult(ids, np.zeros(ids.shape, np.float32))
    _, reordered = rerank_search(
        found,
        queries.descriptors[q_rows],
        database.descriptors,
        head,
        3,
        query_geometry=queries.geometry[q_rows],
        database_geometry=database.geometry,
    )
    np.testing.assert_allclose(np.sort(reordered, axis=1), np.sort(scores, axis=1), rtol=1e-6)
    with pytest.raises(RetrievalError, match="Scan Context matrices"):
        rerank_search(found, queries.descriptors[q_rows], database.descriptors, head, 3)


def test_mining_gives_each_pair_its_scan_context_distance():
    train = lane([0.0, 0.5], noise_seed=1, descriptor_noise=0.1)
    pairs = mine_candidates(train, k=6)
    assert pairs.geometry is not None and pairs.geometry.shape == pairs.label.shape
    for row in range(0, len(pairs), 37):
        q, c = train.geometry[pairs.query[row]], train.geometry[pairs.candidate[row]]
        assert pairs.geometry[row] == pytest.approx(ScanContext().distance(q, c), abs=1e-6)
    without = DescriptorSet.from_arrays(train.descriptors, train.positions, runs=train.runs)
    assert mine_candidates(without, k=6).geometry is None
    # a selection keeps its rows' matrices
    chosen = train.select(np.arange(10, 20))
    np.testing.assert_array_equal(chosen.geometry, train.geometry[10:20])


def test_the_geometric_cue_lifts_the_head_where_descriptors_are_weak():
    """Descriptors too noisy to tell nearby places apart; the Scan Context matrices do."""
    train = lane([0.0, 0.5, -0.5], noise_seed=1, descriptor_noise=0.6)
    held_out = lane([0.2, -0.3], noise_seed=2, descriptor_noise=0.6)
    test_pairs = mine_candidates(held_out, k=30)
    aucs = {}
    for inputs in (("q", "d"), ("q", "d", "sc")):
        head, _ = train_head(mine_candidates(train, k=30), inputs=inputs, config=FAST)
        with torch.no_grad():
            desc = torch.from_numpy(held_out.descriptors)
            geometry = torch.from_numpy(test_pairs.geometry) if head.uses_geometry else None
            logits = head(desc[test_pairs.query], desc[test_pairs.candidate], geometry).numpy()
        aucs[inputs] = roc_auc(logits, test_pairs.label)
    assert aucs[("q", "d", "sc")] > 0.95
    assert aucs[("q", "d", "sc")] > aucs[("q", "d")] + 0.05
    plain = mine_candidates(
        DescriptorSet.from_arrays(train.descriptors, train.positions, runs=train.runs), k=30
    )
    with pytest.raises(RetrievalError, match="without Scan Context matrices"):
        train_head(plain, inputs=("q", "d", "sc"), config=FAST)


class _Scans:
    """The one column of a manifest that the cache reads."""

    def __init__(self, paths):
        self.paths = [str(p) for p in paths]

    def column(self, name):
        assert name == "path"
        return np.asarray(self.paths)


def test_scan_context_cache_is_reused_and_follows_the_files(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    paths = []
    for i in range(3):
        path = tmp_path / f"scan{i}.npz"
        write_cloud(path, rng.uniform(-20, 20, size=(500, 3)).astype(np.float32))
        paths.append(path)
    scans = _Scans(paths)
    first = scan_context_cached(scans, tmp_path / "cache")
    expected = np.stack([ScanContext().describe(read_cloud(p)) for p in paths])
    np.testing.assert_allclose(first, expected)
    calls = []
    original = geometry_module.scan_context_matrices
    monkeypatch.setattr(
        geometry_module,
        "scan_context_matrices",
        lambda p, progress=False: calls.append(p) or original(p, progress),
    )
    np.testing.assert_array_equal(scan_context_cached(scans, tmp_path / "cache"), first)
    assert calls == []  # read back, not recomputed
    write_cloud(paths[1], rng.uniform(-5, 5, size=(300, 3)).astype(np.float32))
    again = scan_context_cached(scans, tmp_path / "cache")
    assert len(calls) == 1 and not np.array_equal(again[1], first[1])
    np.testing.assert_array_equal(again[0], first[0])
