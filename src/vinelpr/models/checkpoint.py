"""Model checkpoints that rebuild their model from the file alone.

A checkpoint is a ``torch.save`` of plain data (loadable with ``weights_only=True``)::

    {"format": "vinelpr-model", "format_version": 1,
     "model": "<build_model name>", "config": {<JSON-able config>},
     "state_dict": {...}, "extra": {...}}

``extra`` holds whatever the caller adds (epoch, optimiser state, metrics): plain Python
types and tensors only. Weights holding NaN or infinity are never saved. Beside the file,
``<name>.sha256`` records its digest; a checkpoint that no longer matches it is refused.
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any, BinaryIO

import torch

from vinelpr.artefacts import Artefact
from vinelpr.errors import ConfigError, VinelprError
from vinelpr.finite import require_finite_state
from vinelpr.models.base import DescriptorModel
from vinelpr.models.registry import build_model

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "load_checkpoint",
    "read_checkpoint",
    "save_checkpoint",
    "torch_bytes",
    "torch_payload",
]

CHECKPOINT_FORMAT = "vinelpr-model"
CHECKPOINT_VERSION = 1


class CheckpointError(VinelprError):
    """A checkpoint file is missing, truncated, of another format or version, or names an
    unknown model."""


CHECKPOINT = Artefact(
    "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION, CheckpointError, "model checkpoint"
)


def save_checkpoint(
    path: str | os.PathLike[str], model: DescriptorModel, extra: dict[str, Any] | None = None
) -> Path:
    """Write ``model`` (name, config, weights) and ``extra`` to ``path`` atomically."""
    if not isinstance(model, DescriptorModel):
        raise CheckpointError(f"cannot checkpoint a {type(model).__name__}: not a vinelpr model")
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    target = Path(path)
    require_finite_state(state, f"{target}")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model": model.name,
        "config": model.config_dict(),
        "state_dict": state,
        "extra": dict(extra or {}),
    }
    data = torch_bytes(payload)
    try:  # what cannot be read back without running code never replaces the target
        torch_payload(io.BytesIO(data))
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{target}: extra must hold plain Python values and tensors only ({exc})"
        ) from None
    return CHECKPOINT.write(target, data)


def torch_bytes(payload: Any) -> bytes:
    """``torch.save`` into memory: the file itself is then written by one atomic write,
    so a full disk is a plain ``OSError`` and never a half-written checkpoint."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def torch_payload(source: str | os.PathLike[str] | BinaryIO) -> Any:
    """``torch.load`` of plain data only (``weights_only=True``: nothing that runs code is
    unpickled), onto the CPU."""
    return torch.load(source, map_location="cpu", weights_only=True)


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked payload of a checkpoint (no model built)."""
    source = Path(path)
    payload = CHECKPOINT.read(source, torch_payload)
    for key, kind in (("model", str), ("config", dict), ("state_dict", dict), ("extra", dict)):
        if not isinstance(payload.get(key), kind):
            raise CheckpointError(f"{source}: checkpoint field {key!r} missing or malformed")
    require_finite_state(payload["state_dict"], f"checkpoint {source}", saving=False)
    return payload


def load_checkpoint(
    path: str | os.PathLike[str], map_location: str | torch.device = "cpu"
) -> tuple[DescriptorModel, dict[str, Any]]:
    """Rebuild the model of a checkpoint and load its weights: ``(model, payload)``.

    The model is in eval mode on ``map_location``; ``payload["extra"]`` is what
    :func:`save_checkpoint` was given.
    """
    source = Path(path)
    payload = read_checkpoint(source)
    try:
        model = build_model(payload["model"], **payload["config"])
    except ConfigError as exc:
        raise CheckpointError(f"{source}: {exc}") from None
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as exc:
        raise CheckpointError(
            f"{source}: weights do not fit model {payload['model']}: {exc}"
        ) from None
    model.to(map_location).eval()
    return model, payload
