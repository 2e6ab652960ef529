"""Dataset summaries: what a manifest holds, as numbers and as a printable table."""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinelpr.datasets.loader import load_dataset
from vinelpr.datasets.manifest import Manifest
from vinelpr.datasets.report import LoadReport

_RUN_COLUMNS = ("dataset", "site", "campaign", "run")


@dataclass(frozen=True)
class RunSummary:
    """One run (dataset, site, campaign, run) of a manifest."""

    label: str
    dataset: str
    site: str
    campaign: str
    date: str
    stage: str
    run: str
    scans_per_sensor: dict[str, int]
    track_length_m: float
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        """Seconds from the first to the last scan."""
        return (self.end_ns - self.start_ns) / 1e9


@dataclass(frozen=True)
class DatasetSummary:
    """Totals of a manifest; ``track_length_m`` sums the runs' track lengths."""

    num_scans: int
    datasets: tuple[str, ...]
    sites: tuple[str, ...]
    campaigns: tuple[tuple[str, str, str], ...]  # (campaign, date, stage)
    stages: tuple[str, ...]
    sensors: tuple[str, ...]
    zones: tuple[str, ...]
    scans_per_sensor: dict[str, int]
    runs: tuple[RunSummary, ...]
    track_length_m: float
    start_ns: int
    end_ns: int
    notes: tuple[str, ...] = field(default=())

    @property
    def scans_per_run(self) -> dict[str, int]:
        """Run label -> number of scans (all sensors)."""
        return {run.label: sum(run.scans_per_sensor.values()) for run in self.runs}

    @property
    def duration_s(self) -> float:
        """Seconds from the first to the last scan of the whole manifest."""
        return (self.end_ns - self.start_ns) / 1e9


def track_length(xy: np.ndarray) -> float:
    """Sum of the distances between consecutive positions (rows in travel order)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def _run_label(dataset: str, site: str, campaign: str, run: str) -> str:
    parts = [p for p in (site, campaign, run) if p]
    label = "/".join(dict.fromkeys(parts)) or dataset
    return label


def summarize(manifest: Manifest, report: LoadReport | None = None) -> DatasetSummary:
    """Summarise ``manifest`` (and the skips and notes of ``report``, when given).

    A run's track length is measured along the sensor with the most scans in that
    run (ties: the first name): the sum of GPS distances between its consecutive
    scans in time order.
    """
    runs = []
    for (dataset, site, campaign, run), rows in manifest.groups(_RUN_COLUMNS):
        part = manifest.select(rows)
        sensors, counts = np.unique(part.sensor, return_counts=True)
        per_sensor = {str(s): int(c) for s, c in zip(sensors, counts, strict=True)}
        longest = str(sensors[int(np.argmax(counts))])
        track = part.where(sensor=longest)
        order = np.argsort(track.timestamp, kind="stable")
        dates = [d for d in part.unique("date").tolist() if d]
        stages = [s for s in part.unique("stage").tolist() if s]
        runs.append(
            RunSummary(
                label=_run_label(dataset, site, campaign, run),
                dataset=dataset,
                site=site,
                campaign=campaign,
                date=",".join(dates),
                stage=",".join(stages),
                run=run,
                scans_per_sensor=per_sensor,
                track_length_m=track_length(track.positions()[order]),
                start_ns=int(part.timestamp.min()),
                end_ns=int(part.timestamp.max()),
            )
        )
    sensors, counts = np.unique(manifest.sensor, return_counts=True)
    campaigns = tuple(
        (str(key[0]), str(key[1]), str(key[2]))
        for key, _ in manifest.groups(("campaign", "date", "stage"))
        if key[0]
    )
    empty = len(manifest) == 0
    return DatasetSummary(
        num_scans=len(manifest),
        datasets=tuple(manifest.unique("dataset").tolist()),
        sites=tuple(s for s in manifest.unique("site").tolist() if s),
        campaigns=campaigns,
        stages=tuple(s for s in manifest.unique("stage").tolist() if s),
        sensors=tuple(str(s) for s in sensors),
        zones=tuple(manifest.unique("zone").tolist()),
        scans_per_sensor={str(s): int(c) for s, c in zip(sensors, counts, strict=True)},
        runs=tuple(runs),
        track_length_m=float(sum(r.track_length_m for r in runs)),
        start_ns=0 if empty else int(manifest.timestamp.min()),
        end_ns=0 if empty else int(manifest.timestamp.max()),
        notes=tuple(report.lines()) if report is not None else (),
    )


#: Timestamps before 2001-09-09 (1e18 ns) are read as times since the start of a
#: recording (odometry and SLAM outputs), not as dates.
_EPOCH_DATES_FROM_NS = 10**18


def _iso(ns: int) -> str:
    if abs(ns) < _EPOCH_DATES_FROM_NS:
        return f"{ns / 1e9:.1f} s"
    moment = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.timezone.utc)
    return moment.strftime("%Y-%m-%d %H:%M:%S UTC")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def _table(header: list[str], rows: list[list[str]], numeric: set[int]) -> list[str]:
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows, strict=True)]

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.rjust(w) if i in numeric else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    return [line(header), line(["-" * w for w in widths]), *[line(r) for r in rows]]


def format_summary(summary: DatasetSummary) -> str:
    """A readable fixed-width report: totals, then one table row per run, then notes."""
    lines = [
        f"datasets:     {', '.join(summary.datasets) or '-'}",
        f"scans:        {summary.num_scans}",
        "sensors:      "
        + (", ".join(f"{s} ({n})" for s, n in summary.scans_per_sensor.items()) or "-"),
        f"sites:        {', '.join(summary.sites) or '-'}",
        f"stages:       {', '.join(summary.stages) or '-'}",
        f"UTM zone:     {', '.join(z or 'local metres' for z in summary.zones) or '-'}",
        f"track length: {summary.track_length_m:.1f} m",
    ]
    if summary.num_scans:
        lines.append(
            f"time span:    {_iso(summary.start_ns)} .. {_iso(summary.end_ns)} "
            f"({_duration(summary.duration_s)})"
        )
    if summary.campaigns:
        lines += ["", "campaigns:"]
        lines += _table(
            ["campaign", "date", "stage"],
            [[c, d or "-", s or "-"] for c, d, s in summary.campaigns],
            set(),
        )
    if summary.runs:
        sensors = list(summary.sensors)
        header = ["run", "date", "stage", *sensors, "scans", "length_m", "duration_s"]
        rows = [
            [
                run.label,
                run.date or "-",
                run.stage or "-",
                *[str(run.scans_per_sensor.get(s, 0)) for s in sensors],
                str(sum(run.scans_per_sensor.values())),
                f"{run.track_length_m:.1f}",
                f"{run.duration_s:.1f}",
            ]
            for run in summary.runs
        ]
        lines += ["", "runs:"]
        lines += _table(header, rows, numeric=set(range(3, len(header))))
    if summary.notes:
        lines += ["", "notes:"]
        lines += [f"  {note}" for note in summary.notes]
    return "\n".join(lines)


def describe_dataset(root: str | os.PathLike[str], layout: str = "auto", **options: Any) -> str:
    """Load ``root`` and return its printable summary (``vinelpr dataset summary PATH``).

    Skipped items and notes appear in the text instead of as warnings.
    """
    manifest, report = load_dataset(root, layout, return_report=True, warn=False, **options)
    return format_summary(summarize(manifest, report))
