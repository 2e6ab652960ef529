"""Validation Recall@1 / Recall@1% on the held-out scans.

Every held-out scan is a query against the held-out scans of the *other* sequences
(another run, campaign or site), so a query is never matched with its own neighbours
in time. Recall is pooled over all queries: each sequence's queries are searched
against the rest with :func:`vinelpr.retrieval.recall_at_n`, and hits are summed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from vinelpr.datasets import Manifest
from vinelpr.datasets.manifest import SEQUENCE_COLUMNS
from vinelpr.finite import require_finite_rows
from vinelpr.models import batch_to, collate_inputs
from vinelpr.preprocess.backbone import ModelInput
from vinelpr.retrieval import recall_at_n

__all__ = ["ValidationResult", "describe_inputs", "validation_recall"]


@dataclass(frozen=True)
class ValidationResult:
    """Pooled recall (percent) over the evaluated queries of all sequences."""

    recall_at_1: float
    recall_at_1pct: float
    num_queries: int
    num_skipped: int
    num_sequences: int

    def to_dict(self) -> dict[str, float | int]:
        """Plain values for logs."""
        return asdict(self)


def describe_inputs(
    model: nn.Module,
    inputs: Callable[[int], ModelInput],
    count: int,
    batch_size: int,
    device: torch.device,
) -> np.ndarray:
    """Descriptors (count, D) of ``inputs(0..count-1)``, model in eval mode, no gradient;
    the model's mode is restored afterwards."""

    was_training = model.training
    model.eval()
    out = []
    try:
        with torch.no_grad():
            for start in range(0, count, batch_size):
                items = [inputs(i) for i in range(start, min(start + batch_size, count))]
                batch = batch_to(collate_inputs(items), device)
                out.append(model(batch)["global"].float().cpu().numpy())
    finally:
        model.train(was_training)
    descriptors = np.concatenate(out) if out else np.zeros((0, 0), dtype=np.float32)
    require_finite_rows(descriptors, "validation descriptors")
    return descriptors


def validation_recall(
    descriptors: np.ndarray,
    manifest: Manifest,
    radius: float = 5.0,
    by: Sequence[str] = SEQUENCE_COLUMNS,
) -> ValidationResult:
    """Leave-one-sequence-out Recall@1 and Recall@1% of ``descriptors`` (manifest rows)."""

    ids, keys = manifest.group_ids(tuple(by))
    xy = manifest.positions()
    hits1 = hits1pct = evaluated = skipped = 0.0
    for group in range(len(keys)):
        query = ids == group
        result = recall_at_n(
            descriptors[~query], xy[~query], descriptors[query], xy[query], radius=radius, max_n=1
        )
        skipped += result.num_skipped
        if result.num_queries:
            evaluated += result.num_queries
            hits1 += result.recall_at_1 * result.num_queries / 100.0
            hits1pct += result.recall_at_1pct * result.num_queries / 100.0
    nan = float("nan")
    return ValidationResult(
        recall_at_1=100.0 * hits1 / evaluated if evaluated else nan,
        recall_at_1pct=100.0 * hits1pct / evaluated if evaluated else nan,
        num_queries=int(evaluated),
        num_skipped=int(skipped),
        num_sequences=len(keys),
    )
