"""Importers: recordings of other tools written into a dataset layout."""

from __future__ import annotations

from vinelpr.datasets.importers.bag import ImportReport, SensorReport, import_bag

__all__ = ["ImportReport", "SensorReport", "import_bag"]
