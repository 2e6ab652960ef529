"""Training augmentation of normalised clouds (METHOD.md section 4, MinkLoc3D's aug mode 1).

Every function takes a Generator and returns a new array (rows x, y, z[, extra columns];
only x, y, z are moved). :class:`Augmenter` draws its generators from
``(seed, epoch, batch, position in batch)``, so the augmentation of a cloud does not
depend on how a batch is split over chunks or processes, and a resumed run repeats it.
Augmentation is used by the training loop only; validation and evaluation never call it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vinelpr.training.config import AugmentConfig

__all__ = [
    "Augmenter",
    "batch_flip",
    "batch_rotation",
    "jitter",
    "remove_random_block",
    "remove_random_points",
    "translate",
]


def jitter(points: np.ndarray, sigma: float, clip: float, rng: np.random.Generator) -> np.ndarray:
    """Add N(0, sigma) noise, clipped to +-clip, to every coordinate."""
    out = points.copy()
    noise = np.clip(rng.normal(0.0, sigma, (len(out), 3)), -clip, clip)
    out[:, :3] += noise.astype(out.dtype)
    return out


def remove_random_points(
    points: np.ndarray, max_fraction: float, rng: np.random.Generator
) -> np.ndarray:
    """Drop ``int(n * U(0, max_fraction))`` random points (at least one point stays)."""
    n = len(points)
    count = min(int(n * rng.uniform(0.0, max_fraction)), n - 1)
    if count <= 0:
        return points.copy()
    keep = np.ones(n, dtype=bool)
    keep[rng.choice(n, size=count, replace=False)] = False
    return points[keep]


def translate(points: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Shift the cloud by ``sigma * N(0, 1)`` per axis."""
    out = points.copy()
    out[:, :3] += (sigma * rng.normal(size=3)).astype(out.dtype)
    return out


def remove_random_block(
    points: np.ndarray,
    p: float,
    scale: tuple[float, float],
    ratio: tuple[float, float],
    rng: np.random.Generator,
) -> np.ndarray:
    """With probability ``p``, remove the points inside a random axis-aligned xy box.

    The box covers a fraction U(scale) of the xy bounding-box area with aspect ratio
    U(ratio), placed uniformly inside the bounding box (a cuboid over all z). The
    cloud is returned unchanged when the box would empty it.
    """
    if len(points) == 0 or rng.random() >= p:
        return points.copy()
    low = points[:, :2].min(axis=0)
    span = points[:, :2].max(axis=0) - low
    area = rng.uniform(*scale) * float(span[0] * span[1])
    aspect = rng.uniform(*ratio)
    height = np.sqrt(area * aspect)  # along y
    width = np.sqrt(area / aspect)  # along x
    x0 = low[0] + rng.random() * (span[0] - width)
    y0 = low[1] + rng.random() * (span[1] - height)
    inside = (
        (points[:, 0] > x0)
        & (points[:, 0] < x0 + width)
        & (points[:, 1] > y0)
        & (points[:, 1] < y0 + height)
    )
    if inside.all():
        return points.copy()
    return points[~inside]


def batch_rotation(
    clouds: Sequence[np.ndarray], max_deg: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Rotate every cloud of a batch about z by one angle U(-max_deg, max_deg)."""
    angle = np.deg2rad(rng.uniform(-max_deg, max_deg))
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    out = []
    for cloud in clouds:
        rotated = cloud.copy()
        rotated[:, :2] = (cloud[:, :2].astype(np.float64) @ rotation.T).astype(cloud.dtype)
        out.append(rotated)
    return out


def batch_flip(
    clouds: Sequence[np.ndarray], p_x: float, p_y: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """One draw for the batch: negate x with probability ``p_x``, else y with ``p_y``."""
    r = rng.random()
    axis = 0 if r < p_x else 1 if r < p_x + p_y else None
    out = []
    for cloud in clouds:
        flipped = cloud.copy()
        if axis is not None:
            flipped[:, axis] = -flipped[:, axis]
        out.append(flipped)
    return out


class Augmenter:
    """The configured per-cloud and per-batch augmentation, seeded by position."""

    def __init__(self, config: AugmentConfig, seed: int = 0) -> None:
        self.config = config
        self.seed = int(seed)

    def _rng(self, epoch: int, batch: int, slot: int) -> np.random.Generator:
        key = (int(epoch), int(batch), int(slot))
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=key))

    def cloud(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Jitter, random point removal, translation, random block removal."""
        c = self.config
        out = jitter(points, c.jitter_sigma, c.jitter_clip, rng)
        out = remove_random_points(out, c.remove_points_max, rng)
        out = translate(out, c.translation_sigma, rng)
        return remove_random_block(out, c.block_p, c.block_scale, c.block_ratio, rng)

    def batch(
        self,
        clouds: Sequence[np.ndarray],
        epoch: int,
        batch: int,
        positions: Sequence[int],
    ) -> list[np.ndarray]:
        """Augment the clouds at ``positions`` of global batch ``batch`` of ``epoch``.

        The per-batch rotation and flip are drawn from the batch's own generator, so
        every process of a distributed run applies the same ones to its share.
        """
        if not self.config.enabled:
            return [np.array(c, copy=True) for c in clouds]
        out = [
            self.cloud(np.asarray(c), self._rng(epoch, batch, pos + 1))
            for c, pos in zip(clouds, positions, strict=True)
        ]
        rng = self._rng(epoch, batch, 0)
        out = batch_rotation(out, self.config.rotation_max_deg, rng)
        return batch_flip(out, self.config.flip_x_p, self.config.flip_y_p, rng)
