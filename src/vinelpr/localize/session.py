"""``vinelpr localize``: localise every scan of a source against a map, write the results.

Outputs, beside ``out`` (``results.csv``): one CSV row per localised scan and a
``<stem>_summary.json``; where GPS is present also ``<stem>_pr.csv`` and
``<stem>_pr.png`` (precision-recall over the confidence) and
``<stem>_trajectory.png`` (estimated vs true positions).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from vinelpr.datasets.gps import DEFAULT_MAX_GAP_S
from vinelpr.errors import CloudFormatError
from vinelpr.localize.bundle import read_bundle
from vinelpr.localize.evaluation import (
    SUCCESS_RADIUS,
    PrecisionRecall,
    plot_precision_recall,
    precision_recall,
    score_estimates,
)
from vinelpr.localize.latency import STAGES, StageLatency, latency_table, summarize_latency
from vinelpr.localize.localizer import DEFAULT_THRESHOLD, Localizer, Match, Query
from vinelpr.localize.stream import ScanFrame, StreamReport, open_stream
from vinelpr.preprocess.clean import EmptyCloudError
from vinelpr.utils import atomic_write_text, check_writable
from vinelpr.viz.trajectory import plot_trajectory_matches

__all__ = ["RESULT_COLUMNS", "LocalizationRun", "localize_frames", "localize_source"]

RESULT_COLUMNS: tuple[str, ...] = (
    "timestamp",
    "run",
    "easting",
    "northing",
    "confidence",
    "known",
    "top1_id",
    *(f"{stage}_ms" for stage in STAGES),
    "total_ms",
    "true_easting",
    "true_northing",
    "error_m",
    "success",
)
Echo = Callable[[str], None]


@dataclass
class LocalizationRun:
    """Everything one ``localize`` pass produced."""

    frames: list[ScanFrame]
    matches: list[Match]
    stream: StreamReport
    failed: int = 0
    curve: PrecisionRecall | None = None
    success_rate: float = float("nan")
    outputs: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def latency(self) -> dict[str, dict[str, float]]:
        """Median and p95 per stage."""
        return summarize_latency([m.latency for m in self.matches])

    def summary(self) -> str:
        """What the command line prints."""
        known = sum(m.known for m in self.matches)
        lines = [
            self.stream.summary(),
            f"localised {len(self.matches)} scans ({known} known places, {self.failed} failed)",
            latency_table(self.latency()),
        ]
        if self.curve is not None:
            lines.append(
                f"success (estimate within {SUCCESS_RADIUS:g} m): {self.success_rate:.1f}% of "
                f"{self.curve.num_queries} scans with GPS; F1max {self.curve.f1_max:.3f} at "
                f"confidence {self.curve.best_threshold:.3f}"
            )
        lines += [f"note: {note}" for note in self.notes]
        return "\n".join(lines)


#: Scans of a recording localised per forward pass (1.3x the throughput of one by one at
#: one thread on 2 cores; a robot's live stream localises each scan as it arrives).
DEFAULT_BATCH = 4


def localize_frames(
    localizer: Localizer,
    frames: Sequence[ScanFrame],
    progress: bool = True,
    batch: int = DEFAULT_BATCH,
) -> tuple[list[ScanFrame], list[Match], list[str]]:
    """Localise frames in order, ``batch`` scans per forward pass; scans that cannot be
    used (empty after cleaning, unreadable) are skipped and named in the returned notes."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    done: list[ScanFrame] = []
    matches: list[Match] = []
    notes: list[str] = []
    queued: list[tuple[ScanFrame, Query]] = []
    with tqdm(total=len(frames), desc="localize", unit="scan", disable=not progress) as bar:
        for frame in frames:
            query = _frame_query(localizer, frame, notes)
            if query is not None:
                queued.append((frame, query))
            if len(queued) >= batch:
                _flush(localizer, queued, done, matches, notes)
            bar.update(1)
        if queued:
            _flush(localizer, queued, done, matches, notes)
    return done, matches, notes


def _frame_query(localizer: Localizer, frame: ScanFrame, notes: list[str]) -> Query | None:
    """The frame's clouds as a query (None, with a note, when they cannot be read)."""
    try:
        clouds = frame.clouds()
    except (EmptyCloudError, CloudFormatError) as exc:
        notes.append(f"{frame.run} scan {frame.timestamp}: skipped ({exc})")
        return None
    if localizer.needs_pair:
        return Query(
            clouds.get("livox"),
            clouds.get("velodyne"),
            timestamp=frame.timestamp,
            pairing_ms=frame.pairing_ms,
        )
    return Query(cloud=clouds.get(localizer.sensor), timestamp=frame.timestamp)


def _flush(
    localizer: Localizer,
    queued: list[tuple[ScanFrame, Query]],
    done: list[ScanFrame],
    matches: list[Match],
    notes: list[str],
) -> None:
    """Localise the queued scans together; a batch holding an unusable scan (empty after
    cleaning, malformed) is localised one by one so that only that scan is skipped."""
    try:
        found = localizer.localize_many([query for _, query in queued])
        pairs = list(zip([frame for frame, _ in queued], found, strict=True))
    except (EmptyCloudError, CloudFormatError):
        pairs = []
        for frame, query in queued:
            try:
                pairs.append((frame, localizer.localize_many([query])[0]))
            except (EmptyCloudError, CloudFormatError) as exc:
                notes.append(f"{frame.run} scan {frame.timestamp}: skipped ({exc})")
    for frame, match in pairs:
        done.append(frame)
        matches.append(match)
    queued.clear()


def _fmt(value: float) -> str:
    return "" if not math.isfinite(value) else repr(float(value))


def _results_csv(frames: Sequence[ScanFrame], matches: Sequence[Match], scores: Any) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(RESULT_COLUMNS)
    for k, (frame, match) in enumerate(zip(frames, matches, strict=True)):
        latency: StageLatency = match.latency
        gps = frame.has_gps
        writer.writerow(
            [
                frame.timestamp,
                frame.run,
                _fmt(match.easting),
                _fmt(match.northing),
                repr(match.confidence),
                int(match.known),
                match.top_id,
                *(f"{getattr(latency, stage):.3f}" for stage in STAGES),
                f"{latency.total:.3f}",
                _fmt(frame.true_xy[0]) if gps else "",
                _fmt(frame.true_xy[1]) if gps else "",
                _fmt(scores.error[k]) if gps else "",
                int(scores.correct[k]) if gps else "",
            ]
        )
    return buffer.getvalue()


def _pr_csv(curve: PrecisionRecall) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, ["threshold", "precision", "recall", "f1"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(curve.rows())
    return buffer.getvalue()


def localize_source(
    bundle: str | Path,
    source: str | Path,
    out: str | Path,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    topics: Mapping[str, str] | None = None,
    runs: Sequence[str] | None = None,
    campaigns: Sequence[str] | None = None,
    device: str = "cpu",
    precision: str = "float32",
    progress: bool = True,
    plots: bool = True,
    echo: Echo | None = None,
) -> LocalizationRun:
    """Localise every scan (pair) of ``source`` against ``bundle``; write the results
    (``out`` is checked to be writable before any scan is read). ``precision``: that of
    the convolutions' products (``float32`` or ``bfloat16``)."""
    check_writable(out, "results")
    bundle_data = read_bundle(bundle)
    localizer = Localizer.from_bundle(bundle_data, device, threshold=threshold, precision=precision)
    sensors = ("livox", "velodyne") if localizer.needs_pair else (localizer.sensor,)
    tolerance = (bundle_data.fusion or {}).get("pair_tolerance_s", 0.05)
    max_gap = (bundle_data.source.get("data") or {}).get("gps_max_gap_s", DEFAULT_MAX_GAP_S)
    with open_stream(
        source,
        sensors,
        runs=runs,
        campaigns=campaigns,
        tolerance_s=tolerance,
        zone=bundle_data.database.zone or None,
        gps_max_gap_s=max_gap,
        topics=topics,
        progress=progress,
    ) as stream:
        frames, matches, notes = localize_frames(localizer, stream.frames, progress)
        result = LocalizationRun(frames, matches, stream.report, len(stream) - len(frames))
        result.notes = notes[:10] + ([f"... {len(notes) - 10} more"] if len(notes) > 10 else [])
    _write_outputs(result, localizer, Path(out), plots)
    if echo is not None:
        echo(result.summary())
        echo("written: " + ", ".join(str(p) for p in result.outputs.values()))
    return result


def _write_outputs(result: LocalizationRun, localizer: Localizer, out: Path, plots: bool) -> None:
    frames, matches = result.frames, result.matches
    truth = np.array([f.true_xy for f in frames]).reshape(-1, 2)
    estimates = np.array([[m.easting, m.northing] for m in matches]).reshape(-1, 2)
    map_xy = localizer.database.positions()
    scores = score_estimates(estimates, truth, map_xy)
    atomic_write_text(out, _results_csv(frames, matches, scores))
    result.outputs["results"] = out
    with_gps = np.array([f.has_gps for f in frames], dtype=bool)
    stem = out.with_suffix("")
    summary: dict[str, Any] = {
        "scans": len(matches),
        "failed": result.failed,
        "known": int(sum(m.known for m in matches)),
        "threshold": localizer.threshold,
        "stream": {
            "frames": result.stream.frames,
            "unpaired_livox": result.stream.unpaired_livox,
            "unused_velodyne": result.stream.unused_velodyne,
            "without_gps": result.stream.without_gps,
        },
        "latency_ms": result.latency(),
    }
    if with_gps.any():
        conf = np.array([m.confidence for m in matches])[with_gps]
        curve = precision_recall(conf, scores.correct[with_gps], scores.has_true_match[with_gps])
        result.curve = curve
        result.success_rate = 100.0 * float(scores.correct[with_gps].mean())
        summary.update(
            success_rate=result.success_rate,
            f1_max=curve.f1_max,
            best_threshold=curve.best_threshold,
            scans_with_gps=int(with_gps.sum()),
            scans_with_true_match=curve.num_true_matches,
        )
        result.outputs["pr_csv"] = atomic_write_text(
            stem.with_name(stem.name + "_pr.csv"), _pr_csv(curve)
        )
        if plots:
            result.outputs["pr_png"] = plot_precision_recall(
                curve, stem.with_name(stem.name + "_pr.png")
            )
            result.outputs["trajectory_png"] = plot_trajectory_matches(
                truth[with_gps],
                scores.correct[with_gps],
                stem.with_name(stem.name + "_trajectory.png"),
                evaluated=scores.has_true_match[with_gps],
                database_xy=map_xy,
                estimate_xy=estimates[with_gps],
                zone=localizer.database.zone,
                title=f"localisation of {int(with_gps.sum())} scans: estimate (x) vs GPS",
                score=f"success (estimate within {SUCCESS_RADIUS:g} m)",
            )
    result.outputs["summary"] = atomic_write_text(
        stem.with_name(stem.name + "_summary.json"),
        json.dumps(_finite(summary), indent=2, allow_nan=False) + "\n",
    )


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
