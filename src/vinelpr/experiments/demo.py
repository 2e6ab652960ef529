"""``vinelpr demo``: the story of the paper on the embedded default, a simulated vineyard.

1. simulate the ``demo`` preset (TEMPO-VINE layout; reused when already there);
2. print the dataset summary;
3. fuse every Livox/Velodyne pair (Livox below 10 m, Velodyne beyond) with pictures;
4. train MinkUNeXt-VINE on Livox, Velodyne and the fused cloud, and a (q, d)
   re-ranking head for each (the ``demo`` experiment of ``configs/experiments``);
5. evaluate run2 against run1 + run3 per campaign, without and with re-ranking;
6. print the sensor x re-ranking table and where the report is;
7. write a localisation map (``site.vlmap``: the fused model, its head and run1 + run3)
   for ``vinelpr localize``.

Everything is cached in the output folder, so a second run only re-prints.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vinelpr.experiments.reproduce import ReproduceResult, reproduce, shown_path
from vinelpr.experiments.workspace import Workspace

__all__ = ["DemoResult", "demo_table", "run_demo"]

Echo = Callable[[str], None]

#: Rough cost of each stage on two CPU cores, for the printed plan.
_PLAN = (
    ("simulate the demo vineyard (2,156 scans)", "about 1-2 min, skipped when present"),
    ("fuse 1,078 Livox/Velodyne pairs", "about 20 s"),
    ("train MinkUNeXt-VINE on livox, velodyne, fused", "about 2.5-4 min each"),
    ("train the three re-ranking heads", "about 15 s each"),
    ("describe and evaluate", "about 1-2 min"),
    ("write the localisation map site.vlmap", "about 10 s"),
)


@dataclass(frozen=True)
class DemoResult:
    """The demo's table (as text), report, map bundle and reproduction result."""

    table: str
    report: Path
    map_bundle: Path
    result: ReproduceResult


def demo_table(result: ReproduceResult) -> str:
    """The sensor x re-ranking table (R@1 / R@1%) of the demo experiment, as text."""
    from vinelpr.experiments.report import format_result_table
    from vinelpr.experiments.tables import ResultTable

    for experiment in result.results:
        for table in experiment.tables:
            if isinstance(table, ResultTable) and table.key == "final_rerank":
                return format_result_table(table, markdown=False)
    raise LookupError("the demo experiment produced no re-ranking table")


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
    from vinelpr.datasets import format_summary, load_dataset, summarize
    from vinelpr.experiments.spec import load_common, load_experiment
    from vinelpr.utils import set_num_threads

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
    )
    table = demo_table(result)
    echo("")
    echo("MinkUNeXt-VINE, run2 queries against run1 + run3, mean over campaigns")
    echo("cells: R@1 / R@1% (percent), measured on the simulated vineyard")
    echo(table)
    echo("")
    echo(f"report: {result.report}")
    bundle = _write_map(ws, root, Path(out) / "site.vlmap")
    results_csv = Path(out) / "localize" / "results.csv"
    echo(f"localisation map: {shown_path(bundle)}; try")
    echo(
        f"  vinelpr localize {shown_path(bundle)} --source {shown_path(_example_run(root))} "
        f"--out {shown_path(results_csv)}"
    )
    return DemoResult(table, result.report, bundle, result)


def _write_map(ws: Workspace, root: Path, target: Path) -> Path:
    """The fused model's map of run1 + run3 with its (q, d) head (kept when present)."""
    from vinelpr.localize import build_map

    run_dir = ws.model("minkunext_vine", "fused")
    head = ws.head(run_dir, ["q", "d"])
    newest = max(p.stat().st_mtime for p in (run_dir / "done.json", head))
    if target.is_file() and target.stat().st_mtime >= newest:
        return target
    build_map(run_dir, root, runs=["run1", "run3"], rerank_head=head, out=target)
    return target


def _example_run(root: Path) -> Path:
    """A run2 folder of the demo data to localise (the middle campaign)."""
    runs = sorted(root.glob("vmd/*/run2_*"))
    return runs[len(runs) // 2] if runs else root
