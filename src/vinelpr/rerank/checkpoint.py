"""Saving and loading re-ranking heads.

A head file is a ``torch.save`` of plain data, loadable with ``weights_only=True``::

    {"format": "vinelpr-rerank-head", "format_version": 1,
     "config": "<JSON: descriptor_dim, inputs, hidden>",
     "state_dict": {...}, "training_query_keys": int64 tensor,
     "training": "<JSON: training summary>"}
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vinelpr.artefacts import Artefact
from vinelpr.errors import VinelprError
from vinelpr.finite import require_finite_state
from vinelpr.models.checkpoint import torch_bytes, torch_payload
from vinelpr.rerank.head import RerankHead

__all__ = ["HEAD_FORMAT", "HEAD_FORMAT_VERSION", "HeadFileError", "load_head", "save_head"]

HEAD_FORMAT = "vinelpr-rerank-head"
HEAD_FORMAT_VERSION = 1


class HeadFileError(VinelprError):
    """A re-ranking head file is missing, corrupt, of another format or version."""


HEAD_FILE = Artefact("re-ranking head", HEAD_FORMAT, HEAD_FORMAT_VERSION, HeadFileError)


def save_head(path: str | os.PathLike[str], head: RerankHead) -> Path:
    """Write ``head`` (config, weights, training keys and summary) atomically."""
    if not isinstance(head, RerankHead):
        raise HeadFileError(f"cannot save a {type(head).__name__} as a re-ranking head")
    keys = head.training_query_keys
    state = {k: v.detach().cpu().clone() for k, v in head.state_dict().items()}
    target = Path(path)
    require_finite_state(state, f"re-ranking head {target}")
    payload = {
        "format": HEAD_FORMAT,
        "format_version": HEAD_FORMAT_VERSION,
        "config": json.dumps(head.config_dict()),
        "state_dict": state,
        "training_query_keys": torch.from_numpy(
            np.zeros(0, np.int64) if keys is None else np.asarray(keys, dtype=np.int64)
        ),
        "training": json.dumps(head.training_info, allow_nan=False),
    }
    return HEAD_FILE.write(target, torch_bytes(payload))


def _field(payload: dict[str, Any], name: str, kind: type, source: Path) -> Any:
    value = payload.get(name)
    if not isinstance(value, kind):
        raise HeadFileError(f"{source}: field {name!r} missing or not a {kind.__name__}")
    return value


def load_head(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> RerankHead:
    """Rebuild a head saved by :func:`save_head` (in eval mode, on ``device``)."""
    source = Path(path)
    payload = HEAD_FILE.read(source, torch_payload)
    try:
        config = json.loads(_field(payload, "config", str, source))
        training = json.loads(_field(payload, "training", str, source))
    except json.JSONDecodeError as exc:
        raise HeadFileError(f"{source}: malformed JSON field: {exc}") from None
    state = _field(payload, "state_dict", dict, source)
    require_finite_state(state, f"re-ranking head {source}", saving=False)
    try:
        head = RerankHead.from_config(config)
        head.load_state_dict(state)
    except (TypeError, VinelprError, RuntimeError) as exc:
        raise HeadFileError(f"{source}: head config or weights do not fit: {exc}") from None
    keys = _field(payload, "training_query_keys", torch.Tensor, source)
    head.training_query_keys = keys.numpy().astype(np.int64) if keys.numel() else None
    head.training_info = training if isinstance(training, dict) else {}
    return head.to(device).eval()
