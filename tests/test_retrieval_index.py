"""Descriptor indexes against a dense brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest

import vinelpr.retrieval.index as index_module
from vinelpr.retrieval import IndexConfig, RetrievalError, build_index, faiss_available

EXACT_KINDS = ["exact", "numpy", "torch"]


def dense_reference(db: np.ndarray, queries: np.ndarray, k: int):
    """Full float64 distance matrix, stable sort by (distance, index)."""
    d2 = ((queries[:, None, :].astype(np.float64) - db[None].astype(np.float64)) ** 2).sum(-1)
    order = np.argsort(d2, axis=1, kind="stable")[:, :k]
    return order, np.sqrt(np.take_along_axis(d2, order, axis=1))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(3)
    db = rng.normal(size=(700, 24)).astype(np.float32)
    queries = rng.normal(size=(300, 24)).astype(np.float32)
    return db, queries


@pytest.mark.parametrize("kind", EXACT_KINDS)
def test_exact_backends_match_dense_reference(kind, data):
    db, queries = data
    found = build_index(db, kind, block=64).search(queries, 10)
    ids, dist = dense_reference(db, queries, 10)
    np.testing.assert_array_equal(found.ids, ids)
    np.testing.assert_allclose(found.distances, dist, rtol=1e-4, atol=1e-4)
    assert found.ids.dtype == np.int64 and found.distances.dtype == np.float32
    assert found.k == 10 and len(found) == 300


@pytest.mark.parametrize("kind", EXACT_KINDS)
def test_ties_at_the_kth_place_take_the_lower_ids(kind):
    # 6 equal descriptors, then a nearer one at the end: the top 4 must be 9, 0, 1, 2.
    db = np.zeros((10, 3), dtype=np.float32)
    db[:6] = 1.0
    db[6:9] = 5.0
    db[9] = 0.5
    found = build_index(db, kind).search(np.zeros((25, 3), np.float32), 4)
    assert (found.ids == [9, 0, 1, 2]).all()
    np.testing.assert_allclose(found.distances[0], np.sqrt([0.75, 3, 3, 3]), rtol=1e-6)


@pytest.mark.parametrize("kind", [*EXACT_KINDS, "hnsw", "ivf"])
def test_small_database_is_padded(kind):
    db = np.arange(6, dtype=np.float32).reshape(3, 2)
    found = build_index(db, kind).search(np.zeros((2, 2), np.float32), 5)
    assert found.ids.tolist() == [[0, 1, 2, -1, -1]] * 2
    assert np.isinf(found.distances[:, 3:]).all()


@pytest.mark.skipif(not faiss_available(), reason="faiss not installed")
def test_ivf_probing_every_list_is_exact(data):
    db, queries = data
    found = build_index(db, IndexConfig(kind="ivf", ivf_nlist=8, ivf_nprobe=8)).search(queries, 5)
    np.testing.assert_array_equal(found.ids, dense_reference(db, queries, 5)[0])


@pytest.mark.skipif(not faiss_available(), reason="faiss not installed")
def test_hnsw_finds_most_true_neighbours(data):
    db, queries = data
    found = build_index(db, "hnsw", hnsw_m=16).search(queries, 10)
    truth = dense_reference(db, queries, 10)[0]
    recall = np.mean([len(set(a) & set(b)) / 10 for a, b in zip(found.ids, truth, strict=True)])
    assert recall > 0.9
    assert (np.diff(found.distances, axis=1) >= 0).all()


def _cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


@pytest.mark.gpu
@pytest.mark.skipif(not _cuda_available(), reason="needs a CUDA device")
def test_torch_index_on_the_gpu_matches_the_reference(data):
    db, queries = data
    built = build_index(db, "torch", device="cuda")
    assert built.backend == "torch-cuda"
    found = built.search(queries, 10)
    ids, dist = dense_reference(db, queries, 10)
    np.testing.assert_array_equal(found.ids, ids)
    np.testing.assert_allclose(found.distances, dist, rtol=1e-3, atol=1e-3)


def test_without_faiss_falls_back_to_numpy_with_a_warning(monkeypatch, data):
    monkeypatch.setattr(index_module, "faiss_available", lambda: False)
    db, queries = data
    with pytest.warns(RuntimeWarning, match="faiss is not installed"):
        built = build_index(db, "hnsw")
    assert built.backend == "numpy"
    np.testing.assert_array_equal(built.search(queries, 3).ids, dense_reference(db, queries, 3)[0])


def test_bad_requests_are_errors(data):
    db, _ = data
    with pytest.raises(RetrievalError, match="kind"):
        build_index(db, "annoy")
    with pytest.raises(RetrievalError, match="option"):
        build_index(db, "exact", nprobes=3)
    with pytest.raises(RetrievalError, match=">= 1"):
        IndexConfig(hnsw_m=0)
    built = build_index(db, "numpy")
    with pytest.raises(RetrievalError, match="dimension"):
        built.search(np.zeros((1, 5)), 3)
    with pytest.raises(RetrievalError, match="k must be"):
        built.search(np.zeros((1, 24)), 0)
    with pytest.raises(RetrievalError, match="NaN"):
        build_index(np.full((2, 3), np.inf), "numpy")
    with pytest.raises(RetrievalError, match="numeric"):
        build_index(np.array([["a", "b"]]), "numpy")
