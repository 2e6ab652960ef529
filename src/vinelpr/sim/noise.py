"""Correlated noise helpers (seeded by the caller's generator)."""

from __future__ import annotations

import numpy as np

__all__ = ["ou_noise"]


def ou_noise(
    rng: np.random.Generator, n: int, step: float, corr: float, sigma: float, dims: int = 1
) -> np.ndarray:
    """Stationary exponentially correlated noise on a regular grid.

    Samples ``n`` values (``(n, dims)`` when ``dims > 1``) spaced ``step`` apart with
    correlation exp(-lag / corr) and standard deviation ``sigma``: white noise
    filtered by a truncated exponential kernel (6 correlation lengths long).
    """
    shape = (n,) if dims == 1 else (n, dims)
    if sigma == 0.0 or n == 0:
        return np.zeros(shape)
    a = float(np.exp(-step / corr))
    taps = int(min(max(1, np.ceil(6.0 * corr / step)), 20 * n + 1))
    kernel = a ** np.arange(taps)
    kernel *= sigma / np.sqrt(np.sum(kernel * kernel))
    white = rng.normal(0.0, 1.0, (n + taps - 1, dims))
    out = np.stack([np.convolve(white[:, k], kernel, mode="valid") for k in range(dims)], axis=1)
    return out[:, 0] if dims == 1 else out
