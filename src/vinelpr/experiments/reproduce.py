"""``vinelpr reproduce``: run experiments of an experiments folder and write their report.

The folder is :func:`vinelpr.experiments.spec.experiments_folder`: ``--experiments DIR``,
else ``configs/experiments`` in the working directory, else the packaged copy.

Everything is resumable: trained models are found again by configuration hash (an
unfinished one resumes from its last epoch), heads and evaluations by the hash of
their inputs, and the report is rewritten from them at the end of every run.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vinelpr.experiments.catalog import ExperimentResult, run_experiment
from vinelpr.experiments.report import write_report
from vinelpr.experiments.spec import SUITE, ExperimentSpec, load_common, load_experiment
from vinelpr.experiments.workspace import Workspace
from vinelpr.utils import set_num_threads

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
    """The report's machine line: processor, cores, their vector instructions and the
    float32 product kernel they select (results differ in the last bits between kernels,
    and training follows), GPU, threads and versions."""
    import torch

    from vinelpr.sparse.products import cpu_capability, onednn_products

    cores = os.cpu_count() or 0
    device = "no GPU" if not torch.cuda.is_available() else torch.cuda.get_device_name(0)
    kernel = "oneDNN" if onednn_products() else "torch.mm"
    return (
        f"{platform.processor() or platform.machine()}, {cores} CPU cores "
        f"({cpu_capability() or 'unknown'}; float32 products through {kernel}), {device}; "
        f"{threads} torch threads; Python {platform.python_version()}, torch {torch.__version__}"
    )


def shown_path(path: Path | str | None) -> str:
    """A path as the report shows it: relative to the working folder when inside it
    (symbolic links are kept, so a readable link is shown as itself)."""
    if path is None:
        return "-"
    absolute = Path(os.path.abspath(path))
    try:
        return str(absolute.relative_to(Path(os.path.abspath(os.getcwd()))))
    except ValueError:
        return str(absolute)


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


def _run_time(ws: Workspace, seconds: float) -> str:
    """``12 min 3 s in this run (simulate 1 min 50 s, fuse 20 s, ...)`` plus training."""
    timings = ", ".join(f"{k} {_format_seconds(v)}" for k, v in ws.timings.items())
    return (
        f"{_format_seconds(seconds)} in this run ({timings or 'everything reused'})"
        + _training_time(ws)
    )


def _earlier_context(out: Path) -> dict[str, str]:
    """The context of the report a previous run wrote into ``out`` (empty if none)."""
    try:
        document = json.loads((out / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    context = document.get("context") if isinstance(document, dict) else None
    if not isinstance(context, dict):
        return {}
    return {str(k): str(v) for k, v in context.items()}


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
    started: float | None = None,
) -> ReproduceResult:
    """Run an experiment (or a suite such as ``all``) and write its report.

    ``data`` / ``blt_data``: TEMPO-VINE-like and BLT-like datasets (simulated at the
    scale's preset into ``out/data/`` when not given or empty). ``models_dir``
    (default ``out/models``) may be shared between reproductions to reuse models.
    ``device``: where scans are described and heads trained (training follows each
    config's ``train.device``, ``auto`` by default).
    ``workspace``: continue in an existing one (its folders, data and scale are used).
    ``started``: the ``time.perf_counter()`` at which the caller's work began (the run
    time then includes what it did in the workspace before, e.g. the demo's fusion).
    """

    start = time.perf_counter() if started is None else started
    set_num_threads(threads)
    spec = load_experiment(experiment, experiments_dir)
    common = load_common(spec.folder)
    common.scale(scale)  # an unknown scale fails before any work
    specs: list[ExperimentSpec] = (
        [load_experiment(name, spec.folder) for name in spec.include]
        if spec.kind == SUITE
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
    context = {
        "command": f"`{command}`" if command else f"reproduce {spec.name} --scale {scale}",
        "commit": _commit(spec.folder),
        "machine": _machine(threads),
        "scale": scale,
        "data": _data_origin(ws, given, {s.dataset for s in specs}),
        "run time": _run_time(ws, seconds),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    if not ws.timings:
        # nothing was computed: keep the time and date of the run that computed the
        # results, and say that this one only re-printed them
        earlier = _earlier_context(ws.out)
        if earlier.get("run time") and earlier.get("date"):
            context["re-printed"] = (
                f"{context['date']} at commit {context['commit']} in "
                f"{_format_seconds(seconds)}: everything was reused, so commit, run time "
                "and date are those of the run that computed the results"
            )
            for key in ("commit", "run time", "date"):
                context[key] = earlier.get(key, context[key])
    report = write_report(results, ws.out, title=f"vinelpr results: {spec.title}", context=context)
    echo(f"report: {shown_path(report)}")
    return ReproduceResult(report, ws.out, results, seconds, dict(ws.timings))
