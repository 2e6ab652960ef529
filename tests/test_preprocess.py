"""Backbone preprocessing and the on-disk cache of preprocessed clouds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vinelpr.config import PreprocessConfig
from vinelpr.preprocess import EmptyCloudError
from vinelpr.preprocess.backbone import (
    ModelInput,
    ModelInputConfig,
    _content_seed,
    normalize_cloud,
    preprocess_cloud,
    sample_fixed_size,
)
from vinelpr.preprocess.cache import CloudCache


def vineyard_like(n: int = 5000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack(
        [rng.uniform(-80, 80, n), rng.uniform(-80, 80, n), rng.uniform(-1.5, 2.0, n)]
    )
    return np.column_stack([xyz, rng.uniform(0, 255, n)]).astype(np.float32)


def test_normalize_hand_example() -> None:
    points = np.array([[10, 0, 0, 7], [20, 0, 3, 9], [70, 0, 0, 1]], dtype=np.float32)
    out = normalize_cloud(points, max_range=60.0, scale=60.0)
    # The 70 m point is removed; the mean of the other two is (15, 0, 1.5).
    np.testing.assert_allclose(
        out, [[-5 / 60, 0, -1.5 / 60, 7], [5 / 60, 0, 1.5 / 60, 9]], atol=1e-7
    )
    with pytest.raises(EmptyCloudError):
        normalize_cloud(points[2:], max_range=60.0)


def test_sparse_input_matches_brute_force_quantisation() -> None:
    points = vineyard_like()
    result = preprocess_cloud(points)
    assert result.kind == "sparse" and result.coords.dtype == np.int32
    keep = np.hypot(points[:, 0], points[:, 1]) < 60.0
    kept = points[keep, :3].astype(np.float64)
    normalized = (kept - kept.mean(axis=0)) / 60.0
    expected = np.unique(np.floor(normalized / 0.01).astype(np.int64), axis=0)
    got = result.coords[np.lexsort(result.coords.T[::-1])]
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(result.feats, np.ones((len(expected), 1), np.float32))
    # 0.01 normalised units = 0.6 m: the extent of the normalised cloud is about 2 units.
    assert np.abs(result.coords).max() <= 101


def test_extent_scaling_hand_example() -> None:
    """The benchmark normalisation: centred, then divided by the largest |coordinate|."""
    points = np.array([[10, 0, 0], [20, 4, 3], [30, -4, 0], [150, 0, 0]], np.float32)
    out = normalize_cloud(points, max_range=100.0, scaling="extent")
    # 150 m is cut; the mean of the rest is (20, 0, 1); the largest |offset| is 10 (x).
    np.testing.assert_allclose(
        out, [[-1.0, 0.0, -0.1], [0.0, 0.4, 0.2], [1.0, -0.4, -0.1]], atol=1e-6
    )
    assert np.abs(out).max() == pytest.approx(1.0)
    single = normalize_cloud(points[:1], max_range=100.0, scaling="extent")
    np.testing.assert_array_equal(single, [[0.0, 0.0, 0.0]])  # no extent: no division by 0


def test_benchmark_input_samples_then_quantises_in_the_unit_box() -> None:
    """sample_points takes the same points of a scan every time, before centring, and
    the training path (normalise, then quantise) gives exactly the evaluation input."""
    from vinelpr.training.data import input_from_normalized, normalized_cloud

    points = vineyard_like(9000)
    cloud = PreprocessConfig(max_range=100.0, scaling="extent", sample_points=4096)
    config = ModelInputConfig(cloud=cloud)
    result = preprocess_cloud(points, config)
    again = preprocess_cloud(points, config)
    np.testing.assert_array_equal(result.coords, again.coords)
    normalized = normalized_cloud(points, config)
    assert normalized.shape == (4096, 3)
    assert np.abs(normalized).max() == pytest.approx(1.0)
    # by hand: the 100 m cut, 4096 rows drawn with the scan's content seed, one centring
    # and the largest |coordinate| as the scale
    kept = points[np.hypot(points[:, 0], points[:, 1]) < 100.0, :3]
    sampled = sample_fixed_size(kept, 4096, _content_seed(kept)).astype(np.float64)
    centred = sampled - sampled.mean(axis=0)
    np.testing.assert_allclose(normalized, centred / np.abs(centred).max(), atol=1e-6)
    training = input_from_normalized(normalized, config)
    np.testing.assert_array_equal(training.coords, result.coords)
    assert len(result.coords) <= 4096
    assert np.abs(result.coords).max() <= 100  # floor(+-1 / 0.01)


def test_intensity_feature_is_the_voxel_mean() -> None:
    points = np.array(
        [[1.0, 1.0, 0.1, 51.0], [1.0, 1.0, 0.101, 153.0], [30.0, 0.0, 0.5, 255.0]], np.float32
    )
    config = ModelInputConfig(cloud=PreprocessConfig(use_intensity=True))
    result = preprocess_cloud(points, config)
    assert result.feats.shape == (2, 1)
    np.testing.assert_allclose(np.sort(result.feats[:, 0]), [102 / 255, 1.0], atol=1e-6)


def test_range_feature_is_the_voxel_mean_range_before_centring() -> None:
    # two points share a voxel at about 1.4 m from the sensor, one lies at 30 m
    points = np.array(
        [[1.0, 1.0, 0.1, 51.0], [1.0, 1.001, 0.101, 153.0], [30.0, 0.0, 0.5, 255.0]], np.float32
    )
    config = ModelInputConfig(cloud=PreprocessConfig(use_range=True))
    result = preprocess_cloud(points, config)
    near = (np.hypot(1.0, 1.0) + np.hypot(1.0, 1.001)) / 2 / 60.0
    np.testing.assert_allclose(np.sort(result.feats[:, 0]), [near, 30.0 / 60.0], atol=1e-6)
    # the training path (normalise, augment, quantise) carries the same feature
    from vinelpr.training.data import input_from_normalized, normalized_cloud

    normalized = normalized_cloud(points, config)
    shifted = normalized.copy()
    shifted[:, :3] += 0.003  # a translation moves the voxels, never the sensor's range
    moved = input_from_normalized(shifted, config)
    np.testing.assert_allclose(np.sort(moved.feats[:, 0]), np.sort(result.feats[:, 0]), atol=1e-6)
    with pytest.raises(ValueError, match="one input feature"):
        PreprocessConfig(use_intensity=True, use_range=True)


def test_points_input_has_fixed_size_and_is_reproducible() -> None:
    config = ModelInputConfig(kind="points", num_points=4096)
    big = preprocess_cloud(vineyard_like(9000), config)
    small = preprocess_cloud(vineyard_like(1000), config)
    assert big.points.shape == (4096, 3) and small.points.shape == (4096, 3)
    again = preprocess_cloud(vineyard_like(9000), config)
    np.testing.assert_array_equal(big.points, again.points)
    rows = np.arange(10, dtype=np.float32)[:, None]
    subset = sample_fixed_size(rows, 4)
    assert len(np.unique(subset)) == 4
    padded = sample_fixed_size(rows, 15)
    assert set(np.unique(padded)) == set(range(10))


def test_scancontext_input_is_half_metre_downsampled() -> None:
    config = ModelInputConfig(kind="scancontext")
    result = preprocess_cloud(vineyard_like(), config)
    voxels = np.floor(result.points / 0.5).astype(np.int64)
    assert np.unique(voxels, axis=0).shape[0] == result.points.shape[0]


def test_cache_hit_miss_and_rebuild_of_corrupt_entry(tmp_path: Path) -> None:
    source = tmp_path / "scan.bin"
    source.write_bytes(b"x" * 16)
    cache = CloudCache(tmp_path / "cache", ModelInputConfig())
    calls = []

    def compute() -> dict[str, np.ndarray]:
        calls.append(1)
        return {"coords": np.arange(6, dtype=np.int32).reshape(2, 3)}

    first = cache.get_or_compute(source, compute)
    second = cache.get_or_compute(source, compute)
    np.testing.assert_array_equal(first["coords"], second["coords"])
    assert len(calls) == 1 and (cache.stats.hits, cache.stats.misses) == (1, 1)

    entry = cache.entry_path(source)
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])  # a partial write
    third = cache.get_or_compute(source, compute)
    np.testing.assert_array_equal(third["coords"], first["coords"])
    assert len(calls) == 2 and cache.stats.rebuilt == 1

    source.write_bytes(b"y" * 32)  # the source changed: the entry is stale
    cache.get_or_compute(source, compute)
    assert len(calls) == 3


def test_cache_key_depends_on_config_and_clear_is_scoped(tmp_path: Path) -> None:
    source = tmp_path / "scan.bin"
    source.write_bytes(b"x")
    root = tmp_path / "cache"
    a = CloudCache(root, ModelInputConfig())
    b = CloudCache(root, ModelInputConfig(kind="points"))
    assert a.entry_path(source) != b.entry_path(source)
    a.store(source, {"x": np.zeros(3)})
    b.store(source, {"x": np.ones(3)})
    assert b.load(source)["x"].tolist() == [1, 1, 1]
    (root / "keep-me.txt").write_text("user file")
    (root / "notes").mkdir()
    info = CloudCache.info(root)
    assert info.total_entries == 2 and len(info.entries) == 2
    assert "2 entries" in info.format()
    assert CloudCache.clear(root) == 2
    assert CloudCache.info(root).total_entries == 0
    assert (root / "keep-me.txt").exists() and (root / "notes").is_dir()


def test_model_input_round_trips_through_arrays() -> None:
    result = preprocess_cloud(vineyard_like(500))
    back = ModelInput.from_arrays(result.kind, result.arrays())
    np.testing.assert_array_equal(back.coords, result.coords)
    assert back.points is None
