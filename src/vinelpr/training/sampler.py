"""The pair sampler: batches of (anchor, positive) pairs, with batch expansion.

Every epoch the sampler walks the scans in a random order. Each scan not used yet
becomes an anchor and takes one of its positives, preferably one not used yet (which
is then used up too), else any positive not already in the batch (an anchor whose
positives are all in the batch waits for the next batch). So every scan with a
positive enters an epoch at least once, no scan is an anchor twice, and a batch never
holds a scan twice. Batches hold ``batch_size // 2`` pairs; the last, shorter
batch is kept when it has at least two pairs (so negatives can exist).

Batch expansion (MinkLoc3D): after an epoch, if the fraction of active triplets the
loss reported falls below ``expansion_threshold``, the batch grows by
``expansion_rate`` up to ``batch_size_limit``.

The batches of an epoch depend only on ``(seed, epoch, batch_size)``, so a resumed run
draws exactly the batches it would have drawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vinelpr.errors import VinelprError

__all__ = ["EpochPlan", "PairBatchSampler", "SamplerError", "rank_share"]

MIN_PAIRS = 2


class SamplerError(VinelprError):
    """The sampler's settings or state are invalid, or no scan has a positive."""


@dataclass(frozen=True)
class EpochPlan:
    """The batches of one epoch (arrays of scan indices, pairs adjacent: anchor, positive),
    the number of scans without any positive, and the number of scans with a positive
    that no batch holds (left in a too-short last batch, or cut by ``max_batches``)."""

    batches: list[np.ndarray]
    without_positive: int
    dropped: int

    @property
    def num_clouds(self) -> int:
        """Clouds over all batches."""
        return int(sum(len(b) for b in self.batches))


class PairBatchSampler:
    """Pair batches over scans ``0..N-1`` given each scan's positives."""

    def __init__(
        self,
        positives: Sequence[np.ndarray],
        batch_size: int,
        *,
        batch_size_limit: int | None = None,
        expansion_rate: float = 1.4,
        expansion_threshold: float = 0.7,
        max_batches: int | None = None,
        seed: int = 0,
    ) -> None:
        self.positives = [np.asarray(p, dtype=np.int64) for p in positives]
        n = len(self.positives)
        for i, rows in enumerate(self.positives):
            if rows.size and (rows.min() < 0 or rows.max() >= n or np.any(rows == i)):
                raise SamplerError(f"positives of scan {i} must be other scans in [0, {n})")
        limit = batch_size if batch_size_limit is None else batch_size_limit
        if batch_size < 2 * MIN_PAIRS or limit < batch_size:
            raise SamplerError(
                f"need batch_size >= {2 * MIN_PAIRS} and batch_size_limit >= batch_size, "
                f"got {batch_size} and {limit}"
            )
        if expansion_rate < 1.0 or not 0.0 <= expansion_threshold <= 1.0:
            raise SamplerError(
                f"expansion_rate must be >= 1 and threshold in [0, 1], got {expansion_rate}, "
                f"{expansion_threshold}"
            )
        if not any(rows.size for rows in self.positives):
            raise SamplerError(f"none of the {n} training scans has a positive")
        self.batch_size = int(batch_size)
        self.batch_size_limit = int(limit)
        self.expansion_rate = float(expansion_rate)
        self.expansion_threshold = float(expansion_threshold)
        self.max_batches = max_batches
        self.seed = int(seed)

    def __len__(self) -> int:
        return len(self.positives)

    @property
    def pairs_per_batch(self) -> int:
        """Pairs in a full batch."""
        return max(self.batch_size // 2, MIN_PAIRS)

    def plan(self, epoch: int) -> EpochPlan:
        """The batches of ``epoch`` (deterministic in seed, epoch and batch size)."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(int(epoch),)))
        n = len(self.positives)
        used = np.zeros(n, dtype=bool)
        in_batch = np.zeros(n, dtype=bool)
        batches: list[np.ndarray] = []
        current: list[int] = []
        deferred: list[int] = []  # anchors whose positives were all in the batch

        def add(anchor: int) -> bool:
            candidates = self.positives[anchor]
            fresh = candidates[~used[candidates]]
            if fresh.size:
                partner = int(fresh[rng.integers(fresh.size)])
            else:
                free = candidates[~in_batch[candidates]]
                if free.size == 0:
                    return False
                partner = int(free[rng.integers(free.size)])
            used[[anchor, partner]] = True
            in_batch[[anchor, partner]] = True
            current.extend((anchor, partner))
            return True

        without = 0
        full = False
        for anchor in rng.permutation(n).tolist():
            if used[anchor]:
                continue
            if self.positives[anchor].size == 0:
                used[anchor] = True
                without += 1
                continue
            if not add(anchor):
                deferred.append(anchor)
            if len(current) >= 2 * self.pairs_per_batch:
                batches.append(np.array(current, dtype=np.int64))
                in_batch[current] = False
                current.clear()
                if self.max_batches is not None and len(batches) >= self.max_batches:
                    full = True
                    break
                retry, deferred = deferred, []
                for waiting in retry:
                    if not used[waiting] and not add(waiting):
                        deferred.append(waiting)
        if not full and len(current) >= 2 * MIN_PAIRS:
            batches.append(np.array(current, dtype=np.int64))
        taken = np.zeros(n, dtype=bool)
        if batches:
            taken[np.concatenate(batches)] = True
        has_positive = np.array([p.size > 0 for p in self.positives])
        return EpochPlan(batches, without, int((has_positive & ~taken).sum()))

    def update(self, active_fraction: float) -> bool:
        """Expand the batch when ``active_fraction`` < threshold; True if it grew."""
        if not np.isfinite(active_fraction) or active_fraction >= self.expansion_threshold:
            return False
        grown = min(int(self.batch_size * self.expansion_rate), self.batch_size_limit)
        if grown <= self.batch_size:
            return False
        self.batch_size = grown
        return True

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint stores (plain ints and floats)."""
        return {
            "batch_size": self.batch_size,
            "batch_size_limit": self.batch_size_limit,
            "seed": self.seed,
            "num_scans": len(self.positives),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; the scans must be the same number."""
        if int(state.get("num_scans", -1)) != len(self.positives):
            raise SamplerError(
                f"sampler state is for {state.get('num_scans')} scans, this sampler has "
                f"{len(self.positives)}"
            )
        self.batch_size = int(state["batch_size"])
        self.batch_size_limit = max(int(state["batch_size_limit"]), self.batch_size)
        self.seed = int(state["seed"])


def rank_share(batch: np.ndarray, rank: int, world_size: int) -> slice:
    """The contiguous slice of a global batch that ``rank`` of ``world_size`` processes."""
    bounds = np.linspace(0, len(batch), world_size + 1).round().astype(int)
    return slice(int(bounds[rank]), int(bounds[rank + 1]))
