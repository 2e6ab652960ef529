"""Small synthetic manifests of one campaign (05, flowering) for the re-ranking tests."""

from __future__ import annotations

import numpy as np

from vinelpr.datasets import Manifest


def campaign_manifest(runs: np.ndarray, x: np.ndarray, y: np.ndarray) -> Manifest:
    """Livox scans of campaign 05 of the tempo_vine site ``vineyard``: one per entry of
    ``runs``, at local (x, y) metres, 0.1 s apart, with RTK-fixed GPS in zone 32N."""
    return Manifest(
        dataset="tempo_vine",
        site="vineyard",
        campaign="05",
        date="",
        stage="flowering",
        run=runs,
        sensor="livox",
        timestamp=np.arange(len(runs)) * 10**8,
        path=[f"{r}/{i}.csv" for i, r in enumerate(runs)],
        easting=500_000.0 + np.asarray(x, dtype=np.float64),
        northing=4_000_000.0 + np.asarray(y, dtype=np.float64),
        zone="32N",
        gps_status=4,
    )
