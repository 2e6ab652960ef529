"""Split selectors: the TEMPO-VINE run protocol, stage groups, BLT test zones.

- TEMPO-VINE: train on run1 (and run3 where it exists); test per campaign with
  run2 as queries against run1 + run3 as the database.
- Stages: early growth / flowering / pre-harvest (/ post-harvest) from the
  manifest's ``stage`` column (filled from ``campaigns.yaml``).
- BLT: test zones are discs of radius 15 m around fixed points; scans inside any
  disc are test, the rest train.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vinelpr.datasets.campaigns import STAGES
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.neighbours import single_frame
from vinelpr.errors import DatasetError
from vinelpr.io import latlon_to_utm

TRAIN_RUNS: tuple[str, ...] = ("run1", "run3")
DATABASE_RUNS: tuple[str, ...] = ("run1", "run3")
QUERY_RUNS: tuple[str, ...] = ("run2",)
ZONE_RADIUS = 15.0
DEFAULT_NUM_ZONES = 4


@dataclass(frozen=True)
class EvalPair:
    """One evaluation set: queries are searched against the database."""

    name: str
    database: Manifest
    queries: Manifest
    #: loop closure: each query searches only the database scans at least this many
    #: seconds older than itself (None: the whole database)
    min_age_s: float | None = None


def select(
    manifest: Manifest,
    *,
    stage: str | Sequence[str] | None = None,
    campaign: str | Sequence[str] | None = None,
    sensor: str | Sequence[str] | None = None,
    run: str | Sequence[str] | None = None,
    site: str | Sequence[str] | None = None,
) -> Manifest:
    """Rows matching every given criterion (None = any); each may be a value or a collection."""
    given = {"stage": stage, "campaign": campaign, "sensor": sensor, "run": run, "site": site}
    return manifest.where(**{name: value for name, value in given.items() if value is not None})


# -- TEMPO-VINE ---------------------------------------------------------------------------


def tempo_vine_train(manifest: Manifest, runs: Sequence[str] = TRAIN_RUNS) -> Manifest:
    """The training scans: run1 and run3 (where present) of every campaign."""
    return manifest.where(run=list(runs))


def tempo_vine_test_pairs(
    manifest: Manifest,
    database_runs: Sequence[str] = DATABASE_RUNS,
    query_runs: Sequence[str] = QUERY_RUNS,
) -> list[EvalPair]:
    """One EvalPair per campaign (sorted): database run1 + run3, queries run2.

    Campaigns lacking database or query scans are left out.
    """
    pairs = []
    for campaign in manifest.unique("campaign").tolist():
        rows = manifest.where(campaign=campaign)
        database = rows.where(run=list(database_runs))
        queries = rows.where(run=list(query_runs))
        if len(database) and len(queries):
            pairs.append(EvalPair(name=f"campaign {campaign}", database=database, queries=queries))
    return pairs


# -- stages -------------------------------------------------------------------------------


def stage_campaigns(manifest: Manifest) -> dict[str, list[str]]:
    """Stage -> sorted campaigns of that stage (known stages in seasonal order first)."""
    result: dict[str, list[str]] = {}
    ordered = _ordered_stages(manifest)
    for stage in ordered:
        result[stage] = manifest.where(stage=stage).unique("campaign").tolist()
    return result


def _ordered_stages(manifest: Manifest) -> list[str]:
    present = [s for s in manifest.unique("stage").tolist() if s]
    return [s for s in STAGES if s in present] + [s for s in present if s not in STAGES]


def stage_groups(manifest: Manifest) -> dict[str, Manifest]:
    """Stage -> its scans, for every non-empty stage present (seasonal order)."""
    return {stage: manifest.where(stage=stage) for stage in _ordered_stages(manifest)}


def cross_stage_pair(
    manifest: Manifest,
    database_stage: str,
    query_stage: str,
    database_runs: Sequence[str] = DATABASE_RUNS,
    query_runs: Sequence[str] = QUERY_RUNS,
) -> EvalPair:
    """The "old map" evaluation: database runs of one stage, query runs of another."""
    database = manifest.where(stage=database_stage, run=list(database_runs))
    queries = manifest.where(stage=query_stage, run=list(query_runs))
    if not len(database) or not len(queries):
        raise DatasetError(
            f"cross-stage pair {database_stage} -> {query_stage}: {len(database)} database and "
            f"{len(queries)} query scans"
        )
    return EvalPair(f"database {database_stage}, queries {query_stage}", database, queries)


# -- BLT zones ----------------------------------------------------------------------------


def default_zone_centres(
    positions: np.ndarray | Manifest,
    num_zones: int = DEFAULT_NUM_ZONES,
    radius: float = ZONE_RADIUS,
    min_separation: float | None = None,
) -> np.ndarray:
    """Pick up to ``num_zones`` test-zone centres deterministically from scan positions.

    Greedy: the scan position with the most scans within ``radius`` becomes a
    centre (ties: the earliest row), candidates closer than ``min_separation``
    (default ``4 * radius``, leaving training ground between zones) to a chosen
    centre are dropped, and so on. Returns a (K, 2) array, K <= num_zones.
    """
    xy = positions.positions() if isinstance(positions, Manifest) else np.asarray(positions, float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise DatasetError(f"positions must be (N, 2), got {xy.shape}")
    if num_zones < 1 or radius <= 0:
        raise DatasetError("num_zones must be >= 1 and radius > 0")
    separation = 4.0 * radius if min_separation is None else float(min_separation)
    if len(xy) == 0:
        return np.zeros((0, 2))
    tree = cKDTree(xy)
    counts = tree.query_ball_point(xy, r=radius, return_length=True)
    order = np.lexsort((np.arange(len(xy)), -np.asarray(counts)))
    available = np.ones(len(xy), dtype=bool)
    centres = []
    for index in order:
        if not available[index]:
            continue
        centres.append(xy[index])
        if len(centres) == num_zones:
            break
        available[tree.query_ball_point(xy[index], r=separation)] = False
    return np.array(centres, dtype=np.float64).reshape(-1, 2)


def zone_mask(
    positions: np.ndarray, centres: np.ndarray, radius: float = ZONE_RADIUS
) -> np.ndarray:
    """True for positions within ``radius`` (inclusive) of any centre."""
    xy = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if len(centres) == 0 or len(xy) == 0:
        return np.zeros(len(xy), dtype=bool)
    distance, _ = cKDTree(centres).query(xy, k=1)
    return distance <= radius


def share_limited_radius(
    positions: np.ndarray, centres: np.ndarray, radius: float, max_share: float
) -> float:
    """The largest radius <= ``radius`` whose discs around ``centres`` hold at most
    ``max_share`` of ``positions`` (0.0 when even the nearest position exceeds it)."""
    if not 0.0 < max_share <= 1.0 or radius <= 0:
        raise DatasetError(f"need 0 < max_share <= 1 and radius > 0, got {max_share}, {radius}")
    xy = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if len(centres) == 0 or len(xy) == 0:
        return float(radius)
    distance = np.sort(cKDTree(centres).query(xy, k=1)[0])
    limit = int(np.floor(max_share * len(xy) + 1e-9))
    if limit >= len(xy) or distance[limit] > radius:
        return float(radius)
    below = distance[distance < distance[limit]]
    if len(below) == 0:
        return 0.0
    # halfway between the last position kept and the first one that would exceed the share
    return float((below[-1] + distance[limit]) / 2.0)


@dataclass(frozen=True)
class ZoneSplit:
    """Train/test split by test zones (discs of ``radius`` around ``centres``)."""

    train: Manifest
    test: Manifest
    centres: np.ndarray
    radius: float


def centres_from_latlon(manifest: Manifest, latlon: np.ndarray) -> np.ndarray:
    """Convert (K, 2) latitude/longitude zone centres to the manifest's UTM zone."""
    zones = manifest.unique("zone").tolist()
    if len(zones) != 1 or not zones[0]:
        raise DatasetError(
            f"latitude/longitude centres need a manifest in one UTM zone, got {zones}"
        )
    points = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
    easting, northing, _ = latlon_to_utm(points[:, 0], points[:, 1], zone=zones[0])
    return np.column_stack((np.asarray(easting, float), np.asarray(northing, float)))


def zone_split(
    manifest: Manifest,
    centres: np.ndarray | None = None,
    *,
    centres_latlon: np.ndarray | None = None,
    radius: float = ZONE_RADIUS,
    num_zones: int = DEFAULT_NUM_ZONES,
) -> ZoneSplit:
    """Split scans into test (inside any zone) and train (the rest).

    Centres are UTM/local (K, 2) points, or latitude/longitude via ``centres_latlon``;
    with neither, :func:`default_zone_centres` picks ``num_zones`` of them.
    """
    if centres is not None and centres_latlon is not None:
        raise DatasetError("give centres or centres_latlon, not both")
    if centres_latlon is not None:
        chosen = centres_from_latlon(manifest, centres_latlon)
    elif centres is not None:
        chosen = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    else:
        chosen = default_zone_centres(manifest, num_zones=num_zones, radius=radius)
    inside = zone_mask(manifest.positions(), chosen, radius)
    return ZoneSplit(manifest.select(~inside), manifest.select(inside), chosen, float(radius))


# -- generic sequences ----------------------------------------------------------------------


def query_sequence(manifest: Manifest) -> str:
    """The sequence held out as queries by default: the last run in name order."""
    runs = sorted(manifest.unique("run").tolist())
    if len(runs) < 2:
        raise DatasetError(f"a cross-sequence split needs two sequences; the data has {runs}")
    return str(runs[-1])


def sequences_train(manifest: Manifest) -> Manifest:
    """The training scans of the ``sequences`` split: every sequence but the last one
    (:func:`query_sequence`), which evaluation keeps as unseen queries."""
    return manifest.where(
        run=[r for r in manifest.unique("run").tolist() if r != query_sequence(manifest)]
    )


def cross_sequence_pair(
    manifest: Manifest, database: Sequence[str], queries: Sequence[str], name: str = ""
) -> EvalPair:
    """Queries from the runs ``queries`` searched against the runs ``database`` (names
    must exist and the two sets must not overlap)."""
    runs = set(manifest.unique("run").tolist())
    missing = sorted((set(database) | set(queries)) - runs)
    if missing:
        raise DatasetError(f"no sequence named {missing}; the data has {sorted(runs)}")
    if overlap := sorted(set(database) & set(queries)):
        raise DatasetError(f"sequences {overlap} are both database and queries")
    single_frame(manifest.where(run=[*database, *queries]))
    label = name or f"{'+'.join(database)} <- {'+'.join(queries)}"
    return EvalPair(label, manifest.where(run=list(database)), manifest.where(run=list(queries)))


def loop_closure_pairs(manifest: Manifest, min_age_s: float = 30.0) -> list[EvalPair]:
    """Within-sequence loop closure: per run, every scan is a query whose database is each
    scan of the same run at least ``min_age_s`` seconds older (queries without such a
    scan are left out)."""
    if min_age_s <= 0:
        raise DatasetError(f"the loop-closure age must be positive, got {min_age_s} s")
    pairs = []
    for run in sorted(manifest.unique("run").tolist()):
        scans = manifest.where(run=run)
        oldest = int(scans.timestamp.min())
        queries = scans.select((scans.timestamp - oldest) / 1e9 >= min_age_s)
        if len(queries):
            name = f"{run} loop closure (>= {min_age_s:g} s)"
            pairs.append(EvalPair(name, scans, queries, min_age_s=float(min_age_s)))
    return pairs
