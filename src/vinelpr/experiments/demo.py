"""``vinelpr demo``: the story of the paper on the embedded default, a simulated vineyard.

1. simulate the ``demo`` preset (TEMPO-VINE layout; reused when already there);
2. print the dataset summary;
3. fuse every Livox/Velodyne pair (Livox below 10 m, Velodyne beyond) with pictures;
4. train MinkUNeXt-VINE on Livox, Velodyne and the fused cloud, and two re-ranking
   heads for each: the paper's (q, d) and the default (q, d, sc), which also sees the
   pair's Scan Context distance (the ``demo`` experiment of the experiment
   specifications);
5. evaluate run2 against run1 + run3 per campaign, without and with re-ranking;
6. print the sensor x re-ranking table, which epoch each model kept, and where the
   report is;
7. write a localisation map (``site.vlmap``: the fused model, its default head and
   run1 + run3) for ``vinelpr localize``;
8. leave readable names (``models/<sensor>`` -> the hashed run folder, and
   ``rerank_q_d.pt`` / ``rerank_q_d_sc.pt`` beside the hashed heads) and print the next
   commands with them.

What it prints is also written to ``tables/`` (``demo.txt``, ``evaluate_<sensor>.txt``,
``epochs.txt``), the files the README's copies are checked against. Everything is cached
in the output folder, so a second run only re-prints.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vinelpr.datasets import format_summary, load_dataset, summarize
from vinelpr.experiments.catalog import inputs_label
from vinelpr.experiments.report import format_result_table
from vinelpr.experiments.reproduce import ReproduceResult, reproduce, shown_path
from vinelpr.experiments.spec import PACKAGED_CONFIGS, load_common, load_experiment
from vinelpr.experiments.tables import ResultTable
from vinelpr.experiments.workspace import Workspace
from vinelpr.localize import build_map
from vinelpr.rerank import DEFAULT_INPUTS
from vinelpr.training.logbook import kept_epoch
from vinelpr.training.runs import head_stem
from vinelpr.utils import atomic_write_text, set_num_threads

#: The training configuration the walkthrough retrains with.
DEMO_CONFIG = "minkunext_vine_demo.yaml"

__all__ = ["DEMO_SENSORS", "DemoResult", "demo_table", "link_readable_names", "run_demo"]

#: The sensors the demo trains a model for, in the order of its table.
DEMO_SENSORS = ("livox", "velodyne", "fused")
#: The re-ranking head of the demo's map and evaluation tables (the default head).
DEMO_HEAD_INPUTS = DEFAULT_INPUTS
TABLE_TITLE = (
    "MinkUNeXt-VINE, run2 queries against run1 + run3, mean over campaigns\n"
    "cells: R@1 / R@1% (percent), measured on the simulated vineyard"
)

Echo = Callable[[str], None]

#: Rough cost of each stage on two idle CPU cores (measured; slower under load).
_PLAN = (
    ("simulate the demo vineyard (2,156 scans)", "about 30-60 s, skipped when present"),
    ("fuse 1,078 Livox/Velodyne pairs", "about 10 s"),
    ("train MinkUNeXt-VINE on livox, velodyne, fused", "about 1.5 min each"),
    ("train two re-ranking heads per model", "about 10-30 s each"),
    ("describe and evaluate", "about 1 min"),
    ("write the localisation map site.vlmap", "about 10 s"),
)


@dataclass(frozen=True)
class DemoResult:
    """The demo's table (as text), report, map bundle and reproduction result."""

    table: str
    report: Path
    map_bundle: Path
    result: ReproduceResult


def _rerank_table(result: ReproduceResult):
    for experiment in result.results:
        for table in experiment.tables:
            if isinstance(table, ResultTable) and table.key == "final_rerank":
                return table
    raise LookupError("the demo experiment produced no re-ranking table")


def demo_table(result: ReproduceResult) -> str:
    """The sensor x re-ranking table (R@1 / R@1%) of the demo experiment, as text."""
    return format_result_table(_rerank_table(result), markdown=False)


def run_demo(
    out: Path,
    *,
    data: Path | None = None,
    seed: int = 0,
    scale: str = "demo",
    threads: int = 2,
    experiments_dir: Path | None = None,
    progress: bool = True,
    echo: Echo = print,
) -> DemoResult:
    """Run the demo into ``out`` (dataset in ``out/data`` unless ``data`` is given)."""
    started = time.perf_counter()
    set_num_threads(threads)
    spec = load_experiment("demo", experiments_dir)
    common = load_common(spec.folder)
    root = Path(data) if data is not None else Path(out) / "data"
    echo("vinelpr demo: MinkUNeXt-VINE++ on a simulated vineyard (not TEMPO-VINE)")
    for index, (stage, estimate) in enumerate(_PLAN, 1):
        echo(f"  {index}. {stage} ({estimate})")
    echo("")
    ws = Workspace(
        common=common,
        scale_name=scale,
        out=Path(out).resolve(),
        models_dir=(Path(out) / "models").resolve(),
        data_roots={"tempo_vine": root},
        seed=seed,
        threads=threads,
        progress=progress,
        echo=echo,
    )
    root = ws.dataset_root("tempo_vine")
    manifest, report = load_dataset(root, return_report=True, warn=False)
    echo(format_summary(summarize(manifest, report)))
    echo("")
    echo("heterogeneous early fusion (Livox < 10 m, Velodyne beyond):")
    ws.dataset_root("tempo_vine", need_fused=True)
    echo(f"fused-cloud pictures: {shown_path(root)}/fusion_<stage>.png")
    echo("")
    result = reproduce(
        spec.name,
        data=root,
        scale=scale,
        out=out,
        experiments_dir=Path(spec.folder),
        seed=seed,
        threads=threads,
        progress=progress,
        command=f"vinelpr demo --out {out} --seed {seed}",
        echo=echo,
        workspace=ws,
        started=started,
    )
    tables = Path(out) / "tables"
    table = demo_table(result)
    echo("")
    echo(TABLE_TITLE)
    echo(table)
    atomic_write_text(tables / "demo.txt", f"{TABLE_TITLE}\n{table}\n")
    _copy_evaluation_tables(result, tables)
    echo("")
    # the trained runs and heads (all reused from the reproduction above)
    runs = {sensor: ws.model("minkunext_vine", sensor) for sensor in DEMO_SENSORS}
    heads = {
        sensor: [ws.head(run, list(inputs)) for inputs in spec.rerank_inputs]
        for sensor, run in runs.items()
    }
    map_head = ws.head(runs["fused"], list(DEMO_HEAD_INPUTS))
    epochs = _kept_epochs(ws, runs)
    echo("checkpoints used (best.pt, chosen on the validation zones of the training runs):")
    for line in epochs:
        echo(f"  {line}")
    atomic_write_text(tables / "epochs.txt", "\n".join(epochs) + "\n")
    echo("")
    echo(f"report: {shown_path(result.report)}")
    bundle = _write_map(runs["fused"], map_head, root, Path(out) / "site.vlmap")
    names = link_readable_names(ws.models_dir, runs, heads)
    echo(f"localisation map: {shown_path(bundle)}")
    echo("")
    echo("next (the README's walkthrough continues from here):")
    for command in _next_commands(Path(out), root, bundle, _example_run(root), names):
        echo(f"  {command}")
    return DemoResult(table, result.report, bundle, result)


def _copy_evaluation_tables(result: ReproduceResult, folder: Path) -> None:
    """``evaluate_<sensor>.txt``: the table `vinelpr evaluate --rerank` prints for each
    sensor's model with its head (copied from the evaluation the demo table was read from)."""
    table = _rerank_table(result)
    column = inputs_label(DEMO_HEAD_INPUTS)
    for sensor in table.rows:
        cell = table.cells.get((sensor, column))
        source = None if cell is None else Path(cell.source).parent / "table.txt"
        if source is not None and source.is_file():
            atomic_write_text(folder / f"evaluate_{sensor}.txt", source.read_text("utf-8"))


def _kept_epochs(ws: Workspace, runs: dict[str, Path]) -> list[str]:
    """One line per sensor: which epoch its checkpoint holds and why."""
    lines = []
    for sensor, run_dir in runs.items():
        config = ws.training_config("minkunext_vine", sensor, None, "tempo_vine")
        try:
            rows = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
            kept = kept_epoch(rows, config.train.early_stop_metric)
        except (OSError, ValueError):
            lines.append(f"{sensor:<9} (no readable metrics.json in {shown_path(run_dir)})")
            continue
        lines.append(f"{sensor:<9} {kept.describe()}")
    return lines


def link_readable_names(
    models_dir: Path, runs: dict[str, Path], heads: dict[str, list[Path]]
) -> dict[str, Path]:
    """``<models_dir>/<sensor>`` links to each sensor's hashed run folder, and
    ``rerank_q_d.pt`` (``<stem>-<hash>.pt`` -> ``<stem>.pt``, with its ``.sha256`` and
    ``.json``) beside each hashed head; returns sensor -> readable run path (the hashed
    folder where links are not possible)."""
    names: dict[str, Path] = {}
    for sensor, run_dir in runs.items():
        linked = _link(models_dir / sensor, Path(run_dir.name))
        for head in heads[sensor]:
            readable = head.stem.rpartition("-")[0] or head.stem
            for target, link in (
                (head.name, f"{readable}.pt"),
                (head.name + ".sha256", f"{readable}.pt.sha256"),
                (head.with_suffix(".json").name, f"{readable}.json"),
            ):
                if (run_dir / target).is_file():
                    _link(run_dir / link, Path(target))
        names[sensor] = models_dir / sensor if linked else run_dir
    return names


def _link(link: Path, target: Path) -> bool:
    """Point ``link`` at ``target`` (relative to the link's folder), replacing an older
    link atomically; False where the file system has no symbolic links."""
    if link.is_symlink() and os.readlink(link) == str(target):
        return True
    if link.exists() and not link.is_symlink():
        return False  # a real file or folder of the user's: never replaced
    temporary = link.with_name(f".{link.name}.link-{os.getpid()}")
    try:
        temporary.unlink(missing_ok=True)
        temporary.symlink_to(target)
        os.replace(temporary, link)
    except OSError:
        temporary.unlink(missing_ok=True)
        return False
    return True


def _next_commands(
    out: Path, data: Path, bundle: Path, run: Path, names: dict[str, Path]
) -> list[str]:
    """The walkthrough's commands with the demo's real paths."""
    fused = shown_path(names.get("fused", out / "models" / "fused"))
    results_csv = shown_path(out / "localize" / "results.csv")
    head = head_stem(DEMO_HEAD_INPUTS)
    default_data = Path("runs/demo/data").resolve()
    retrain = "" if data.resolve() == default_data else f" --set data.root={shown_path(data)}"
    config = Path("configs") / DEMO_CONFIG  # a checkout's copy, else the packaged one
    config = config if config.is_file() else PACKAGED_CONFIGS / DEMO_CONFIG
    return [
        f"vinelpr evaluate {shown_path(out)} --sensor fused",
        f"vinelpr evaluate {shown_path(out)} --sensor fused --rerank {fused}/{head}.pt",
        f"vinelpr rerank train {fused} --inputs q,d,q-d,sc",
        f"vinelpr map info {shown_path(bundle)}",
        f"vinelpr localize {shown_path(bundle)} --source {shown_path(run)} --out {results_csv}",
        f"vinelpr train --config {shown_path(config)}{retrain}",
    ]


def _write_map(run_dir: Path, head: Path, root: Path, target: Path) -> Path:
    """The map of run1 + run3 of the model in ``run_dir`` with its head (kept when newer
    than both)."""
    newest = max(p.stat().st_mtime for p in (run_dir / "done.json", head))
    if target.is_file() and target.stat().st_mtime >= newest:
        return target
    build_map(run_dir, root, runs=["run1", "run3"], rerank_head=head, out=target)
    return target


def _example_run(root: Path) -> Path:
    """A run2 folder of the demo data to localise (the middle campaign)."""
    runs = sorted(root.glob("vmd/*/run2_*"))
    return runs[len(runs) // 2] if runs else root
