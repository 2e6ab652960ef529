"""Per-stage latency of one localisation and its summary over many scans."""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["STAGES", "StageLatency", "latency_table", "stopwatch", "summarize_latency"]

#: Stage names, in pipeline order (the fields of :class:`StageLatency`).
STAGES: tuple[str, ...] = ("pairing_fusion", "preprocess", "forward", "search", "rerank")


@dataclass(frozen=True)
class StageLatency:
    """Milliseconds spent per stage of one localisation (0 for a stage not run)."""

    pairing_fusion: float = 0.0
    preprocess: float = 0.0
    forward: float = 0.0
    search: float = 0.0
    rerank: float = 0.0

    @property
    def total(self) -> float:
        """Sum of the stages (ms)."""
        return float(sum(getattr(self, name) for name in STAGES))

    def as_dict(self) -> dict[str, float]:
        """Stage -> ms, plus ``total``."""
        return {**asdict(self), "total": self.total}


@contextmanager
def stopwatch(times: dict[str, float], stage: str) -> Iterator[None]:
    """Add the wall time of the ``with`` block, in ms, to ``times[stage]``."""
    start = time.perf_counter()
    try:
        yield
    finally:
        times[stage] = times.get(stage, 0.0) + (time.perf_counter() - start) * 1e3


def summarize_latency(latencies: Sequence[StageLatency]) -> dict[str, dict[str, float]]:
    """``{stage or "total": {"median": ms, "p95": ms}}`` over the scans (NaN when none)."""
    out: dict[str, dict[str, float]] = {}
    for name in (*STAGES, "total"):
        values = np.array([item.as_dict()[name] for item in latencies], dtype=np.float64)
        if len(values):
            out[name] = {
                "median": float(np.median(values)),
                "p95": float(np.percentile(values, 95)),
            }
        else:
            out[name] = {"median": float("nan"), "p95": float("nan")}
    return out


def latency_table(summary: dict[str, dict[str, float]]) -> str:
    """The summary as aligned text lines."""
    lines = [f"{'stage':<16} {'median ms':>10} {'p95 ms':>10}"]
    for name, entry in summary.items():
        lines.append(f"{name:<16} {entry['median']:>10.2f} {entry['p95']:>10.2f}")
    return "\n".join(lines)
