"""Where an experiment's work happens: datasets, trained models, heads, evaluations.

A :class:`Workspace` owns three kinds of reusable products, each found again by a
hash of everything that determines it:

- trained backbones in ``models_dir/<method>-<sensor>-<stages>-<hash>/`` (a
  ``vinelpr train`` run folder; ``done.json`` marks it finished, an unfinished one
  resumes from its ``last.pt``);
- re-ranking heads beside their backbone (``rerank_<inputs>.pt``);
- evaluations in ``out/evaluations/<label>-<hash>/`` (``evaluation.json``,
  ``per_query.csv``, curves and trajectory maps).

So a second experiment that needs the same model reuses it, and an interrupted
reproduction picks up where it stopped.
"""

from __future__ import annotations

import csv
import hashlib
import json
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinelpr.config import FusionConfig, apply_overrides, config_to_dict, load_config
from vinelpr.datasets import Manifest, load_dataset
from vinelpr.errors import ConfigError
from vinelpr.experiments.evaluate import protocol_pairs
from vinelpr.experiments.handcrafted import evaluate_scancontext
from vinelpr.experiments.spec import CommonSpec, ScaleSpec, SimulateSpec
from vinelpr.fusion.dataset import fuse_dataset
from vinelpr.rerank import load_head
from vinelpr.retrieval import evaluate_protocol, save_evaluation
from vinelpr.retrieval.report import manifest_zone
from vinelpr.sim import simulate
from vinelpr.sim.config import SimConfig
from vinelpr.sim.presets import get_preset, with_selection
from vinelpr.training import TrainingRunConfig, run_training
from vinelpr.training.runs import (
    LoadedRun,
    describe_cached,
    head_stem,
    load_run,
    load_scans,
    scan_context_cached_for,
    train_run_rerank_head,
)
from vinelpr.utils import atomic_write_text, file_stamp

__all__ = ["EvalRecord", "Workspace", "slug"]

Echo = Callable[[str], None]

#: Configuration keys that do not change what a training run produces.
_NOT_HASHED = {
    ("run", "name"),
    ("run", "runs_dir"),
    ("run", "threads"),
    ("train", "progress"),
    ("train", "tensorboard"),
    ("train", "device"),
    ("train", "cache_dir"),
    ("train", "use_cache"),
    ("validation", "batch_size"),
}


def _marker(root: Path) -> Path:
    """The file beside a dataset folder that says its simulation is not finished."""
    return root.parent / f".{root.name}.simulating"


def slug(text: str) -> str:
    """A file-name-safe form of ``text``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text.replace("*", "x")).strip("_") or "x"


def _digest(data: Any, length: int = 10) -> str:
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:length]


@dataclass(frozen=True)
class EvalRecord:
    """One finished evaluation: its folder and mean recall (plain and re-ranked)."""

    label: str
    folder: Path
    recall_at_1: float
    recall_at_1pct: float
    num_queries: int
    curve: list[float]
    rerank_recall_at_1: float | None = None
    rerank_recall_at_1pct: float | None = None
    rerank_curve: list[float] | None = None
    pairs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def per_query_csv(self) -> Path:
        """The per-query table every number of this record is computed from."""
        return self.folder / "per_query.csv"

    @classmethod
    def from_folder(cls, label: str, folder: Path) -> EvalRecord:
        """Read ``evaluation.json`` of an evaluation folder."""
        data = json.loads((folder / "evaluation.json").read_text(encoding="utf-8"))
        base = data["mean"]["baseline"]
        rerank = data["mean"].get("reranked")

        def number(value: Any) -> float:
            return float("nan") if value is None else float(value)

        return cls(
            label=label,
            folder=folder,
            recall_at_1=number(base["recall_at_1"]),
            recall_at_1pct=number(base["recall_at_1pct"]),
            num_queries=int(base["num_queries"]),
            curve=[number(v) for v in base["recall"]],
            rerank_recall_at_1=None if rerank is None else number(rerank["recall_at_1"]),
            rerank_recall_at_1pct=None if rerank is None else number(rerank["recall_at_1pct"]),
            rerank_curve=None if rerank is None else [number(v) for v in rerank["recall"]],
            pairs=data["pairs"],
        )


@dataclass
class Workspace:
    """Datasets, models, heads and evaluations of a reproduction (see the module doc)."""

    common: CommonSpec
    scale_name: str
    out: Path
    models_dir: Path
    data_roots: dict[str, Path | None]
    seed: int = 0
    threads: int = 2
    progress: bool = True
    echo: Echo = print
    device: str = "cpu"
    timings: dict[str, float] = field(default_factory=dict)
    #: training seconds of every model used (reused ones: as recorded when trained)
    model_seconds: dict[str, float] = field(default_factory=dict)
    _manifests: dict[Any, Any] = field(default_factory=dict, repr=False)

    @property
    def scale(self) -> ScaleSpec:
        """The scale's sizes."""
        return self.common.scale(self.scale_name)

    # -- data ------------------------------------------------------------------------------
    def dataset_root(self, kind: str, need_fused: bool = False) -> Path:
        """The dataset of ``kind`` (``tempo_vine`` or ``blt``), simulated on first use when
        no folder was given or the given one is empty; fused when ``need_fused``."""
        given = self.data_roots.get(kind)
        root = Path(given if given is not None else self.out / "data" / kind.replace("_", "-"))
        root = root.resolve()
        self.data_roots[kind] = root
        if not root.exists() or not any(root.iterdir()) or _marker(root).exists():
            spec = self.scale.simulate if kind == "tempo_vine" else self.scale.simulate_blt
            self._simulate(root, spec)
        if need_fused and (kind, "fused") not in self._manifests:
            self._ensure_fused(root)
            self._manifests[(kind, "fused")] = True
        return root

    def _simulate(self, root: Path, spec: SimulateSpec) -> None:
        config = get_preset(spec.preset, seed=self.seed)
        if spec.campaigns is not None:
            config = with_selection(config, campaigns=spec.campaigns)
        if spec.set:
            data = apply_overrides(config.model_dump(mode="json"), spec.set)
            config = SimConfig.model_validate(data)
        root.mkdir(parents=True, exist_ok=True)
        marker = _marker(root)
        marker.write_text("incomplete simulation; it is resumed on the next run\n")
        self.echo(f"simulating the {spec.preset} preset into {root} ...")
        start = time.perf_counter()
        simulate(config, out=root, workers=self.threads, progress=self.progress)
        marker.unlink()
        self._time("simulate", start)

    def _ensure_fused(self, root: Path) -> None:
        sensors = set(load_dataset(root, warn=False).unique("sensor").tolist())
        if not {"livox", "velodyne"} <= sensors:
            raise ConfigError(
                f"{root}: the fused sensor needs livox and velodyne scans; it has {sorted(sensors)}"
            )
        start = time.perf_counter()
        report = fuse_dataset(
            root,
            None,
            FusionConfig(),
            workers=self.threads,
            progress=self.progress,
            pictures=True,
            echo=None,
        )
        if report.written:  # a run that only checked the fused files computed nothing
            self.echo(str(report))
            self._time("fuse", start)

    def _time(self, stage: str, start: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - start

    # -- training --------------------------------------------------------------------------
    def training_config(
        self, method: str, sensor: str, stages: Sequence[str] | None, dataset: str
    ) -> Any:
        """The resolved training configuration of (method, sensor, stages) on a dataset."""
        root = self.dataset_root(dataset, need_fused=sensor == "fused")
        stage_value = "null" if stages is None else json.dumps(list(stages))
        overrides = [
            *self.scale.train,
            *self.scale.methods.get(method, []),
            *self.common.datasets.get(dataset, []),  # type: ignore[call-overload]
            f"data.root={root}",
            f"selection.sensor={sensor}",
            f"selection.stages={stage_value}",
            f"run.seed={self.seed}",
            f"run.threads={self.threads}",
            f"train.progress={str(self.progress).lower()}",
        ]
        return load_config(self.common.method_config(method), overrides, schema=TrainingRunConfig)

    def model_key(self, config: Any) -> str:
        """The hash of everything in ``config`` that changes the trained model."""
        data = config_to_dict(config)
        for section, key in _NOT_HASHED:
            data.get(section, {}).pop(key, None)
        return _digest(data)

    def model(
        self, method: str, sensor: str, stages: Sequence[str] | None = None, dataset: str = ""
    ) -> Path:
        """A trained run folder for (method, sensor, stages): reused, resumed or trained."""
        dataset = dataset or "tempo_vine"
        config = self.training_config(method, sensor, stages, dataset)
        stage_tag = "all" if stages is None else "+".join(stages)
        name = slug(f"{method}-{sensor}-{stage_tag}-{self.model_key(config)}")
        run_dir = self.models_dir / name
        done = run_dir / "done.json"
        if done.is_file():
            try:
                seconds = float(json.loads(done.read_text(encoding="utf-8"))["seconds"])
            except (OSError, ValueError, KeyError, TypeError):
                seconds = float("nan")
            self.model_seconds[name] = seconds
            return run_dir
        config = config.model_copy(
            update={
                "run": config.run.model_copy(update={"name": name, "runs_dir": self.models_dir})
            }
        )
        resume = (run_dir / "last.pt").is_file()
        verb = "resuming" if resume else "training"
        self.echo(f"{verb} {method} on {sensor} ({stage_tag}) -> {run_dir}")
        start = time.perf_counter()
        run_training(config, resume=resume, echo=self._quiet_echo)
        elapsed = time.perf_counter() - start
        self._time("train", start)
        self.model_seconds[name] = elapsed
        atomic_write_text(
            done,
            json.dumps({"method": method, "sensor": sensor, "stages": stages, "seconds": elapsed})
            + "\n",
        )
        return run_dir

    def _quiet_echo(self, text: str) -> None:
        if text.startswith(("run folder", "training ")):
            self.echo("  " + text)

    def head(self, run_dir: Path, inputs: Sequence[str]) -> Path:
        """The re-ranking head with ``inputs`` of a trained run: reused or trained."""
        settings = self.scale.rerank
        target = run_dir / f"{head_stem(inputs)}-{_digest(settings.model_dump())}.pt"
        if target.is_file() and target.with_suffix(".json").is_file():
            return target
        start = time.perf_counter()
        train_run_rerank_head(
            run_dir,
            inputs=inputs,
            k=settings.k,
            steps=settings.steps,
            batch_size=settings.batch_size,
            lr=settings.lr,
            mining=settings.mining,
            negative_radius=settings.negative_radius,
            across_campaigns=settings.across_campaigns,
            blend_evidence=settings.blend_evidence,
            seed=self.seed,
            out=target,
            device=self.device,
            echo=lambda _text: None,
        )
        self._time("rerank", start)
        return target

    # -- evaluation ------------------------------------------------------------------------
    def evaluate(
        self,
        run_dir: Path,
        *,
        label: str,
        sensor: str,
        stages: Sequence[str] | None = None,
        dataset: str = "tempo_vine",
        protocol: str = "tempo_vine",
        map_transfer: tuple[str, str] | None = None,
        head: Path | None = None,
    ) -> EvalRecord:
        """Evaluate a trained run on ``sensor`` scans of ``stages`` (cached).

        ``map_transfer`` = (database stage, query stage) for the "old map" case;
        otherwise the protocol's pairs restricted to ``stages``.
        """
        self.dataset_root(dataset, need_fused=sensor == "fused")
        checkpoint = run_dir / "best.pt" if (run_dir / "best.pt").is_file() else run_dir / "last.pt"
        key = {
            "model": run_dir.name,
            "checkpoint": file_stamp(checkpoint),
            "sensor": sensor,
            "stages": stages,
            "protocol": protocol,
            "map_transfer": map_transfer,
            "head": None if head is None else file_stamp(head),
        }
        folder = self.out / "evaluations" / f"{slug(label)}-{_digest(key)}"
        if (folder / "evaluation.json").is_file():
            return EvalRecord.from_folder(label, folder)
        start = time.perf_counter()
        loaded = load_run(run_dir, self.device)
        manifest = self._scans(loaded, sensor)
        descriptors = describe_cached(loaded, manifest, progress=self.progress)
        pairs = protocol_pairs(loaded.config, manifest, protocol, stages, map_transfer)
        rerank = load_head(head, self.device) if head is not None else None
        geometry = None
        if rerank is not None and rerank.uses_geometry:
            geometry = scan_context_cached_for(loaded, manifest)
        result = evaluate_protocol(manifest, descriptors, pairs, geometry, rerank_head=rerank)
        save_evaluation(
            result, folder, zone=manifest_zone(manifest), sensor=sensor,
            subject=f"run {run_dir.name} on {sensor} scans",
        )  # fmt: skip
        atomic_write_text(folder / "key.json", json.dumps(key, indent=2) + "\n")
        self._time("evaluate", start)
        return EvalRecord.from_folder(label, folder)

    def _scans(self, loaded: LoadedRun, sensor: str) -> Manifest:
        key = (str(loaded.config.data.root), sensor, loaded.config.data.resample_distance)
        if key not in self._manifests:
            self._manifests[key] = load_scans(loaded.config, None, sensor)
        return self._manifests[key]

    def evaluate_scancontext(
        self,
        *,
        label: str,
        sensor: str,
        stages: Sequence[str] | None = None,
        dataset: str = "tempo_vine",
        protocol: str = "tempo_vine",
    ) -> EvalRecord:
        """Evaluate the handcrafted Scan Context baseline (cached like the others)."""
        config = self.training_config("minkunext_vine", sensor, stages, dataset)
        key = {"method": "scancontext", "root": str(config.data.root), "sensor": sensor,
               "stages": stages, "protocol": protocol}  # fmt: skip
        folder = self.out / "evaluations" / f"{slug(label)}-{_digest(key)}"
        if (folder / "evaluation.json").is_file():
            return EvalRecord.from_folder(label, folder)
        start = time.perf_counter()
        result = evaluate_scancontext(config, sensor, stages, protocol)
        save_evaluation(result, folder, sensor=sensor, subject=f"Scan Context, {sensor}")
        atomic_write_text(folder / "key.json", json.dumps(key, indent=2) + "\n")
        self._time("evaluate", start)
        return EvalRecord.from_folder(label, folder)


def recall_from_per_query(csv_path: Path, n: int = 1, reranked: bool = False) -> float:
    """Mean over pairs of Recall@N recomputed from a ``per_query.csv`` (a check that the
    reported numbers come from the saved per-query results)."""
    column = "rr_first_match_rank" if reranked else "first_match_rank"
    hits: dict[str, list[bool]] = {}
    with open(csv_path, newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            if row["evaluated"] != "1":
                continue
            rank = row[column]
            hits.setdefault(row["pair"], []).append(bool(rank) and int(rank) <= n)
    if not hits:
        return float("nan")
    return float(np.mean([100.0 * np.mean(v) for v in hits.values()]))
