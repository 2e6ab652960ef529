"""Training augmentation: each transform against its definition, seeding, batch splits."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.errors import ConfigError
from vinelpr.training import AugmentConfig, Augmenter
from vinelpr.training.augment import (
    batch_flip,
    batch_rotation,
    jitter,
    remove_random_block,
    remove_random_points,
    translate,
)


def _cloud(n: int = 2000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-0.3, 0.3, (n, 3)) * [1.0, 0.5, 0.05]
    return np.column_stack([xyz, rng.uniform(0, 255, n)]).astype(np.float32)


def test_jitter_is_clipped_gaussian_noise() -> None:
    cloud = _cloud(50_000)
    out = jitter(cloud, sigma=0.001, clip=0.002, rng=np.random.default_rng(1))
    delta = (out[:, :3] - cloud[:, :3]).astype(np.float64)
    assert np.abs(delta).max() <= 0.002 + 1e-6
    at_clip = np.mean(np.abs(delta) > 0.002 - 1e-6)
    assert at_clip == pytest.approx(0.0455, abs=0.005)  # P(|z| > 2) for z ~ N(0, 1)
    assert np.array_equal(out[:, 3], cloud[:, 3])  # intensity untouched


def test_remove_random_points_keeps_an_ordered_subset() -> None:
    cloud = _cloud(1000)
    fractions = []
    rng = np.random.default_rng(12)
    for _ in range(200):
        out = remove_random_points(cloud, 0.1, rng)
        index = np.flatnonzero(np.isin(cloud[:, 0], out[:, 0]))
        assert np.array_equal(cloud[index], out)  # rows kept, in their order
        fractions.append(1 - len(out) / len(cloud))
    assert 0.0 <= min(fractions) and max(fractions) < 0.1
    assert np.mean(fractions) == pytest.approx(0.05, abs=0.01)  # U(0, 0.1)


def test_translation_moves_every_point_alike() -> None:
    cloud = _cloud(100)
    shifts = []
    rng = np.random.default_rng(13)
    for _ in range(400):
        out = translate(cloud, 0.01, rng)
        delta = out[:, :3] - cloud[:, :3]
        assert np.allclose(delta, delta[0], atol=1e-6)
        shifts.append(delta[0])
    assert np.std(shifts, axis=0) == pytest.approx([0.01] * 3, rel=0.15)


def test_random_block_removes_one_axis_aligned_box() -> None:
    cloud = _cloud(4000)
    span = cloud[:, :2].max(axis=0) - cloud[:, :2].min(axis=0)
    removed_runs = 0
    rng = np.random.default_rng(11)
    for _ in range(300):
        out = remove_random_block(cloud, 0.4, (0.02, 0.33), (0.3, 3.3), rng)
        if len(out) == len(cloud):
            continue
        removed_runs += 1
        gone = cloud[~np.isin(cloud[:, 0], out[:, 0])]
        low, high = gone[:, :2].min(axis=0), gone[:, :2].max(axis=0)
        inside = np.all((out[:, :2] > low) & (out[:, :2] < high), axis=1)
        assert not inside.any()  # no kept point inside the removed box
        assert np.prod(high - low) <= 0.33 * np.prod(span) + 1e-9
    assert removed_runs / 300 == pytest.approx(0.4, abs=0.08)


def test_batch_rotation_and_flip_are_shared_by_the_batch() -> None:
    clouds = [_cloud(50, seed) for seed in range(3)]
    angles = []
    rng = np.random.default_rng(14)
    for _ in range(200):
        out = batch_rotation(clouds, 5.0, rng)
        per_cloud = []
        for before, after in zip(clouds, out, strict=True):
            assert np.allclose(after[:, 2:], before[:, 2:])  # z and intensity kept
            a = np.arctan2(after[:, 1], after[:, 0]) - np.arctan2(before[:, 1], before[:, 0])
            per_cloud.append(np.angle(np.exp(1j * a)).mean())
        assert np.allclose(per_cloud, per_cloud[0], atol=1e-5)
        angles.append(np.rad2deg(per_cloud[0]))
    assert max(np.abs(angles)) <= 5.0 + 1e-4 and max(np.abs(angles)) > 4.0
    counts = {"x": 0, "y": 0, "none": 0}
    for _ in range(2000):
        out = batch_flip(clouds, 0.25, 0.25, rng)
        flipped_x = [np.allclose(o[:, 0], -c[:, 0]) for o, c in zip(out, clouds, strict=True)]
        flipped_y = [np.allclose(o[:, 1], -c[:, 1]) for o, c in zip(out, clouds, strict=True)]
        assert len(set(flipped_x)) == 1 and len(set(flipped_y)) == 1
        counts["x" if flipped_x[0] else "y" if flipped_y[0] else "none"] += 1
    assert counts["x"] / 2000 == pytest.approx(0.25, abs=0.03)
    assert counts["y"] / 2000 == pytest.approx(0.25, abs=0.03)


def test_augmenter_is_seeded_by_position_not_by_batch_split() -> None:
    clouds = [_cloud(300, seed) for seed in range(4)]
    augmenter = Augmenter(AugmentConfig(), seed=7)
    whole = augmenter.batch(clouds, epoch=2, batch=5, positions=[0, 1, 2, 3])
    halves = augmenter.batch(clouds[:2], 2, 5, [0, 1]) + augmenter.batch(clouds[2:], 2, 5, [2, 3])
    assert all(np.array_equal(a, b) for a, b in zip(whole, halves, strict=True))
    other = augmenter.batch(clouds, epoch=3, batch=5, positions=[0, 1, 2, 3])
    assert not np.array_equal(whole[0], other[0])
    assert not np.array_equal(whole[0], clouds[0])
    again = Augmenter(AugmentConfig(), seed=7).batch(clouds, 2, 5, [0, 1, 2, 3])
    assert all(np.array_equal(a, b) for a, b in zip(whole, again, strict=True))


def test_disabled_augmentation_returns_copies() -> None:
    clouds = [_cloud(30)]
    out = Augmenter(AugmentConfig(enabled=False)).batch(clouds, 0, 0, [0])
    assert np.array_equal(out[0], clouds[0]) and out[0] is not clouds[0]


def test_augment_config_defaults_are_the_papers_and_are_checked() -> None:
    from vinelpr.config import validate_config

    c = AugmentConfig()
    assert (c.jitter_sigma, c.jitter_clip, c.remove_points_max, c.translation_sigma) == (
        0.001,
        0.002,
        0.1,
        0.01,
    )
    assert (c.block_p, c.block_scale, c.block_ratio) == (0.4, (0.02, 0.33), (0.3, 3.3))
    assert (c.rotation_max_deg, c.flip_x_p, c.flip_y_p) == (5.0, 0.25, 0.25)
    with pytest.raises(ConfigError, match="flip_x_p"):
        validate_config({"flip_x_p": 0.8, "flip_y_p": 0.5}, AugmentConfig)
