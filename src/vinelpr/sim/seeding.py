"""Derived random streams: one root seed, a stable key per purpose.

Every random quantity of the simulator is drawn from a generator built by
:func:`rng_for` from the root seed and a tuple of keys naming its purpose, e.g.
``("foliage", "05")`` or ``("noise", "05", "vineyard", "run1", "livox", 1234)``.
The keys become a :class:`numpy.random.SeedSequence` spawn key, so each stream is
independent of the others and of the order in which streams are created: the
output does not depend on the number of worker processes.
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["rng_for", "seed_words"]


def _word(key: str | int) -> int:
    if isinstance(key, bool):
        raise TypeError("seed keys must be str or int, not bool")
    if isinstance(key, int):
        if key < 0:
            raise ValueError(f"integer seed keys must be >= 0, got {key}")
        return key
    return zlib.crc32(key.encode("utf-8"))


def seed_words(*keys: str | int) -> tuple[int, ...]:
    """The spawn key of ``keys``: strings by CRC-32, non-negative integers as they are."""
    return tuple(_word(key) for key in keys)


def rng_for(seed: int, *keys: str | int) -> np.random.Generator:
    """A generator for the stream ``keys`` of the root ``seed`` (stable across runs)."""
    sequence = np.random.SeedSequence(entropy=int(seed), spawn_key=seed_words(*keys))
    return np.random.default_rng(sequence)
