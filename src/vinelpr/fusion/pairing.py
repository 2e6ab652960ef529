"""Pairing scans of two sensors in time: nearest timestamp within a tolerance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinelpr.errors import VinelprError

__all__ = ["ScanPairing", "pair_by_timestamp"]


@dataclass(frozen=True)
class ScanPairing:
    """Result of pairing reference scans with partner scans.

    ``reference[i]`` and ``partner[i]`` are indices into the two input timestamp
    arrays; ``offset_ns[i]`` is partner time minus reference time. Reference scans
    without a partner inside the tolerance are listed in ``unpaired_reference``;
    partner scans never used, in ``unused_partner``.
    """

    reference: np.ndarray
    partner: np.ndarray
    offset_ns: np.ndarray
    unpaired_reference: np.ndarray
    unused_partner: np.ndarray

    def __len__(self) -> int:
        return int(self.reference.shape[0])

    def summary(self) -> str:
        """One line: how many pairs, unpaired and unused scans, worst offset."""
        worst = float(np.abs(self.offset_ns).max()) / 1e6 if len(self) else 0.0
        return (
            f"{len(self)} pairs, {self.unpaired_reference.shape[0]} reference scans without "
            f"partner, {self.unused_partner.shape[0]} partner scans unused, "
            f"max offset {worst:.1f} ms"
        )


def pair_by_timestamp(
    reference_ns: np.ndarray, partner_ns: np.ndarray, tolerance_s: float = 0.05
) -> ScanPairing:
    """Pair every reference scan with the partner scan nearest in time.

    A pair is kept only when the two timestamps differ by at most ``tolerance_s``;
    a reference scan without such a partner is reported, never paired far away.
    Timestamps are integer nanoseconds (any order).
    """
    if not tolerance_s >= 0:
        raise VinelprError(f"tolerance_s must be >= 0, got {tolerance_s}")
    ref = np.asarray(reference_ns, dtype=np.int64)
    other = np.asarray(partner_ns, dtype=np.int64)
    empty = np.zeros(0, dtype=np.int64)
    if other.shape[0] == 0 or ref.shape[0] == 0:
        return ScanPairing(empty, empty, empty, np.arange(ref.shape[0]), np.arange(other.shape[0]))
    order = np.argsort(other, kind="stable")
    sorted_other = other[order]
    right = np.searchsorted(sorted_other, ref, side="left")
    left = np.clip(right - 1, 0, sorted_other.shape[0] - 1)
    right = np.clip(right, 0, sorted_other.shape[0] - 1)
    left_gap = np.abs(ref - sorted_other[left])
    right_gap = np.abs(sorted_other[right] - ref)
    nearest = np.where(right_gap < left_gap, right, left)
    gap = np.minimum(left_gap, right_gap)
    ok = gap <= round(tolerance_s * 1e9)
    reference = np.flatnonzero(ok)
    partner = order[nearest[ok]]
    used = np.zeros(other.shape[0], dtype=bool)
    used[partner] = True
    return ScanPairing(
        reference=reference,
        partner=partner,
        offset_ns=other[partner] - ref[reference],
        unpaired_reference=np.flatnonzero(~ok),
        unused_partner=np.flatnonzero(~used),
    )
