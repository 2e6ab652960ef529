"""Synthetic place descriptors for the tests (no model needed; imported by name).

A descriptor is a fixed random Fourier-feature map of the 2-D position, L2-normalised,
plus per-scan noise: scans of nearby places have nearby descriptors, the more so the
smaller the noise, so retrieval and re-ranking behave as with a reasonable backbone.
"""

from __future__ import annotations

import numpy as np

from vinelpr.retrieval.sets import as_positions

__all__ = ["place_descriptors"]


def place_descriptors(
    positions: np.ndarray,
    dim: int = 192,
    length_scale: float = 4.0,
    noise: float = 0.05,
    seed: int = 0,
    noise_seed: int | None = None,
) -> np.ndarray:
    """(N, dim) float32 unit descriptors of (N, 2) positions in metres.

    ``seed`` fixes the place -> descriptor map (use the same for database and queries);
    ``noise_seed`` (default ``seed + 1``) draws the per-scan noise of std ``noise``.
    """
    xy = as_positions(positions, "positions")
    rng = np.random.default_rng(seed)
    frequencies = rng.normal(scale=1.0 / float(length_scale), size=(2, int(dim)))
    phases = rng.uniform(0.0, 2.0 * np.pi, size=int(dim))
    clean = np.cos(xy @ frequencies + phases)
    clean /= np.linalg.norm(clean, axis=1, keepdims=True) + 1e-12
    jitter = np.random.default_rng(seed + 1 if noise_seed is None else noise_seed)
    noisy = clean + jitter.normal(scale=float(noise), size=clean.shape)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True) + 1e-12
    return noisy.astype(np.float32)
