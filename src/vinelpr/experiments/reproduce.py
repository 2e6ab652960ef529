"""``vinelpr reproduce``: run experiments of ``configs/experiments/`` and write their report.

Everything is resumable: trained models are found again by configuration hash (an
unfinished one resumes from its last epoch), heads and evaluations by the hash of
their inputs, and the report is rewritten from them at the end of every run.
"""

from __future__ import annotations

import math
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vinelpr.experiments.catalog import ExperimentResult, run_experiment
from vinelpr.experiments.report import write_report
from vinelpr.experiments.spec import ExperimentSpec, load_common, load_experiment
from vinelpr.experiments.workspace import Workspace

__all__ = ["ReproduceResult", "reproduce", "shown_path"]

Echo = Callable[[str], None]


@dataclass(frozen=True)
class ReproduceResult:
    """The report written and what each experiment measured."""

    report: Path
    out: Path
    results: list[ExperimentResult]
    seconds: float
    timings: dict[str, float]


def _commit(folder: Path) -> str:
    try:
        done = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() or "unknown"


def _machine(threads: int) -> str:
    import os

    import torch

    cores = os.cpu_count() or 0
    device = "no GPU" if not torch.cuda.is_available() else torch.cuda.get_device_name(0)
    return (
        f"{platform.processor() or platform.machine()}, {cores} CPU cores, {device}; "
        f"{threads} torch threads; Python {platform.python_version()}, torch {torch.__version__}"
    )


def shown_path(path: Path | str | None) -> str:
    """A path as the report shows it: relative to the working folder when inside it."""
    if path is None:
        return "-"
    resolved = Path(path).resolve()
    try:
        return str(resolved.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(resolved)


def _data_origin(ws: Workspace, given: dict[str, Path | None], kinds: set[str]) -> str:
    parts = []
    for kind in sorted(kinds):
        root = ws.data_roots.get(kind)
        real = "TEMPO-VINE" if kind == "tempo_vine" else "BLT"
        if given.get(kind) is not None:
            simulated = root is not None and (Path(root) / "world.json").is_file()
            note = (
                f" (written by `vinelpr simulate`, not the real {real} data)" if simulated else ""
            )
            parts.append(f"{kind}: the dataset in {shown_path(root)}{note}")
        else:
            spec = ws.scale.simulate if kind == "tempo_vine" else ws.scale.simulate_blt
            parts.append(
                f"{kind}: simulated by `vinelpr simulate` (preset {spec.preset}, seed {ws.seed}) "
                f"in {shown_path(root)}, not the real {real} data"
            )
    return "; ".join(parts)


def _format_seconds(seconds: float) -> str:
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest} s" if minutes else f"{rest} s"


def _training_time(ws: Workspace) -> str:
    """The training time of every model the report uses, earlier runs included."""
    if not ws.model_seconds:
        return ""
    known = [s for s in ws.model_seconds.values() if math.isfinite(s)]
    return (
        f"; the {len(ws.model_seconds)} backbones it uses took "
        f"{_format_seconds(sum(known))} to train"
    )


def reproduce(
    experiment: str | Path,
    *,
    data: Path | None = None,
    blt_data: Path | None = None,
    scale: str = "demo",
    out: Path | None = None,
    models_dir: Path | None = None,
    experiments_dir: Path | None = None,
    seed: int = 0,
    threads: int = 2,
    device: str = "cpu",
    progress: bool = True,
    command: str = "",
    echo: Echo = print,
    workspace: Workspace | None = None,
) -> ReproduceResult:
    """Run an experiment (or a suite such as ``all``) and write its report.

    ``data`` / ``blt_data``: TEMPO-VINE-like and BLT-like datasets (simulated at the
    scale's preset into ``out/data/`` when not given or empty). ``models_dir``
    (default ``out/models``) may be shared between reproductions to reuse models.
    ``device``: where scans are described and heads trained (training follows each
    config's ``train.device``, ``auto`` by default).
    ``workspace``: continue in an existing one (its folders, data and scale are used).
    """
    from vinelpr.utils import set_num_threads

    start = time.perf_counter()
    set_num_threads(threads)
    spec = load_experiment(experiment, experiments_dir)
    common = load_common(spec.folder)
    common.scale(scale)  # an unknown scale fails before any work
    specs: list[ExperimentSpec] = (
        [load_experiment(name, spec.folder) for name in spec.include]
        if spec.kind == "suite"
        else [spec]
    )
    out = Path(out) if out is not None else Path("runs") / f"reproduce-{spec.name}-{scale}"
    given = {"tempo_vine": data, "blt": blt_data}
    ws = workspace or Workspace(
        common=common,
        scale_name=scale,
        out=out.resolve(),
        models_dir=(Path(models_dir) if models_dir is not None else out / "models").resolve(),
        data_roots=dict(given),
        seed=seed,
        threads=threads,
        progress=progress,
        echo=echo,
        device=device,
    )
    results = []
    for index, item in enumerate(specs, 1):
        echo(f"[{index}/{len(specs)}] {item.title} ({item.name})")
        began = time.perf_counter()
        results.append(run_experiment(ws, item))
        took = _format_seconds(time.perf_counter() - began)
        echo(f"[{index}/{len(specs)}] {item.name} done in {took}")
    seconds = time.perf_counter() - start
    timings = ", ".join(f"{k} {_format_seconds(v)}" for k, v in ws.timings.items())
    context = {
        "command": f"`{command}`" if command else f"reproduce {spec.name} --scale {scale}",
        "commit": _commit(spec.folder),
        "machine": _machine(threads),
        "scale": scale,
        "data": _data_origin(ws, given, {s.dataset for s in specs}),
        "run time": f"{_format_seconds(seconds)} in this run ({timings or 'everything reused'})"
        + _training_time(ws),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    report = write_report(results, ws.out, title=f"vinelpr results: {spec.title}", context=context)
    echo(f"report: {report}")
    return ReproduceResult(report, ws.out, results, seconds, dict(ws.timings))
