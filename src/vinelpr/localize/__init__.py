"""vinelpr.localize: map bundles and on-line localisation against them.

Typical use::

    from vinelpr.localize import Localizer, build_map

    build_map("runs/RUN", "data/site", runs=["run1", "run3"], out="site.vlmap")
    localizer = Localizer.load("site.vlmap")
    match = localizer.localize(livox=livox_points, velodyne=velodyne_points)
    print(match.easting, match.northing, match.confidence, match.known)
"""

from __future__ import annotations

from vinelpr.errors import BundleError
from vinelpr.localize.build import DEFAULT_MAP_RUNS, build_map, distance_scale, extend_map
from vinelpr.localize.bundle import (
    BUNDLE_FORMAT,
    BUNDLE_VERSION,
    MapBundle,
    MapDatabase,
    MapInfo,
    read_bundle,
    read_map_info,
    write_bundle,
)
from vinelpr.localize.evaluation import (
    SUCCESS_RADIUS,
    EstimateScores,
    PrecisionRecall,
    precision_recall,
    score_estimates,
)
from vinelpr.localize.latency import STAGES, StageLatency, summarize_latency
from vinelpr.localize.localizer import (
    DEFAULT_THREADS,
    DEFAULT_THRESHOLD,
    DEFAULT_TOP_K,
    LocalizeError,
    Localizer,
    Match,
    Query,
)
from vinelpr.localize.session import LocalizationRun, localize_frames, localize_source
from vinelpr.localize.stream import ScanFrame, ScanStream, StreamReport, open_stream

__all__ = [
    "BUNDLE_FORMAT",
    "BUNDLE_VERSION",
    "DEFAULT_MAP_RUNS",
    "DEFAULT_THREADS",
    "DEFAULT_THRESHOLD",
    "DEFAULT_TOP_K",
    "STAGES",
    "SUCCESS_RADIUS",
    "BundleError",
    "EstimateScores",
    "LocalizationRun",
    "LocalizeError",
    "Localizer",
    "MapBundle",
    "MapDatabase",
    "MapInfo",
    "Match",
    "PrecisionRecall",
    "Query",
    "ScanFrame",
    "ScanStream",
    "StageLatency",
    "StreamReport",
    "build_map",
    "distance_scale",
    "extend_map",
    "localize_frames",
    "localize_source",
    "open_stream",
    "precision_recall",
    "read_bundle",
    "read_map_info",
    "score_estimates",
    "summarize_latency",
    "write_bundle",
]
