"""Heterogeneous early fusion: bands, transform, one point per voxel, order, N-sensor form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from vinelpr.errors import CalibrationError
from vinelpr.fusion import (
    FusionError,
    RangeBand,
    early_fusion,
    fuse_livox_velodyne,
    pair_by_timestamp,
)
from vinelpr.fusion.early import point_range
from vinelpr.geometry import transform_points
from vinelpr.preprocess import EmptyCloudError, clean_cloud, voxel_downsample
from vinelpr.preprocess.voxel import group_by_voxel

VOXEL = 0.1


def rotation_z(angle: float, translation: tuple[float, float, float]) -> np.ndarray:
    matrix = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    matrix[:2, :2] = [[c, -s], [s, c]]
    matrix[:3, 3] = translation
    return matrix


def random_cloud(rng: np.random.Generator, n: int, spread: float) -> np.ndarray:
    xyz = rng.uniform(-spread, spread, size=(n, 3))
    xyz[:, 2] *= 0.1
    intensity = rng.uniform(0, 255, size=(n, 1))
    return np.hstack([xyz, intensity]).astype(np.float32)


cloud_seeds = st.integers(min_value=0, max_value=2**31 - 1)


def reference_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Straightforward np.unique voxel centroids, sorted lexicographically."""
    keys = np.floor(points[:, :3].astype(np.float64) / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((counts.shape[0], points.shape[1]))
    np.add.at(sums, inverse.ravel(), points.astype(np.float64))
    return sums / counts[:, None]


def test_voxel_downsample_matches_np_unique_reference() -> None:
    rng = np.random.default_rng(3)
    points = random_cloud(rng, 3000, 4.0)
    ours = voxel_downsample(points, VOXEL)
    ref = reference_downsample(points, VOXEL)
    order_ours = np.lexsort(np.floor(ours[:, :3] / VOXEL).T[::-1])
    assert ours.shape == ref.shape
    np.testing.assert_allclose(ours[order_ours], ref, rtol=0, atol=1e-4)


def test_voxel_downsample_hand_example() -> None:
    points = np.array(
        [[0.01, 0.01, 0.01, 10], [0.09, 0.03, 0.05, 20], [0.15, 0.0, 0.0, 30]], dtype=np.float32
    )
    out = voxel_downsample(points, VOXEL)
    np.testing.assert_allclose(out, [[0.05, 0.02, 0.03, 15], [0.15, 0.0, 0.0, 30]], atol=1e-6)


def test_clean_drops_nonfinite_zero_near_and_far() -> None:
    points = np.array(
        [
            [np.nan, 0, 0, 1],
            [1, 2, np.inf, 1],
            [0, 0, 0, 5],
            [0.1, 0.1, 0.1, 1],  # 3-D range 0.17 < 0.5
            [70, 0, 0, 1],  # horizontal range 70 > 60
            [3, 4, 50, 1],  # horizontal 5 m: kept although 3-D range is 50 m
            [2, 0, 0, np.nan],  # non-finite intensity
        ],
        dtype=np.float32,
    )
    kept, report = clean_cloud(points, min_range=0.5, max_range=60.0)
    np.testing.assert_array_equal(kept, [[3, 4, 50, 1]])
    assert (report.num_nonfinite, report.num_zero) == (3, 1)
    assert (report.num_too_close, report.num_too_far, report.num_kept) == (1, 1, 1)


def test_empty_and_nan_clouds_are_clear_errors() -> None:
    good = random_cloud(np.random.default_rng(0), 100, 20.0)
    with pytest.raises(EmptyCloudError, match="livox"):
        fuse_livox_velodyne(np.zeros((0, 4), np.float32), good, np.eye(4))
    with pytest.raises(EmptyCloudError, match="velodyne"):
        fuse_livox_velodyne(good, np.full((5, 4), np.nan, np.float32), np.eye(4))
    with pytest.raises(FusionError):
        fuse_livox_velodyne(good, good, np.eye(4), voxel_size=0.0)


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        (np.diag([1.0, 1.0, 2.0, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "determinant"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
        (np.eye(3), "4x4"),
        (np.full((4, 4), np.nan), "NaN"),
    ],
)
def test_non_rigid_extrinsic_is_rejected(matrix: np.ndarray, message: str) -> None:
    cloud = random_cloud(np.random.default_rng(1), 200, 20.0)
    with pytest.raises(CalibrationError, match=message):
        fuse_livox_velodyne(cloud, cloud, matrix)


@settings(max_examples=25, deadline=None)
@given(seed=cloud_seeds, split=st.floats(3.0, 15.0), mode=st.sampled_from(["xy", "xyz"]))
def test_points_lie_in_their_band_up_to_the_voxel(seed: int, split: float, mode: str) -> None:
    rng = np.random.default_rng(seed)
    livox, velodyne = random_cloud(rng, 1500, 20.0), random_cloud(rng, 1500, 30.0)
    extrinsic = rotation_z(rng.uniform(-math.pi, math.pi), tuple(rng.uniform(-1, 1, 3)))
    fused = fuse_livox_velodyne(livox, velodyne, extrinsic, split, VOXEL, mode)
    xyz = fused.points.astype(np.float64)
    ranges = np.hypot(xyz[:, 0], xyz[:, 1]) if mode == "xy" else np.linalg.norm(xyz, axis=1)
    slack = VOXEL * math.sqrt(3)
    assert np.all(ranges[fused.source == 0] < split + slack)
    assert np.all(ranges[fused.source == 1] >= split - slack)
    assert set(np.unique(fused.source)) <= {0, 1}


@settings(max_examples=25, deadline=None)
@given(seed=cloud_seeds)
def test_one_point_per_occupied_voxel_and_order_independence(seed: int) -> None:
    rng = np.random.default_rng(seed)
    livox, velodyne = random_cloud(rng, 1200, 15.0), random_cloud(rng, 1200, 30.0)
    extrinsic = rotation_z(0.3, (0.2, -0.1, 0.4))
    fused = fuse_livox_velodyne(livox, velodyne, extrinsic)
    voxels = np.floor(fused.points.astype(np.float64) / VOXEL).astype(np.int64)
    assert np.unique(voxels, axis=0).shape[0] == len(fused)
    shuffled = fuse_livox_velodyne(
        livox[rng.permutation(len(livox))], velodyne[rng.permutation(len(velodyne))], extrinsic
    )
    np.testing.assert_allclose(shuffled.points, fused.points, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(shuffled.source, fused.source)


@settings(max_examples=20, deadline=None)
@given(seed=cloud_seeds)
def test_velodyne_points_are_the_transformed_input(seed: int) -> None:
    rng = np.random.default_rng(seed)
    velodyne = random_cloud(rng, 2000, 30.0)
    # A Livox cloud that only covers the near band, far from the Velodyne points.
    livox = np.array([[1.0, 0.0, 0.0, 1.0]], dtype=np.float32)
    extrinsic = rotation_z(rng.uniform(-math.pi, math.pi), tuple(rng.uniform(-2, 2, 3)))
    fused = fuse_livox_velodyne(livox, velodyne, extrinsic, split_range=10.0)
    kept, _ = clean_cloud(velodyne)
    manual = kept[:, :3].astype(np.float64) @ extrinsic[:3, :3].T + extrinsic[:3, 3]
    manual = manual[np.hypot(manual[:, 0], manual[:, 1]) >= 10.0 + VOXEL]
    distance, _ = cKDTree(fused.points[fused.source == 1]).query(manual)
    # Two downsamplings each move a point by at most a voxel diagonal.
    assert distance.max() <= 2 * VOXEL * math.sqrt(3)


@settings(max_examples=20, deadline=None)
@given(seed=cloud_seeds, split=st.floats(2.0, 20.0))
def test_n_sensor_call_with_two_bands_equals_two_sensor_call(seed: int, split: float) -> None:
    rng = np.random.default_rng(seed)
    livox, velodyne = random_cloud(rng, 1000, 20.0), random_cloud(rng, 1000, 30.0)
    extrinsic = rotation_z(-0.7, (0.5, 0.0, -0.2))
    pair = fuse_livox_velodyne(livox, velodyne, extrinsic, split_range=split)
    general = early_fusion(
        [livox, velodyne], [np.eye(4), extrinsic], [(0.0, split), (split, math.inf)], VOXEL
    )
    np.testing.assert_array_equal(general.points, pair.points)
    np.testing.assert_array_equal(general.source, pair.source)


def _fusion_without_prefilter(clouds, extrinsics, bands, voxel, range_mode):
    """Early fusion as METHOD.md states it, every cleaned point downsampled: per sensor
    clean, downsample, transform, keep the centroids in its band; then the union
    downsampled, each voxel's source its majority (ties to the lower index)."""
    parts, sources = [], []
    for index, (cloud, matrix, (r_min, r_max)) in enumerate(
        zip(clouds, extrinsics, bands, strict=True)
    ):
        cleaned, _ = clean_cloud(cloud)
        xyz = voxel_downsample(cleaned[:, :3], voxel)
        if matrix is not None:
            xyz = transform_points(xyz, matrix)
        ranges = point_range(xyz, range_mode)
        keep = (ranges >= r_min) & (ranges < r_max)
        parts.append(xyz[keep])
        sources.append(np.full(int(keep.sum()), index))
    union, source = np.concatenate(parts), np.concatenate(sources)
    groups = group_by_voxel(union, voxel)
    votes = np.zeros((len(groups), len(clouds)), dtype=np.int64)
    np.add.at(votes, (groups.inverse, source), 1)
    return voxel_downsample(union, voxel, groups), votes.argmax(axis=1)


@settings(max_examples=25, deadline=None)
@given(
    seed=cloud_seeds,
    split=st.floats(2.0, 12.0),
    voxel=st.sampled_from([0.05, 0.1, 0.3]),
    range_mode=st.sampled_from(["xy", "xyz"]),
)
def test_points_far_outside_their_band_dropped_first_change_nothing(
    seed: int, split: float, voxel: float, range_mode: str
) -> None:
    """The points that lie farther than a voxel's diagonal outside their sensor's band
    are dropped before the downsampling: the fused cloud is, bit for bit, the one made
    from every point, with many points around the band's edges in both frames."""
    rng = np.random.default_rng(seed)
    extrinsic = rotation_z(rng.uniform(-math.pi, math.pi), tuple(rng.uniform(-1, 1, 3)))
    clouds = []
    for spread in (20.0, 30.0):
        cloud = random_cloud(rng, 1500, spread)
        angle = rng.uniform(-math.pi, math.pi, 1500)
        radius = split + rng.normal(0.0, 2 * voxel, 1500)  # around the edge, in this frame
        cloud[:1500, 0], cloud[:1500, 1] = radius * np.cos(angle), radius * np.sin(angle)
        clouds.append(np.vstack([cloud, random_cloud(rng, 1500, spread)]))
    # the Velodyne's edge points around the split in the common frame as well
    inverse = np.linalg.inv(extrinsic)
    angle = rng.uniform(-math.pi, math.pi, 800)
    radius = split + rng.normal(0.0, 2 * voxel, 800)
    ring = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(800)])
    ring = transform_points(ring, inverse).astype(np.float32)
    clouds[1] = np.vstack([clouds[1], np.hstack([ring, np.ones((800, 1), np.float32)])])
    bands = [(0.0, split), (split, math.inf)]
    fused = early_fusion(
        clouds, [None, extrinsic], bands, voxel, range_mode=range_mode, names=["l", "v"]
    )
    points, source = _fusion_without_prefilter(clouds, [None, extrinsic], bands, voxel, range_mode)
    np.testing.assert_array_equal(fused.points, points)
    np.testing.assert_array_equal(fused.source, source)
    assert 0 < (fused.source == 1).sum() < len(fused)


def test_three_sensor_bands_and_counts() -> None:
    rng = np.random.default_rng(5)
    clouds = [random_cloud(rng, 3000, 40.0) for _ in range(3)]
    bands = [RangeBand(0, 5), RangeBand(5, 15), RangeBand(15, math.inf)]
    fused = early_fusion(clouds, [None, None, None], bands, 0.2, names=["a", "b", "c"])
    counts = fused.counts_per_source()
    assert counts.shape == (3,) and counts.sum() == len(fused)
    assert all(c > 0 for c in counts)
    assert fused.points_in_band[0] < fused.points_in_band[2]
    with pytest.raises(FusionError, match="3 clouds, 2 extrinsics"):
        early_fusion(clouds, [None, None], bands, 0.2)
    with pytest.raises(FusionError, match="invalid range band"):
        RangeBand(5, 5)


def test_pairing_nearest_within_tolerance() -> None:
    ms = 1_000_000
    livox = np.array([0, 100, 200, 300, 400]) * ms
    velodyne = np.array([390, 12, 140, 1000, 249]) * ms
    pairing = pair_by_timestamp(livox, velodyne, tolerance_s=0.05)
    # 0 -> 12 (12 ms), 100 -> 140 (40 ms), 200 -> 249 (49 ms), 300 -> none (51 ms), 400 -> 390.
    np.testing.assert_array_equal(pairing.reference, [0, 1, 2, 4])
    np.testing.assert_array_equal(pairing.partner, [1, 2, 4, 0])
    np.testing.assert_array_equal(pairing.offset_ns, [12 * ms, 40 * ms, 49 * ms, -10 * ms])
    np.testing.assert_array_equal(pairing.unpaired_reference, [3])
    np.testing.assert_array_equal(pairing.unused_partner, [3])
    assert "4 pairs" in pairing.summary()


def test_pairing_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    a = np.sort(rng.integers(0, 10**10, 300))
    b = rng.integers(0, 10**10, 250)
    pairing = pair_by_timestamp(a, b, tolerance_s=0.02)
    gaps = np.abs(a[:, None] - b[None, :])
    best = gaps.min(axis=1)
    expected = np.flatnonzero(best <= 20_000_000)
    np.testing.assert_array_equal(pairing.reference, expected)
    np.testing.assert_array_equal(gaps[pairing.reference, pairing.partner], best[expected])
    empty = pair_by_timestamp(a, np.zeros(0, np.int64))
    assert len(empty) == 0 and empty.unpaired_reference.shape == (300,)
