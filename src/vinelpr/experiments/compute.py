"""The compute-cost experiment: parameters, MACs and CPU latency per scan.

Backbones are measured at two sizes, the scale's (what the other experiments trained)
and the paper's full configuration; latencies are the median over scans of the best
of three batch-1 forwards in eval mode, on the workspace's threads.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vinelpr.config import load_config
from vinelpr.datasets import load_dataset
from vinelpr.experiments.paper import PAPER_HEADS
from vinelpr.experiments.tables import ValueTable
from vinelpr.io import read_cloud
from vinelpr.models import ScanContext, collate_inputs, count_macs
from vinelpr.preprocess.backbone import preprocess_cloud
from vinelpr.rerank import RerankHead
from vinelpr.training import TrainingRunConfig
from vinelpr.training.runner import build_training_model, training_input_config
from vinelpr.utils import best_of_ms, set_num_threads

__all__ = [
    "backbone_costs",
    "head_costs",
    "measure_backbone",
    "measure_scancontext",
    "sample_scans",
]


def sample_scans(root: Path, sensor: str, count: int) -> list[np.ndarray]:
    """``count`` scans of ``sensor`` spread evenly over a dataset."""
    rows = load_dataset(root, warn=False).where(sensor=sensor)
    pick = np.linspace(0, len(rows) - 1, min(count, len(rows))).astype(int)
    return [read_cloud(str(rows.path[i])) for i in pick]


def measure_backbone(
    model: Any, input_config: Any, scans: Sequence[np.ndarray], repeats: int = 3
) -> dict[str, float]:
    """Per-scan cost of a backbone in eval mode: the median over ``scans`` of the best of
    ``repeats`` preprocessing and batch-1 forward calls (ms), the mean GMACs and the
    mean input size (voxels or points)."""
    model.eval()
    prep, forward, macs, sizes = [], [], [], []
    for cloud in scans:
        prep.append(best_of_ms(lambda c=cloud: preprocess_cloud(c, input_config), repeats))
        item = preprocess_cloud(cloud, input_config)
        sizes.append(len(item.coords) if item.coords is not None else len(item.points))

        def run(item: Any = item) -> Any:
            with torch.no_grad():
                return model(collate_inputs([item]))["global"]

        forward.append(best_of_ms(run, repeats))
        macs.append(count_macs(model, collate_inputs([item])).total)
    return {
        "input_size": statistics.mean(sizes),
        "preprocess_ms": statistics.median(prep),
        "forward_ms": statistics.median(forward),
        "gmacs": statistics.mean(macs) / 1e9,
    }


def measure_scancontext(
    scans: Sequence[np.ndarray], repeats: int = 3
) -> tuple[dict[str, float], np.ndarray]:
    """Per-scan cost of Scan Context (preprocessing, which downsamples, then the polar
    binning) as :func:`measure_backbone` measures it, and the scans' descriptors."""
    scan_context = ScanContext()
    # the preprocessing has downsampled already: time the binning alone
    binning = ScanContext(scan_context.config.model_copy(update={"downsample": 0.0}))
    input_config = scan_context.input_config()
    prep, describe, sizes, descriptors = [], [], [], []
    for cloud in scans:
        prep.append(best_of_ms(lambda c=cloud: preprocess_cloud(c, input_config), repeats))
        points = preprocess_cloud(cloud, input_config).points
        sizes.append(len(points))
        describe.append(best_of_ms(lambda p=points: binning.describe(p), repeats))
        descriptors.append(binning.describe(points))
    costs = {
        "input_size": statistics.mean(sizes),
        "preprocess_ms": statistics.median(prep),
        "forward_ms": statistics.median(describe),
    }
    return costs, np.stack(descriptors)


def backbone_costs(ws: Any, spec: Any, scans: Sequence[np.ndarray], sensor: str) -> ValueTable:
    """One row per (method, size): parameters, descriptor size, GMACs and ms per scan."""
    set_num_threads(ws.threads)
    table = ValueTable(
        "compute_backbones",
        f"Backbone cost per {sensor} scan (batch 1, {ws.threads} CPU threads)",
        ["method", "size", "parameters", "descriptor", "GMACs", "preprocess ms", "forward ms"],
    )
    for method in spec.methods:
        sizes = {"full": load_config(ws.common.method_config(method), schema=TrainingRunConfig)}
        if ws.scale_name != "full":
            sizes[ws.scale_name] = ws.training_config(method, sensor, None, spec.dataset)
        for size, config in sizes.items():
            model = build_training_model(config)
            input_config = training_input_config(model, config.preprocess)
            measured = measure_backbone(model, input_config, scans)
            table.rows.append(
                {
                    "method": ws.common.method(method).label,
                    "size": size,
                    "parameters": int(model.num_parameters()),
                    "descriptor": int(model.config.descriptor_dim),
                    "GMACs": round(measured["gmacs"], 3),
                    "preprocess ms": round(measured["preprocess_ms"], 2),
                    "forward ms": round(measured["forward_ms"], 2),
                }
            )
    if "scancontext" in spec.handcrafted:
        measured, _ = measure_scancontext(scans)
        rings, sectors = ScanContext().shape
        table.rows.append(
            {"method": "Scan Context", "size": "full", "parameters": 0,
             "descriptor": rings * sectors, "GMACs": None,
             "preprocess ms": round(measured["preprocess_ms"], 2),
             "forward ms": round(measured["forward_ms"], 2)}
        )  # fmt: skip
    table.notes.append(
        f"median over {len(scans)} scans of the best of 3 runs; untrained weights (the cost "
        "does not depend on them); 'full' is the paper's configuration"
    )
    return table


def head_costs(
    inputs_list: Sequence[Sequence[str]], threads: int, descriptor_dim: int = 192, k: int = 25
) -> ValueTable:
    """Parameters, MACs and the time to score ``k`` candidates, per head input set; the
    paper's parameter and FLOP counts quoted beside them."""
    set_num_threads(threads)
    table = ValueTable(
        "compute_heads",
        f"Re-ranking head cost ({descriptor_dim}-d descriptors, {k} candidates per query)",
        ["inputs", "parameters", "MACs", "ms per query", "paper parameters", "paper FLOPs",
         "paper MACs"],
        paper_columns=["paper parameters", "paper FLOPs", "paper MACs"],
    )  # fmt: skip
    rng = np.random.default_rng(0)
    query = rng.standard_normal((1, descriptor_dim)).astype(np.float32)
    candidates = rng.standard_normal((1, k, descriptor_dim)).astype(np.float32)
    for inputs in inputs_list:
        torch.manual_seed(0)
        head = RerankHead(descriptor_dim=descriptor_dim, inputs=tuple(inputs)).eval()
        linears = [m for m in head.modules() if isinstance(m, torch.nn.Linear)]
        macs = sum(m.in_features * m.out_features for m in linears)
        params = sum(p.numel() for p in head.parameters())
        ms = best_of_ms(lambda h=head: h.score_candidates(query, candidates), repeats=20)
        name = ", ".join(inputs)
        paper = PAPER_HEADS.get(name, (None, None, None))
        table.rows.append(
            {"inputs": name, "parameters": int(params), "MACs": int(macs),
             "ms per query": round(ms, 3), "paper parameters": paper[0],
             "paper FLOPs": paper[1], "paper MACs": paper[2]}
        )  # fmt: skip
    table.notes.append(
        "MACs = multiply-accumulates of the linear layers; the paper's FLOPs column counts "
        "the same quantity and its MACs column halves it"
    )
    return table
