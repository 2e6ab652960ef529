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
import zipfile
from pathlib import Path
from typing import Any

import torch

from vinelpr.checksum import sha256_bytes, verify_checksum, write_checksum
from vinelpr.errors import ConfigError, VinelprError
from vinelpr.finite import require_finite_state
from vinelpr.models.base import DescriptorModel
from vinelpr.models.registry import build_model
from vinelpr.utils import atomic_write_bytes

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "load_checkpoint",
    "read_checkpoint",
    "save_checkpoint",
    "torch_bytes",
]

CHECKPOINT_FORMAT = "vinelpr-model"
CHECKPOINT_VERSION = 1


class CheckpointError(VinelprError):
    """A checkpoint file is missing, truncated, of another format or version, or names an
    unknown model."""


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
        torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{target}: extra must hold plain Python values and tensors only ({exc})"
        ) from None
    atomic_write_bytes(target, data)
    write_checksum(target, sha256_bytes(data))
    return target


def torch_bytes(payload: Any) -> bytes:
    """``torch.save`` into memory: the file itself is then written by one atomic write,
    so a full disk is a plain ``OSError`` and never a half-written checkpoint."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked payload of a checkpoint (no model built)."""
    source = Path(path)
    if not source.is_file():
        raise CheckpointError(f"{source}: checkpoint file not found")
    verify_checksum(source, "checkpoint")
    try:
        payload = torch.load(source, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(
            f"{source}: not a readable checkpoint (truncated or corrupt?): {exc}"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{source}: not a vinelpr model checkpoint")
    version = payload.get("format_version")
    if version != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{source}: checkpoint format version {version!r}; this vinelpr reads version "
            f"{CHECKPOINT_VERSION}"
        )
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
