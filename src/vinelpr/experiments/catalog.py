"""The paper's experiments as code: one function per experiment kind.

Each function takes a :class:`~vinelpr.experiments.workspace.Workspace` (which trains,
reuses and evaluates models) and the experiment's specification, and returns an
:class:`ExperimentResult`: tables of measured cells with the paper's quoted figures
beside them, curves, pictures and the claims of the paper checked against our numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vinelpr.experiments.compute import backbone_costs, head_costs, sample_scans
from vinelpr.experiments.paper import paper_value
from vinelpr.experiments.spec import ExperimentSpec
from vinelpr.experiments.tables import Cell, Figure, ResultTable, ValueTable
from vinelpr.experiments.workspace import EvalRecord, Workspace
from vinelpr.viz.recall import NO_RERANK, RecallCurve

__all__ = ["EXPERIMENTS", "CurveSet", "ExperimentResult", "inputs_label", "run_experiment"]

VINE = "minkunext_vine"
SCANCONTEXT_LABEL = "Scan Context (handcrafted)"
VINE_PP_LABEL = "MinkUNeXt-VINE++ (fusion + re-ranking)"


@dataclass
class CurveSet:
    """The Recall@N curves of one figure: its title, the report's caption, the curves."""

    title: str
    caption: str
    curves: list[RecallCurve] = field(default_factory=list)


@dataclass
class ExperimentResult:
    """What one experiment measured (``curves``: figure key -> its curves)."""

    spec: ExperimentSpec
    tables: list[ResultTable | ValueTable] = field(default_factory=list)
    curves: dict[str, CurveSet] = field(default_factory=dict)
    heatmaps: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    sources: list[tuple[Path, str]] = field(default_factory=list)
    claims: list[str] = field(default_factory=list)


def inputs_label(inputs: Sequence[str]) -> str:
    """``["q", "d", "q*d"]`` -> ``"q, d, q*d"``."""
    return ", ".join(inputs)


def _cell(record: EvalRecord, experiment: str, row: str, column: str, rerank: bool) -> Cell:
    paper_1pct, paper_1 = paper_value(experiment, row, column)
    if rerank:
        r1, r1pct = record.rerank_recall_at_1, record.rerank_recall_at_1pct
    else:
        r1, r1pct = record.recall_at_1, record.recall_at_1pct
    return Cell(
        recall_at_1=float("nan") if r1 is None else r1,
        recall_at_1pct=float("nan") if r1pct is None else r1pct,
        num_queries=record.num_queries,
        source=record.per_query_csv,
        reranked=rerank,
        paper_recall_at_1=paper_1,
        paper_recall_at_1pct=paper_1pct,
    )


def _stage_tag(stages: Sequence[str] | None) -> str:
    return "all stages" if stages is None else ", ".join(stages)


def _label(ws: Workspace, method: str) -> str:
    return ws.common.method(method).label


def _compare(better: str, worse: str, a: float, b: float) -> str:
    verdict = "yes" if a > b else "no"
    return f"{better} {a:.2f} vs {worse} {b:.2f}: {verdict}"


def _fusion_claim(table: ResultTable, label: str, sensors: Sequence[str]) -> str | None:
    """Whether ``label``'s fused cell beats its best single-sensor cell (R@1), or None
    when the table lacks either."""
    fused = table.cells.get((label, "fused"))
    singles = [
        table.cells[(label, s)] for s in sensors if s != "fused" and (label, s) in table.cells
    ]
    if fused is None or not singles:
        return None
    best = max(c.recall_at_1 for c in singles)
    return f"fusion beats the best single sensor ({label}, R@1): " + _compare(
        "fused", "best single", fused.recall_at_1, best
    )


def _protocol_text(spec: ExperimentSpec) -> str:
    """How the test campaigns (or sessions) are queried and combined into one curve."""
    if spec.protocol == "zones":
        return "each session's test-zone scans vs the other sessions', mean over sessions"
    return "run2 queries vs run1 + run3, mean over campaigns"


def _curve_set(spec: ExperimentSpec, subject: str, shows: str) -> CurveSet:
    """Title ``<experiment>: <subject>`` over the protocol line; caption from ``shows``."""
    protocol = _protocol_text(spec)
    return CurveSet(
        title=f"{spec.title}: {subject}\n{protocol}",
        caption=f"Recall@N (N = 1..25), {shows}; {protocol}",
    )


def _rerank_curves(
    records: dict[str, EvalRecord], sensor: str, method: str = ""
) -> list[RecallCurve]:
    """Recall@N curves of a re-ranking row: no re-ranking and every head that re-ranked."""
    curves = [RecallCurve(records["none"].curve, sensor=sensor, method=method)]
    for name, record in records.items():
        if name != NO_RERANK and record.rerank_curve is not None:
            curves.append(RecallCurve(record.rerank_curve, sensor, rerank=name, method=method))
    return curves


# -- fusion ablation ---------------------------------------------------------------------


def fusion_ablation(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Every method on each sensor configuration (METHOD.md section 7, flowering)."""
    result = ExperimentResult(spec)
    table = ResultTable("fusion_ablation", spec.title, "method", list(spec.sensors))
    stages = _stage_tag(spec.stages)
    curves = _curve_set(
        spec, f"Recall@N of {_label(ws, VINE)} per sensor ({stages})",
        f"{_label(ws, VINE)} on each sensor configuration (colour), no re-ranking, {stages}",
    )  # fmt: skip
    for method in spec.methods:
        label = _label(ws, method)
        for sensor in spec.sensors:
            run = ws.model(method, sensor, spec.stages)
            record = ws.evaluate(
                run, label=f"{method}-{sensor}-{_stage_tag(spec.stages)}", sensor=sensor,
                stages=spec.stages,
            )  # fmt: skip
            table.add(label, sensor, _cell(record, "fusion_ablation", label, sensor, False))
            if method == VINE:
                curves.curves.append(RecallCurve(record.curve, sensor, method=label))
                if sensor == "fused":
                    result.sources.append((record.folder, f"{label}, fused"))
        claim = _fusion_claim(table, label, spec.sensors)
        if claim is not None:
            result.claims.append(claim)
    table.notes.append(f"trained and tested on {_stage_tag(spec.stages)}")
    result.tables.append(table)
    result.curves["fusion_ablation_recall"] = curves
    stage = spec.stages[0] if spec.stages else "flowering"
    picture = ws.dataset_root(spec.dataset, need_fused=True) / f"fusion_{stage}.png"
    if picture.is_file():
        result.figures.append(
            Figure(picture, f"One fused scan ({stage}): Livox < 10 m, Velodyne beyond")
        )
    return result


# -- cross-sensor ------------------------------------------------------------------------


def cross_sensor(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Train on one sensor configuration, test on another."""
    result = ExperimentResult(spec)
    tests = list(dict.fromkeys(test for _, test in spec.cross_sensor))
    table = ResultTable("cross_sensor", spec.title, "trained on", tests)
    for method in spec.methods:
        for train, test in spec.cross_sensor:
            run = ws.model(method, train, spec.stages)
            record = ws.evaluate(
                run, label=f"{method}-{train}-on-{test}-{_stage_tag(spec.stages)}", sensor=test,
                stages=spec.stages,
            )  # fmt: skip
            row = train if len(spec.methods) == 1 else f"{_label(ws, method)} {train}"
            table.add(row, test, _cell(record, "cross_sensor", train, test, False))
    for train, test in spec.cross_sensor:
        same = table.cells.get((test, test))
        other = table.cells.get((train, test))
        if train != test and same is not None and other is not None:
            result.claims.append(
                f"testing on {test}, a model trained on {test} beats one trained on {train} "
                f"(R@1): " + _compare(test, train, same.recall_at_1, other.recall_at_1)
            )
    table.notes.append(f"columns: tested on; {_stage_tag(spec.stages)}")
    result.tables.append(table)
    return result


# -- re-ranking ablation -----------------------------------------------------------------


def _rerank_rows(
    ws: Workspace,
    spec: ExperimentSpec,
    table: ResultTable,
    experiment: str,
    row: str,
    run: Path,
    sensor: str,
    stages: Sequence[str] | None,
    *,
    dataset: str = "tempo_vine",
    protocol: str = "tempo_vine",
) -> dict[str, EvalRecord]:
    """Fill one row: no re-ranking plus each head input combination."""
    records: dict[str, EvalRecord] = {}
    base_label = f"{run.name}-{sensor}-{_stage_tag(stages)}"
    plain = ws.evaluate(
        run, label=base_label, sensor=sensor, stages=stages, dataset=dataset, protocol=protocol
    )
    table.add(row, "none", _cell(plain, experiment, row, "none", False))
    records["none"] = plain
    for inputs in spec.rerank_inputs:
        head = ws.head(run, inputs)
        name = inputs_label(inputs)
        record = ws.evaluate(
            run, label=f"{base_label}-rerank-{name}", sensor=sensor, stages=stages,
            dataset=dataset, protocol=protocol, head=head,
        )  # fmt: skip
        table.add(row, name, _cell(record, experiment, row, name, True))
        records[name] = record
    return records


def _rerank_claims(result: ExperimentResult, table: ResultTable) -> None:
    for column in table.columns:
        if column == "none":
            continue
        pairs = [
            (table.cells[(r, "none")].recall_at_1, table.cells[(r, column)].recall_at_1)
            for r in table.rows
            if (r, column) in table.cells and (r, "none") in table.cells
        ]
        if not pairs:
            continue
        raised = sum(after > before for before, after in pairs)
        gain = float(np.mean([after - before for before, after in pairs]))
        result.claims.append(
            f"re-ranking ({column}) raises R@1 in {raised} of {len(pairs)} rows "
            f"(mean change {gain:+.2f} points)"
        )


def rerank_ablation(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Per stage and sensor, retrieval without and with each re-ranking head."""
    result = ExperimentResult(spec)
    columns = ["none", *(inputs_label(i) for i in spec.rerank_inputs)]
    table = ResultTable("rerank_ablation", spec.title, "stage / sensor", columns)
    for stage in spec.stages or []:
        for sensor in spec.sensors:
            run = ws.model(VINE, sensor, [stage])
            row = f"{stage} / {sensor}"
            records = _rerank_rows(ws, spec, table, "rerank_ablation", row, run, sensor, [stage])
            if sensor == "fused":
                curves = _curve_set(
                    spec, f"{stage}, fused",
                    f"{_label(ws, VINE)} on the fused cloud, {stage}, without re-ranking "
                    "(solid) and with each head input set (dashes)",
                )  # fmt: skip
                curves.curves = _rerank_curves(records, sensor, _label(ws, VINE))
                result.curves[f"rerank_{stage}_fused"] = curves
    table.notes.append(
        "each row: MinkUNeXt-VINE trained on that stage and sensor; heads mined on its "
        "training scans (on every stage's training runs where the stage has one run)"
    )
    result.tables.append(table)
    _rerank_claims(result, table)
    return result


# -- BLT ---------------------------------------------------------------------------------


def blt_rerank(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """The BLT-like dataset (zones protocol) without and with re-ranking."""
    result = ExperimentResult(spec)
    columns = ["none", *(inputs_label(i) for i in spec.rerank_inputs)]
    table = ResultTable("blt_rerank", spec.title, "method", columns)
    curves = _curve_set(
        spec, "Recall@N without and with re-ranking",
        f"{', '.join(_label(ws, m) for m in spec.methods)} on {', '.join(spec.sensors)}, "
        "without re-ranking (solid) and with each head input set (dashes)",
    )  # fmt: skip
    for method in spec.methods:
        for sensor in spec.sensors:
            run = ws.model(method, sensor, spec.stages, dataset=spec.dataset)
            row = _label(ws, method)
            records = _rerank_rows(
                ws, spec, table, "blt_rerank", row, run, sensor, spec.stages,
                dataset=spec.dataset, protocol=spec.protocol,
            )  # fmt: skip
            result.sources.append((records["none"].folder, f"{row}, {sensor}, BLT zones"))
            curves.curves += _rerank_curves(records, sensor, row)
    if curves.curves:
        result.curves["blt_recall"] = curves
    table.notes.append(f"sensor {', '.join(spec.sensors)}; test zones of the BLT protocol")
    result.tables.append(table)
    _rerank_claims(result, table)
    return result


# -- cross-season ------------------------------------------------------------------------


def cross_season(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Train on stage A, test on stage B: model transfer and map transfer heatmaps."""
    result = ExperimentResult(spec)
    stages = list(spec.stages or [])
    sensor = spec.sensors[0]
    titles = {
        "model_transfer": "model transfer: trained on A (rows), evaluated within B (columns)",
        "map_transfer": "map transfer: database from A (rows), queries from B (columns)",
    }
    for variant in spec.variants:
        key = f"cross_season_{variant}"
        table = ResultTable(key, f"{spec.title}: {titles[variant]}", "A", list(stages))
        for a in stages:
            run = ws.model(VINE, sensor, [a])
            for b in stages:
                if variant == "model_transfer":
                    record = ws.evaluate(run, label=f"{run.name}-in-{b}", sensor=sensor, stages=[b])
                else:
                    record = ws.evaluate(
                        run, label=f"{run.name}-map-{a}-queries-{b}", sensor=sensor,
                        map_transfer=(a, b),
                    )  # fmt: skip
                table.add(a, b, _cell(record, key, a, b, False))
        table.notes.append(f"MinkUNeXt-VINE on {sensor}, trained on stage A only")
        result.tables.append(table)
        result.heatmaps.append(key)
        diagonal = [table.cells[(s, s)].recall_at_1 for s in stages if (s, s) in table.cells]
        off = [table.cells[(a, b)].recall_at_1 for a in stages for b in stages if a != b]
        if diagonal and off:
            result.claims.append(
                f"{variant.replace('_', ' ')}: same-stage mean R@1 {np.mean(diagonal):.2f}, "
                f"cross-stage mean {np.mean(off):.2f}"
            )
    return result


# -- final comparison --------------------------------------------------------------------


def final(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Every method on every sensor over all stages, MinkUNeXt-VINE++ and Scan Context."""
    result = ExperimentResult(spec)
    table = ResultTable("final", spec.title, "method", list(spec.sensors))
    rerank = ResultTable(
        "final_rerank", "MinkUNeXt-VINE without and with re-ranking (all stages)", "sensor",
        ["none", *(inputs_label(i) for i in spec.rerank_inputs)],
    )  # fmt: skip
    heads = inputs_label(spec.rerank_inputs[0]) if spec.rerank_inputs else ""
    curves = _curve_set(
        spec, f"Recall@N ({_stage_tag(spec.stages)})",
        f"{_label(ws, VINE)} per sensor (colour), without re-ranking (solid)"
        + (f" and with the ({heads}) head (dashed)" if heads else "")
        + f", {_stage_tag(spec.stages)}",
    )  # fmt: skip
    further: list[tuple[str, str, Cell]] = []
    for method in spec.methods:
        label = _label(ws, method)
        sensors = spec.sensors if method == VINE else [s for s in spec.sensors if s != "fused"]
        for sensor in sensors:
            run = ws.model(method, sensor, spec.stages)
            if method == VINE and spec.rerank_inputs:
                records = _rerank_rows(ws, spec, rerank, "final", sensor, run, sensor, spec.stages)
                record = records["none"]
                best = records[inputs_label(spec.rerank_inputs[0])]
                curves.curves.append(RecallCurve(record.curve, sensor, method=label))
                if best.rerank_curve is not None:
                    curves.curves.append(
                        RecallCurve(best.rerank_curve, sensor, rerank=heads, method=label)
                    )
                if sensor == "fused":
                    table.add(
                        VINE_PP_LABEL, sensor, _cell(best, "final", VINE_PP_LABEL, sensor, True)
                    )
                result.sources.append((best.folder, f"{label} {sensor} with re-ranking"))
                for inputs in spec.rerank_inputs[1:]:  # further heads: a row each, per sensor
                    name = inputs_label(inputs)
                    row = f"{label} + ({name}) head"
                    further.append((row, sensor, _cell(records[name], "final", row, sensor, True)))
            else:
                record = ws.evaluate(run, label=f"{run.name}-{sensor}", sensor=sensor)
            table.add(label, sensor, _cell(record, "final", label, sensor, False))
    for row, sensor, cell in further:
        table.add(row, sensor, cell)
    for handcrafted in spec.handcrafted:
        if handcrafted == "scancontext":
            for sensor in spec.sensors:
                record = ws.evaluate_scancontext(label=f"scancontext-{sensor}", sensor=sensor)
                table.add(
                    SCANCONTEXT_LABEL,
                    sensor,
                    _cell(record, "final", SCANCONTEXT_LABEL, sensor, False),
                )
    table.notes.append("trained on run1 (+ run3) of every campaign, tested run2 vs run1 + run3")
    result.tables.append(table)
    if rerank.cells:
        result.tables.append(rerank)
        _rerank_claims(result, rerank)
    claim = _fusion_claim(table, _label(ws, VINE), spec.sensors)
    if claim is not None:
        result.claims.append(claim)
    result.curves["final_recall"] = curves
    return result


# -- compute -------------------------------------------------------------------------------


def compute(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Parameters, MACs and CPU latency of the backbones and re-ranking heads."""

    result = ExperimentResult(spec)
    sensor = spec.sensors[0]
    scans = sample_scans(ws.dataset_root(spec.dataset, need_fused=sensor == "fused"), sensor,
                         ws.scale.latency_scans)  # fmt: skip
    result.tables.append(backbone_costs(ws, spec, scans, sensor))
    result.tables.append(head_costs(spec.rerank_inputs, ws.threads))
    return result


#: Every experiment kind by name: the one list of kinds, against which an experiment
#: file's ``kind`` is validated (:func:`vinelpr.experiments.spec.experiment_kinds`, which
#: adds ``suite``).
EXPERIMENTS: dict[str, Callable[[Workspace, ExperimentSpec], ExperimentResult]] = {
    "fusion_ablation": fusion_ablation,
    "cross_sensor": cross_sensor,
    "rerank_ablation": rerank_ablation,
    "blt_rerank": blt_rerank,
    "cross_season": cross_season,
    "final": final,
    "compute": compute,
}


def run_experiment(ws: Workspace, spec: ExperimentSpec) -> ExperimentResult:
    """Run one (non-suite) experiment."""
    return EXPERIMENTS[spec.kind](ws, spec)
