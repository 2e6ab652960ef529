"""Command-line interface: a thin layer over the library, one function per subcommand.

Library modules are imported inside the commands, so ``vinelpr --help`` stays fast
and a missing optional dependency only affects the command that needs it.
"""

from __future__ import annotations

import errno
import sys
from collections.abc import Callable, Sequence
from functools import wraps
from pathlib import Path
from typing import Any, TypeVar

import click

from vinelpr import __version__
from vinelpr.errors import VinelprError

F = TypeVar("F", bound=Callable[..., Any])


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _os_error_message(exc: OSError) -> str:
    """``cannot write /x/y: No space left on device (errno 28); free some space ...``."""
    names = [name for name in (exc.filename, exc.filename2) if name]
    where = " -> ".join(str(name) for name in names) or "a file"
    reason = exc.strerror or str(exc) or type(exc).__name__
    hint = _OS_HINTS.get(exc.errno or 0, "check the path and its permissions, then run again")
    return f"cannot access {where}: {reason}; {hint}"


_OS_HINTS = {
    errno.ENOSPC: "free some space (or write elsewhere) and run again",
    errno.EDQUOT: "free some space (or write elsewhere) and run again",
    errno.EACCES: "choose a folder you may write to (or fix its permissions)",
    errno.EPERM: "choose a folder you may write to (or fix its permissions)",
    errno.EROFS: "the file system is read-only: choose another folder",
    errno.ENOTDIR: "a file stands where a folder is needed: choose another path",
    errno.EEXIST: "a file stands where a folder is needed: choose another path",
    errno.EISDIR: "a folder stands where a file is needed: choose another path",
    errno.ENOENT: "check that the path exists",
}


class _RegistryChoice(click.Choice):
    """A choice among a registry's names, looked up when first needed, so that
    ``vinelpr --help`` does not import the registries' packages."""

    def __init__(self, names: Callable[[], Sequence[str]], *extra: str) -> None:
        self._names = names
        self._extra = extra
        self._loaded: tuple[str, ...] | None = None
        super().__init__([])

    @property  # type: ignore[override]
    def choices(self) -> tuple[str, ...]:
        if self._loaded is None:
            self._loaded = (*self._extra, *self._names())
        return self._loaded

    @choices.setter
    def choices(self, value: Sequence[str]) -> None:
        pass  # the registry is the one source


def _layout_names() -> tuple[str, ...]:
    from vinelpr.datasets.layouts import LAYOUT_NAMES

    return LAYOUT_NAMES


def _preset_names() -> tuple[str, ...]:
    from vinelpr.sim.presets import PRESETS

    return tuple(PRESETS)


def _friendly_errors(func: F) -> F:
    """Turn bad input into one ``error:`` line and exit status 1.

    vinelpr's own errors, operating-system errors (a full disk, a read-only or missing
    folder), text that is not UTF-8 and configuration validation errors are reported
    in one line; anything else is a bug and keeps its traceback.
    """
    from pydantic import ValidationError

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except VinelprError as exc:
            message = str(exc)
        except OSError as exc:
            message = _os_error_message(exc)
        except UnicodeDecodeError as exc:
            message = f"a file is not UTF-8 text ({exc}); save it as UTF-8"
        except ValidationError as exc:
            from vinelpr.config import format_validation_error

            message = f"invalid settings: {format_validation_error(exc)}"
        click.echo(f"error: {_one_line(message)}", err=True)
        sys.exit(1)

    return wrapper  # type: ignore[return-value]


force_option = click.option(
    "--force",
    is_flag=True,
    help="Break a stale lock left by an interrupted vinelpr process on the output.",
)


config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="YAML configuration file.",
)
set_option = click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY.PATH=VALUE",
    help="Override a configuration value (repeatable), e.g. --set fusion.split_range=12.",
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="vinelpr")
def main() -> None:
    """vinelpr: LiDAR place recognition for vineyards (MinkUNeXt-VINE++)."""
    from vinelpr.system import keep_freed_memory

    keep_freed_memory()  # training steps reuse their memory instead of faulting it in


@main.command()
def info() -> None:
    """Print versions, threads and compute devices."""
    from vinelpr.system import system_info

    for key, value in system_info().items():
        click.echo(f"{key:<22} {value}")


@main.group()
def dataset() -> None:
    """Inspect datasets (TEMPO-VINE, BLT or generic sequence layouts)."""


@dataset.command("summary")
@click.argument("path", type=click.Path(path_type=Path))
@click.option(
    "--layout",
    type=_RegistryChoice(_layout_names, "auto"),
    default="auto",
    show_default=True,
)
@click.option(
    "--resample",
    type=float,
    default=0.0,
    show_default=True,
    help="Keep a scan every N metres of travel before summarising (0 keeps all).",
)
@click.option("--scans", help="Generic sequence: its scan folder (relative to the sequence).")
@click.option("--poses", help="Generic sequence: its pose file (relative to the sequence).")
@_friendly_errors
def dataset_summary(
    path: Path, layout: str, resample: float, scans: str | None, poses: str | None
) -> None:
    """Print runs, campaigns, stages, sensors, scans and track length of PATH."""
    from vinelpr.datasets import format_summary, load_dataset, resample_by_distance, summarize

    options = {k: v for k, v in (("scans", scans), ("poses", poses)) if v is not None}
    manifest, report = load_dataset(path, layout=layout, return_report=True, warn=False, **options)
    if resample > 0:
        manifest = resample_by_distance(manifest, distance=resample)
    click.echo(format_summary(summarize(manifest, report)))


@main.command()
@click.option(
    "--preset",
    type=_RegistryChoice(_preset_names),
    default="tiny",
    show_default=True,
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True)
@click.option("--campaigns", default=None, help="Comma-separated campaign indices, e.g. 01,05,08.")
@click.option("--sensors", default=None, help="Comma-separated sensors: livox,velodyne,ouster.")
@click.option("--workers", type=int, default=1, show_default=True)
@click.option("--preview", is_flag=True, help="Also write a PNG top view of the world.")
@click.option(
    "--scan-format",
    type=click.Choice(["npz", "csv"]),
    default=None,
    help="Scan files: compact .npz (the presets' default) or the export layouts' CSV text.",
)
@click.option(
    "--report",
    is_flag=True,
    help="Then print the realism figures (points per frame, Scan Context place aliasing) "
    "and write them to <out>/realism.json.",
)
@_friendly_errors
def simulate(
    preset: str,
    seed: int,
    out: Path,
    campaigns: str | None,
    sensors: str | None,
    workers: int,
    preview: bool,
    scan_format: str | None,
    report: bool,
) -> None:
    """Simulate a vineyard dataset in the TEMPO-VINE (or BLT) export layout."""
    from vinelpr.sim import simulate as run_simulation

    result = run_simulation(
        preset=preset,
        seed=seed,
        out=out,
        campaigns=_split_list(campaigns),
        sensors=_split_list(sensors),
        workers=workers,
        preview=preview,
        scan_format=scan_format,
    )
    click.echo(str(result))
    if report:
        from vinelpr.experiments.realism import write_realism

        click.echo(write_realism(result.root, echo=click.echo))


@main.command("import-bag")
@click.argument("bags", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None)
@click.option(
    "--lidar",
    "lidars",
    multiple=True,
    metavar="SENSOR=TOPIC",
    help="Map a point-cloud topic to a sensor (repeatable), e.g. --lidar livox=/livox/lidar.",
)
@click.option("--gps", "gps_topic", default=None, help="NavSatFix topic, e.g. /gps/fix.")
@click.option("--site", default="vineyard", show_default=True)
@click.option("--run", "run_name", default="run1_01_v", show_default=True)
@click.option("--max-scans", type=int, default=None, help="Stop after this many scans per topic.")
@click.option("--list", "list_only", is_flag=True, help="List the bag's topics and exit.")
@click.option(
    "--append",
    is_flag=True,
    help="Add to a run that already holds an import (time ranges must not overlap).",
)
@click.option(
    "--force",
    is_flag=True,
    help="Replace a run that already holds an import (and break a stale lock).",
)
@_friendly_errors
def import_bag(
    bags: tuple[Path, ...],
    out: Path | None,
    lidars: tuple[str, ...],
    gps_topic: str | None,
    site: str,
    run_name: str,
    max_scans: int | None,
    list_only: bool,
    append: bool,
    force: bool,
) -> None:
    """Import ROS 1 / ROS 2 bags into the TEMPO-VINE export layout."""
    from vinelpr.datasets.importers import import_bag as run_import
    from vinelpr.io.bags import format_topics, list_topics, parse_topic_mapping

    if list_only:
        click.echo(format_topics(list_topics(list(bags))))
        return
    if out is None:
        raise click.UsageError("--out is required unless --list is given")
    if not lidars:
        raise click.UsageError("give at least one --lidar SENSOR=TOPIC (see --list)")
    report = run_import(
        list(bags),
        out,
        lidar_topics=parse_topic_mapping(list(lidars)),
        gps_topic=gps_topic,
        site=site,
        run_name=run_name,
        max_scans=max_scans,
        append=append,
        force=force,
    )
    click.echo(str(report))


experiments_dir_option = click.option(
    "--experiments",
    "experiments_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Experiments folder (default: ./configs/experiments when it has a common.yaml, "
    "else the experiments installed with vinelpr).",
)


@main.command()
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs/demo"),
    show_default=True,
    help="Folder of the demo (dataset, models, evaluations, report).",
)
@click.option(
    "--seed", type=int, default=0, show_default=True, help="Simulation and training seed."
)
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Use this TEMPO-VINE-layout dataset (with livox and velodyne) instead of simulating.",
)
@click.option(
    "--scale",
    default="demo",
    show_default=True,
    help="Scale of the experiments folder's common.yaml (tiny: a smoke test in about a minute).",
)
@click.option("--threads", type=int, default=2, show_default=True)
@experiments_dir_option
@_friendly_errors
def demo(
    out: Path,
    seed: int,
    data: Path | None,
    scale: str,
    threads: int,
    experiments_dir: Path | None,
) -> None:
    """Simulate a vineyard, fuse, train MinkUNeXt-VINE(++) on three sensor set-ups, evaluate."""
    from vinelpr.experiments.demo import run_demo

    run_demo(
        out,
        data=data,
        seed=seed,
        scale=scale,
        threads=threads,
        experiments_dir=experiments_dir,
        echo=click.echo,
    )


@main.command()
@click.argument("experiment", required=False)
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="TEMPO-VINE-layout dataset (default: simulate the scale's preset into OUT/data).",
)
@click.option(
    "--blt-data",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="BLT-layout dataset for blt-rerank (default: simulate the BLT-like preset).",
)
@click.option(
    "--scale",
    default="demo",
    show_default=True,
    help="full (the paper's settings, a GPU), demo (a laptop CPU) or tiny (smoke test).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output folder (default: runs/reproduce-EXPERIMENT-SCALE).",
)
@click.option(
    "--models",
    "models_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Trained-model store, shareable between outputs (default: OUT/models).",
)
@experiments_dir_option
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--threads", type=int, default=2, show_default=True)
@click.option(
    "--device",
    default="cpu",
    show_default=True,
    help="Device for describing scans and training heads (cpu, cuda, cuda:N).",
)
@click.option(
    "--list", "list_only", is_flag=True, help="List the experiments of the folder and exit."
)
@_friendly_errors
def reproduce(
    experiment: str | None,
    data: Path | None,
    blt_data: Path | None,
    scale: str,
    out: Path | None,
    models_dir: Path | None,
    experiments_dir: Path | None,
    seed: int,
    threads: int,
    device: str,
    list_only: bool,
) -> None:
    """Reproduce a table or figure of the paper (EXPERIMENT: a name in the experiments
    folder, e.g. fusion-ablation, cross-sensor, rerank-ablation, blt-rerank, compute,
    cross-season, final, all; or a YAML path). Resumes where an earlier run stopped.

    The experiments folder is --experiments DIR, else ./configs/experiments when it
    holds a common.yaml, else the copy installed with vinelpr (--list shows which)."""
    if list_only:
        from vinelpr.experiments.spec import available_experiments, experiments_folder

        folder = experiments_folder(experiments_dir)
        click.echo(f"experiments in {folder}:")
        for name in available_experiments(folder):
            click.echo(f"  {name}")
        return
    if experiment is None:
        raise click.UsageError("give an EXPERIMENT (see --list)")
    from vinelpr.experiments.reproduce import reproduce as run_reproduce

    words = ["vinelpr reproduce", experiment, "--scale", scale]
    given = (("--data", data), ("--blt-data", blt_data), ("--out", out), ("--models", models_dir))
    for flag, value in given:
        if value is not None:
            words += [flag, str(value)]
    run_reproduce(
        experiment,
        data=data,
        blt_data=blt_data,
        scale=scale,
        out=out,
        models_dir=models_dir,
        experiments_dir=experiments_dir,
        seed=seed,
        threads=threads,
        device=device,
        command=" ".join(words),
        echo=click.echo,
    )


@main.command()
@click.argument("dataset_root", metavar="DATASET", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write the fused dataset here (default: add a 'fused' sensor inside DATASET).",
)
@config_option
@set_option
@click.option("--workers", type=int, default=1, show_default=True)
@click.option(
    "--force",
    is_flag=True,
    help="Re-fuse scans whose fused file is up to date (and break a stale lock).",
)
@click.option("--pictures", is_flag=True, help="Save a picture of one fused scan per stage.")
@_friendly_errors
def fuse(
    dataset_root: Path,
    out: Path | None,
    config_path: Path | None,
    overrides: tuple[str, ...],
    workers: int,
    force: bool,
    pictures: bool,
) -> None:
    """Fuse Livox and Velodyne scans into a 'fused' pseudo-sensor.

    Livox points below the split range (10 m), Velodyne points beyond, in the Livox frame.
    """
    from vinelpr.config import load_config
    from vinelpr.fusion.dataset import fuse_dataset

    config = load_config(config_path, overrides)
    fuse_dataset(
        dataset_root,
        out,
        config.fusion,
        workers=workers,
        force=force,
        pictures=pictures,
        echo=click.echo,
    )


@main.command()
@config_option
@set_option
@click.option("--resume", is_flag=True, help="Continue runs/<run.name>/ from its last.pt.")
@force_option
@_friendly_errors
def train(config_path: Path | None, overrides: tuple[str, ...], resume: bool, force: bool) -> None:
    """Train a place-recognition backbone into runs/<run.name>/.

    Several processes: torchrun --nproc_per_node N -m vinelpr train --config ...
    """
    from vinelpr.config import load_config
    from vinelpr.training import TrainingRunConfig, run_training

    config = load_config(config_path, overrides, schema=TrainingRunConfig)
    run_training(config, resume=resume, echo=click.echo, force=force)


data_option = click.option(
    "--data",
    "data_root",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Dataset folder (default: the run's data.root).",
)
sensor_option = click.option(
    "--sensor",
    default=None,
    help="Sensor to use (default: the run's selection.sensor); with the demo's output "
    "folder, also the model to use (runs/demo --sensor fused).",
)
device_option = click.option("--device", default="cpu", show_default=True)


@main.command()
@click.argument("run", metavar="RUN_OR_CHECKPOINT", type=click.Path(path_type=Path))
@data_option
@sensor_option
@click.option(
    "--protocol",
    type=click.Choice(["auto", "tempo_vine", "zones", "sequences", "loop_closure"]),
    default="auto",
    show_default=True,
    help="auto: what the run's training split held out (tempo_vine: run2 vs run1 + run3; "
    "zones: the BLT test zones; sequences: generic sequences against each other; "
    "loop_closure: each scan against the scans of its sequence at least --min-age s older).",
)
@click.option(
    "--database",
    multiple=True,
    metavar="SEQ",
    help="Protocol sequences: a database sequence (repeatable; default: the others).",
)
@click.option(
    "--queries",
    multiple=True,
    metavar="SEQ",
    help="Protocol sequences: a query sequence (repeatable; default: the last one).",
)
@click.option(
    "--min-age",
    type=float,
    default=30.0,
    show_default=True,
    help="Protocol loop_closure: seconds a database scan must be older than its query.",
)
@click.option(
    "--rerank",
    "rerank_head",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Re-rank the top 25 with this head (from `vinelpr rerank train`).",
)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None)
@device_option
@force_option
@_friendly_errors
def evaluate(
    run: Path,
    data_root: Path | None,
    sensor: str | None,
    protocol: str,
    database: tuple[str, ...],
    queries: tuple[str, ...],
    min_age: float,
    rerank_head: Path | None,
    out: Path | None,
    device: str,
    force: bool,
) -> None:
    """Evaluate a trained run: Recall@N and Recall@1%, per-query CSV, curves and maps."""
    from vinelpr.experiments.evaluate import evaluate_run

    if database or queries:
        protocol = "sequences" if protocol == "auto" else protocol
    evaluate_run(
        run,
        data_root=data_root,
        sensor=sensor,
        protocol=protocol,
        rerank_head=rerank_head,
        out_dir=out,
        device=device,
        echo=click.echo,
        force=force,
        database=database,
        queries=queries,
        min_age_s=min_age,
    )


def head_inputs_option(default: str, choices: str) -> Callable[[Callable], Callable]:
    """The ``--inputs`` option of a re-ranking command."""
    return click.option(
        "--inputs", default=default, show_default=True, help=f"Head inputs: {choices}."
    )


candidates_option = click.option(
    "--k", type=int, default=25, show_default=True, help="Candidates per query."
)


@main.group()
def rerank() -> None:
    """The learned re-ranking head."""


@rerank.command("train")
@click.argument("run", metavar="RUN_OR_CHECKPOINT", type=click.Path(path_type=Path))
@data_option
@sensor_option
@head_inputs_option(
    "q,d,sc",
    "q,d plus optionally q*d, q-d and sc, the pair's Scan Context distance (beyond the "
    "paper, whose head is q,d)",
)
@candidates_option
@click.option(
    "--steps",
    type=int,
    default=3000,
    show_default=True,
    help="Adam steps at most (early stop on the validation queries' loss).",
)
@click.option("--batch-size", type=int, default=1024, show_default=True)
@click.option("--lr", type=float, default=1e-3, show_default=True)
@click.option(
    "--mining",
    type=click.Choice(["held_out", "train"]),
    default="train",
    show_default=True,
    help="Training queries: the backbone's training scans, or only the scans of its "
    "validation zones (never trained on; few). Validation queries are always zone scans.",
)
@click.option(
    "--skip-band",
    "negative_radius",
    type=float,
    default=None,
    help="Skip candidates between 5 m and this many metres (default: every candidate "
    "beyond 5 m is a negative, as in the paper).",
)
@click.option(
    "--across-campaigns",
    is_flag=True,
    help="Let other campaigns' runs join each query's database (default: its own campaign).",
)
@click.option(
    "--no-blend",
    "no_blend",
    is_flag=True,
    help="Order candidates by the head alone, as the paper does (default: the head's logit "
    "blended with the retrieval distance, weight chosen on the validation queries).",
)
@click.option(
    "--blend-evidence",
    type=click.FloatRange(min=0.0),
    default=1.0,
    show_default=True,
    help="Leave retrieval's order only when, on the validation queries, the blend fixes "
    "more queries than it breaks by this many standard deviations (0: any gain).",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None)
@device_option
@force_option
@_friendly_errors
def rerank_train(
    run: Path,
    data_root: Path | None,
    sensor: str | None,
    inputs: str,
    k: int,
    steps: int,
    batch_size: int,
    lr: float,
    mining: str,
    negative_radius: float | None,
    across_campaigns: bool,
    no_blend: bool,
    blend_evidence: float,
    seed: int,
    out: Path | None,
    device: str,
    force: bool,
) -> None:
    """Train a re-ranking head on the run's training runs and save it beside the run.

    Each query searches the other runs of its campaign; training stops early on the
    scans of the backbone's validation zones, which also choose how the head's score
    blends with the retrieval distance."""
    from vinelpr.training.runs import train_run_rerank_head

    train_run_rerank_head(
        run,
        data_root=data_root,
        sensor=sensor,
        inputs=_split_list(inputs) or ["q", "d", "sc"],
        k=k,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        mining=mining,
        negative_radius=negative_radius,
        across_campaigns=across_campaigns,
        blend=not no_blend,
        blend_evidence=blend_evidence,
        seed=seed,
        out=out,
        device=device,
        echo=click.echo,
        force=force,
    )


@rerank.command("transductive")
@click.argument("run", metavar="RUN_OR_CHECKPOINT", type=click.Path(path_type=Path))
@data_option
@sensor_option
@head_inputs_option("q,d", "q,d plus optionally q*d and/or q-d (the paper's descriptor inputs)")
@candidates_option
@click.option("--steps", type=int, default=3000, show_default=True, help="Adam steps at most.")
@click.option("--seed", type=int, default=0, show_default=True)
@device_option
@force_option
@_friendly_errors
def rerank_transductive(
    run: Path,
    data_root: Path | None,
    sensor: str | None,
    inputs: str,
    k: int,
    steps: int,
    seed: int,
    device: str,
    force: bool,
) -> None:
    """Diagnostic: fit a head on half of the evaluated queries (their ground truth used)
    and score it on that half and on the other, disjoint half.

    One reading of the paper's "trained in inference time". `vinelpr evaluate` never
    does this; a gain on the fitted half that the held-out half does not share is
    fitting, not re-ranking."""
    from vinelpr.experiments.evaluate import transductive_run

    transductive_run(
        run,
        data_root=data_root,
        sensor=sensor,
        inputs=_split_list(inputs) or ["q", "d"],
        k=k,
        steps=steps,
        seed=seed,
        device=device,
        echo=click.echo,
        force=force,
    )


cache_dir_option = click.option(
    "--dir",
    "cache_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Cache folder (default: $VINELPR_CACHE_DIR, else ~/.cache/vinelpr).",
)


@main.group()
def cache() -> None:
    """Inspect or clear the cache of preprocessed clouds."""


@cache.command("info")
@cache_dir_option
@_friendly_errors
def cache_info(cache_dir: Path | None) -> None:
    """Show entries and size per preprocessing configuration."""
    from vinelpr.preprocess.cache import CloudCache, default_cache_dir

    click.echo(CloudCache.info(cache_dir or default_cache_dir()).format())


@cache.command("clear")
@cache_dir_option
@click.option("--yes", is_flag=True, help="Do not ask for confirmation.")
@force_option
@_friendly_errors
def cache_clear(cache_dir: Path | None, yes: bool, force: bool) -> None:
    """Delete every cached entry (the cache is always safe to delete)."""
    from vinelpr.preprocess.cache import CloudCache, default_cache_dir

    root = cache_dir or default_cache_dir()
    if not yes:
        click.confirm(f"delete the vinelpr cache entries under {root}?", abort=True)
    click.echo(f"removed {CloudCache.clear(root, force=force)} entries from {root}")


def _split_list(text: str | None) -> list[str] | None:
    """``"a, b"`` -> ``["a", "b"]``; None stays None."""
    if text is None:
        return None
    return [item.strip() for item in text.split(",") if item.strip()]


@main.group("map")
def map_group() -> None:
    """Build, extend or inspect a localisation map bundle (.vlmap)."""


@map_group.command("build")
@click.option(
    "--model",
    "model",
    required=True,
    type=click.Path(path_type=Path),
    help="Trained run folder (or a checkpoint in it).",
)
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Dataset root (default: the run's data.root).",
)
@click.option(
    "--runs",
    default=None,
    help="Runs mapped (default: run1,run3 of a TEMPO-VINE dataset, every run otherwise).",
)
@click.option("--campaigns", default=None, help="Only these campaigns, e.g. 05,08.")
@click.option("--stages", default=None, help="Only these phenological stages.")
@click.option(
    "--rerank",
    "rerank",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Re-ranking head (from `vinelpr rerank train`).",
)
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--device", default="cpu", show_default=True)
@force_option
@_friendly_errors
def map_build(
    model: Path,
    data: Path | None,
    runs: str | None,
    campaigns: str | None,
    stages: str | None,
    rerank: Path | None,
    out: Path,
    device: str,
    force: bool,
) -> None:
    """Describe the map scans with a trained model and write a bundle."""
    from vinelpr.localize import build_map

    build_map(
        model,
        data,
        runs="auto" if runs is None else _split_list(runs),
        campaigns=_split_list(campaigns),
        stages=_split_list(stages),
        rerank_head=rerank,
        out=out,
        device=device,
        echo=click.echo,
        force=force,
    )


@map_group.command("extend")
@click.argument("bundle", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--data", required=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--runs", required=True, help="Runs to add, e.g. run2.")
@click.option("--campaigns", default=None, help="Only these campaigns.")
@click.option("--stages", default=None, help="Only these phenological stages.")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write here (default: replace BUNDLE atomically).",
)
@click.option("--device", default="cpu", show_default=True)
@force_option
@_friendly_errors
def map_extend(
    bundle: Path,
    data: Path,
    runs: str,
    campaigns: str | None,
    stages: str | None,
    out: Path | None,
    device: str,
    force: bool,
) -> None:
    """Add new runs to a map with its own model (old scans are not re-encoded)."""
    from vinelpr.localize import extend_map

    extend_map(
        bundle,
        data,
        runs=_split_list(runs),
        campaigns=_split_list(campaigns),
        stages=_split_list(stages),
        out=out,
        device=device,
        echo=click.echo,
        force=force,
    )


@map_group.command("info")
@click.argument("bundle", type=click.Path(dir_okay=False, path_type=Path))
@_friendly_errors
def map_info(bundle: Path) -> None:
    """Check a bundle and print what it holds."""
    from vinelpr.localize import read_map_info

    click.echo(read_map_info(bundle).format())


@main.command()
@click.argument("bundle", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--source",
    required=True,
    type=click.Path(path_type=Path),
    help="Run folder, TEMPO-VINE dataset root or ROS bag.",
)
@click.option(
    "--topics",
    default=None,
    help="Bag topics, e.g. livox=/livox/lidar,velodyne=/velodyne_points,gps=/fix.",
)
@click.option("--runs", default=None, help="Runs of a dataset root, e.g. run2.")
@click.option("--campaigns", default=None, help="Campaigns of a dataset root.")
@click.option(
    "--threshold",
    type=float,
    default=0.5,
    show_default=True,
    help="Confidence below which a scan is an unknown place.",
)
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--device", default="cpu", show_default=True)
@click.option(
    "--threads",
    type=int,
    default=1,
    show_default=True,
    help="Torch threads for the per-scan forward; 1 stays steady when other processes "
    "load the CPU (benchmarks/bench_localize.py --load 2 measures it).",
)
@click.option(
    "--product-workers",
    type=click.IntRange(1, 2),
    default=2,
    show_default=True,
    help="Threads sharing the sparse convolutions' products (with --threads 1: both cores "
    "used, steady under load).",
)
@click.option(
    "--precision",
    type=click.Choice(["float32", "bfloat16", "int8"]),
    default="float32",
    show_default=True,
    help="Precision of the sparse convolutions' products; bfloat16 needs a CPU with "
    "AVX512-BF16 or AMX to be faster, and then gains little over float32's oneDNN products; "
    "int8 (x86-64, the layers of at least 2^15 weights per kernel offset) made the "
    "full-size model's forward 1.13-1.31x faster on an AVX2 CPU; descriptors moved by "
    "3.6e-3 (median, the demo's model with every layer in int8; "
    "benchmarks/bench_precision.py measures speed and recall).",
)
@_friendly_errors
def localize(
    bundle: Path,
    source: Path,
    topics: str | None,
    runs: str | None,
    campaigns: str | None,
    threshold: float,
    out: Path,
    device: str,
    threads: int,
    product_workers: int,
    precision: str,
) -> None:
    """Localise every scan of SOURCE against the map BUNDLE; write one CSV row per scan."""
    from vinelpr.io.bags import parse_topic_mapping
    from vinelpr.localize import localize_source
    from vinelpr.localize.localizer import set_inference_threads

    set_inference_threads(threads, product_workers)
    localize_source(
        bundle,
        source,
        out,
        threshold=threshold,
        topics=parse_topic_mapping(_split_list(topics) or []),
        runs=_split_list(runs),
        campaigns=_split_list(campaigns),
        device=device,
        precision=precision,
        echo=click.echo,
    )


if __name__ == "__main__":  # pragma: no cover
    main()
