"""vinelpr.datasets: dataset layouts -> Manifest, sampling, splits, GPS neighbours.

Typical use::

    from vinelpr.datasets import load_dataset, resample_by_distance, training_pairs

    manifest, report = load_dataset("data/tempo-vine", return_report=True)
    manifest = resample_by_distance(manifest, distance=1.0)
    pairs = training_pairs(manifest.where(sensor="livox"))
"""

from __future__ import annotations

from vinelpr.datasets.calibration import read_calibration_yaml, write_calibration_yaml
from vinelpr.datasets.campaigns import STAGES, Campaign, read_campaigns_yaml, write_campaigns_yaml
from vinelpr.datasets.gps import DEFAULT_MAX_GAP_S, GpsTrack, associate, read_gps_csv
from vinelpr.datasets.loader import LAYOUTS, detect_layout, load_dataset
from vinelpr.datasets.manifest import COLUMNS, SEQUENCE_COLUMNS, Manifest, ScanRecord
from vinelpr.datasets.neighbours import (
    BLT_NEGATIVE_RADIUS,
    NEGATIVE_RADIUS,
    POSITIVE_RADIUS,
    TrainingPairs,
    find_neighbours,
    training_pairs,
)
from vinelpr.datasets.report import DatasetWarning, LoadReport
from vinelpr.datasets.sampling import resample_by_distance
from vinelpr.datasets.summary import (
    DatasetSummary,
    RunSummary,
    describe_dataset,
    format_summary,
    summarize,
)

__all__ = [
    "BLT_NEGATIVE_RADIUS",
    "COLUMNS",
    "DEFAULT_MAX_GAP_S",
    "LAYOUTS",
    "NEGATIVE_RADIUS",
    "POSITIVE_RADIUS",
    "SEQUENCE_COLUMNS",
    "STAGES",
    "Campaign",
    "DatasetSummary",
    "DatasetWarning",
    "GpsTrack",
    "LoadReport",
    "Manifest",
    "RunSummary",
    "ScanRecord",
    "TrainingPairs",
    "associate",
    "describe_dataset",
    "detect_layout",
    "find_neighbours",
    "format_summary",
    "load_dataset",
    "read_calibration_yaml",
    "read_campaigns_yaml",
    "read_gps_csv",
    "resample_by_distance",
    "summarize",
    "training_pairs",
    "write_calibration_yaml",
    "write_campaigns_yaml",
]
