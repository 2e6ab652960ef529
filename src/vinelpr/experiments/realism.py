"""Realism figures of a (simulated or real) dataset, per sensor and phenological stage.

What place recognition is sensitive to, measured on the scans themselves, never tuned
to:

- **returns per frame**, the points **within and beyond 10 m** (horizontal range; the
  fusion's split) and the **mean range**, on a sample of every run's scans;
- **place aliasing**: Scan Context Recall@1 and Recall@1% of run2 against run1 + run3
  (the TEMPO-VINE protocol, per campaign), and the share of negatives (database scans
  more than 13 m away) that are closer to the query in Scan Context distance than the
  query's median positive (within 5 m). A site where every scan sees its own landmark
  has a share near 0; rows that repeat push it up;
- **revisit repeatability** of the Scan Context bins: for each run2 query with a
  database scan within 1.5 m, the two matrices aligned in yaw, the mean height
  difference of the bins occupied in both, within and beyond 12 m, and the share of
  the bins beyond 12 m occupied in one drive and not the other. How well a sensor sees
  the same place twice, which the descriptor and the re-ranking head both rely on.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vinelpr.datasets import load_dataset
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.splits import tempo_vine_test_pairs
from vinelpr.io import read_cloud
from vinelpr.models import ScanContext
from vinelpr.retrieval.metrics import evaluate_ranking, one_percent_n
from vinelpr.utils import atomic_write_text

__all__ = [
    "AliasingFigures",
    "PointFigures",
    "RealismReport",
    "aliasing_figures",
    "format_realism",
    "point_figures",
    "realism_report",
    "write_realism",
]

SPLIT_RANGE_M = 10.0
POSITIVE_RADIUS_M = 5.0
NEGATIVE_RADIUS_M = 13.0
REVISIT_RADIUS_M = 1.5
#: Scan Context rings within this range count as near (3 of 20 rings of 4 m at 80 m).
REVISIT_NEAR_M = 12.0
Progress = Callable[[str], None]


@dataclass(frozen=True)
class PointFigures:
    """Per-frame point statistics of one sensor on one stage (means over the sample)."""

    sensor: str
    stage: str
    frames: int
    returns: float
    returns_std: float
    within_10m: float
    beyond_10m: float
    mean_range_m: float


@dataclass(frozen=True)
class AliasingFigures:
    """Scan Context on run2 against run1 + run3 of one campaign."""

    sensor: str
    stage: str
    campaign: str
    queries: int
    database: int
    recall_at_1: float
    recall_at_1pct: float
    negatives_closer_share: float
    revisits: int = 0
    revisit_height_near_m: float = float("nan")
    revisit_height_far_m: float = float("nan")
    revisit_mismatch_far: float = float("nan")


@dataclass(frozen=True)
class RealismReport:
    """Both tables."""

    points: tuple[PointFigures, ...]
    aliasing: tuple[AliasingFigures, ...]

    def to_dict(self) -> dict[str, list[dict[str, object]]]:
        """Plain values (for JSON)."""
        return {
            "points": [asdict(p) for p in self.points],
            "aliasing": [asdict(a) for a in self.aliasing],
        }


def _read(path: str) -> np.ndarray:
    return read_cloud(path)


def point_figures(manifest: Manifest, sample_every: int = 10) -> list[PointFigures]:
    """Point statistics per (sensor, stage) on every ``sample_every``-th scan of each run."""
    out = []
    for sensor in manifest.unique("sensor").tolist():
        for stage in manifest.where(sensor=sensor).unique("stage").tolist():
            rows = manifest.where(sensor=sensor, stage=stage).sort()
            counts, near, far, ranges = [], [], [], []
            for _, index in rows.groups():
                for path in rows.select(index[::sample_every]).column("path").tolist():
                    points = _read(str(path))
                    horizontal = np.hypot(points[:, 0], points[:, 1])
                    counts.append(len(points))
                    near.append(int((horizontal < SPLIT_RANGE_M).sum()))
                    far.append(int((horizontal >= SPLIT_RANGE_M).sum()))
                    ranges.append(float(np.linalg.norm(points[:, :3], axis=1).mean()))
            if not counts:
                continue
            out.append(
                PointFigures(
                    sensor=str(sensor),
                    stage=str(stage),
                    frames=len(counts),
                    returns=float(np.mean(counts)),
                    returns_std=float(np.std(counts)),
                    within_10m=float(np.mean(near)),
                    beyond_10m=float(np.mean(far)),
                    mean_range_m=float(np.mean(ranges)),
                )
            )
    return out


def _negatives_closer(
    scan_context: object,
    query_desc: np.ndarray,
    database_desc: np.ndarray,
    metres: np.ndarray,
) -> float:
    """Mean over queries of the share of negatives closer than the median positive."""
    shares = []
    for q in range(len(query_desc)):
        positive = metres[q] <= POSITIVE_RADIUS_M
        negative = metres[q] > NEGATIVE_RADIUS_M
        if not positive.any() or not negative.any():
            continue
        dist = scan_context.pair_distances(query_desc[q][None], database_desc)[0]  # type: ignore[attr-defined]
        median_positive = float(np.median(dist[positive]))
        shares.append(float((dist[negative] < median_positive).mean()))
    return 100.0 * float(np.mean(shares)) if shares else float("nan")


def revisit_repeatability(
    scan_context: ScanContext,
    query_desc: np.ndarray,
    database_desc: np.ndarray,
    query_xy: np.ndarray,
    database_xy: np.ndarray,
) -> tuple[int, float, float, float]:
    """(revisits, mean |height difference| within and beyond :data:`REVISIT_NEAR_M` of
    the bins occupied in both, percent of the far bins occupied in only one) over the
    queries with a database scan within :data:`REVISIT_RADIUS_M` (its nearest), each
    pair aligned by the Scan Context yaw search."""
    if not len(query_desc) or not len(database_desc):
        return 0, float("nan"), float("nan"), float("nan")
    metres = np.linalg.norm(query_xy[:, None, :] - database_xy[None], axis=-1)
    nearest = metres.argmin(axis=1)
    close = metres[np.arange(len(metres)), nearest] <= REVISIT_RADIUS_M
    if not close.any():
        return 0, float("nan"), float("nan"), float("nan")
    query = query_desc[close]
    partner = database_desc[nearest[close]]
    _, shifts = scan_context.pair_distances(query, partner)
    aligned = np.stack([np.roll(m, int(s), axis=1) for m, s in zip(partner, shifts, strict=True)])
    rings = query.shape[1]
    near_rings = round(REVISIT_NEAR_M / scan_context.config.max_range * rings)
    both = (query > 0) & (aligned > 0)
    gap = np.abs(query - aligned)

    def mean_gap(part: slice) -> float:
        chosen = both[:, part]
        return float(gap[:, part][chosen].mean()) if chosen.any() else float("nan")

    far = slice(near_rings, rings)
    mismatch = 100.0 * float(((query[:, far] > 0) != (aligned[:, far] > 0)).mean())
    return int(close.sum()), mean_gap(slice(0, near_rings)), mean_gap(far), mismatch


def aliasing_figures(
    manifest: Manifest,
    max_share_queries: int = 100,
    progress: Progress | None = None,
) -> list[AliasingFigures]:
    """Scan Context aliasing per (sensor, campaign) on the TEMPO-VINE pairs.

    The share of closer negatives is measured on at most ``max_share_queries`` evenly
    spaced queries per campaign (it compares each with the whole database).
    """
    scan_context = ScanContext()
    out = []
    for sensor in manifest.unique("sensor").tolist():
        scans = manifest.where(sensor=sensor)
        for pair in tempo_vine_test_pairs(scans):
            if progress is not None:
                progress(f"scan context: {sensor}, {pair.name}")
            db_desc = scan_context.describe_clouds(
                _read(str(p)) for p in pair.database.column("path").tolist()
            )
            q_desc = scan_context.describe_clouds(
                _read(str(p)) for p in pair.queries.column("path").tolist()
            )
            k = max(1, one_percent_n(len(db_desc)))
            found = ScanContext(num_candidates=max(k, 10)).build_database(db_desc).query(q_desc, k)
            ranking = evaluate_ranking(
                found.indices,
                pair.database.positions(),
                pair.queries.positions(),
                radius=POSITIVE_RADIUS_M,
                max_n=k,
            ).result
            step = max(1, len(q_desc) // max_share_queries)
            chosen = np.arange(0, len(q_desc), step)
            metres = np.linalg.norm(
                pair.queries.positions()[chosen, None, :] - pair.database.positions()[None], axis=-1
            )
            share = _negatives_closer(scan_context, q_desc[chosen], db_desc, metres)
            revisits = revisit_repeatability(
                scan_context,
                q_desc,
                db_desc,
                pair.queries.positions(),
                pair.database.positions(),
            )
            stage = str(pair.queries.unique("stage")[0])
            out.append(
                AliasingFigures(
                    sensor=str(sensor),
                    stage=stage,
                    campaign=pair.name.removeprefix("campaign "),
                    queries=int(ranking.num_queries),
                    database=len(db_desc),
                    recall_at_1=float(ranking.recall_at_1),
                    recall_at_1pct=float(ranking.recall_at_1pct),
                    negatives_closer_share=share,
                    revisits=revisits[0],
                    revisit_height_near_m=revisits[1],
                    revisit_height_far_m=revisits[2],
                    revisit_mismatch_far=revisits[3],
                )
            )
    return out


def realism_report(
    manifest: Manifest,
    sensors: Sequence[str] | None = None,
    sample_every: int = 10,
    max_share_queries: int = 100,
    progress: Progress | None = None,
) -> RealismReport:
    """Point and aliasing figures of ``manifest`` (restricted to ``sensors``)."""
    if sensors is not None:
        manifest = manifest.where(sensor=list(sensors))
    return RealismReport(
        tuple(point_figures(manifest, sample_every)),
        tuple(aliasing_figures(manifest, max_share_queries, progress)),
    )


def format_realism(report: RealismReport) -> str:
    """Both tables as aligned text."""
    lines = [
        "points per frame (sample of every run; horizontal range for the 10 m split)",
        f"{'sensor':<10}{'stage':<14}{'frames':>7}{'returns':>10}{'< 10 m':>9}"
        f"{'>= 10 m':>9}{'mean range':>12}",
    ]
    for p in report.points:
        lines.append(
            f"{p.sensor:<10}{p.stage:<14}{p.frames:>7}{p.returns:>10.0f}{p.within_10m:>9.0f}"
            f"{p.beyond_10m:>9.0f}{p.mean_range_m:>10.1f} m"
        )
    lines += [
        "",
        "place aliasing: Scan Context, run2 against run1 + run3; 'closer' = share of "
        "negatives (> 13 m) nearer than the median positive",
        f"{'sensor':<10}{'stage':<14}{'campaign':>9}{'queries':>9}{'R@1':>8}{'R@1%':>8}"
        f"{'closer':>9}",
    ]
    for a in report.aliasing:
        lines.append(
            f"{a.sensor:<10}{a.stage:<14}{a.campaign:>9}{a.queries:>9}{a.recall_at_1:>8.1f}"
            f"{a.recall_at_1pct:>8.1f}{a.negatives_closer_share:>8.1f}%"
        )
    lines += [
        "",
        f"revisit repeatability: run2 scans within {REVISIT_RADIUS_M:g} m of a database scan, "
        "Scan Context bins aligned in yaw; |dh| = mean height difference of the bins "
        f"occupied in both, 'one only' = share of the bins beyond {REVISIT_NEAR_M:g} m "
        "occupied in one drive only",
        f"{'sensor':<10}{'stage':<14}{'campaign':>9}{'pairs':>7}"
        f"{'|dh| near':>11}{'|dh| far':>10}{'one only':>10}",
    ]
    for a in report.aliasing:
        lines.append(
            f"{a.sensor:<10}{a.stage:<14}{a.campaign:>9}{a.revisits:>7}"
            f"{a.revisit_height_near_m:>9.2f} m{a.revisit_height_far_m:>8.2f} m"
            f"{a.revisit_mismatch_far:>9.1f}%"
        )
    return "\n".join(lines)


def write_realism(
    root: str | Path,
    sensors: Sequence[str] | None = ("livox", "velodyne"),
    echo: Progress | None = None,
) -> str:
    """Measure the realism figures of the dataset at ``root`` (TEMPO-VINE layout), write
    ``<root>/realism.json`` atomically and return the tables as text."""
    manifest = load_dataset(Path(root), warn=False)
    present = set(manifest.unique("sensor").tolist())
    chosen = None if sensors is None else [s for s in sensors if s in present]
    report = realism_report(manifest, chosen, progress=echo)
    atomic_write_text(Path(root) / "realism.json", json.dumps(report.to_dict(), indent=1) + "\n")
    return format_realism(report)
