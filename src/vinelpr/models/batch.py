"""Batches that model forwards take, built from preprocessed :class:`ModelInput` items.

``collate_inputs(inputs)`` returns a dict:

- sparse inputs (MinkUNeXt-VINE, MinkUNeXt, MinkLoc3Dv2)::

      {"kind": "sparse", "batch_size": B,
       "sparse": SparseTensor(coords (M, 4) int32 = (batch, x, y, z), feats (M, C))}

  item ``i`` of the list gets batch index ``i``;
- point inputs (PointNetVLAD)::

      {"kind": "points", "batch_size": B, "points": float tensor (B, N, 3)}

  every item must hold the same number of points N (4096 by default).

Scan Context takes raw clouds through :meth:`ScanContext.describe` and has no batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from vinelpr.errors import VinelprError
from vinelpr.sparse import SparseTensor

__all__ = ["BatchError", "batch_to", "collate_inputs", "sparse_batch", "unpack_batch"]


class BatchError(VinelprError):
    """Model inputs cannot be collated, or a batch does not fit the model."""


def sparse_batch(
    coords: Sequence[np.ndarray],
    feats: Sequence[np.ndarray],
    dtype: torch.dtype = torch.float32,
) -> SparseTensor:
    """One SparseTensor from per-cloud unique voxel coordinates (M_i, 3) and features."""
    if len(coords) == 0:
        raise BatchError("cannot collate an empty list of inputs")
    if len(coords) != len(feats):
        raise BatchError(f"{len(coords)} coordinate arrays but {len(feats)} feature arrays")
    parts, fparts = [], []
    channels = None
    for i, (c, f) in enumerate(zip(coords, feats, strict=True)):
        c = np.asarray(c)
        f = np.asarray(f)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0:
            raise BatchError(f"input {i}: coords must be a non-empty (M, 3) array, got {c.shape}")
        if f.ndim != 2 or f.shape[0] != c.shape[0]:
            raise BatchError(f"input {i}: feats must be ({c.shape[0]}, C), got {f.shape}")
        if channels is not None and f.shape[1] != channels:
            raise BatchError(f"input {i}: {f.shape[1]} feature channels, expected {channels}")
        channels = f.shape[1]
        batch = np.full((c.shape[0], 1), i, dtype=np.int32)
        parts.append(np.hstack([batch, c.astype(np.int32)]))
        fparts.append(f)
    coords_t = torch.from_numpy(np.concatenate(parts))
    feats_t = torch.from_numpy(np.concatenate(fparts).astype(np.float32)).to(dtype)
    return SparseTensor(coords_t, feats_t, stride=1, batch_size=len(coords))


def collate_inputs(inputs: Sequence[Any], dtype: torch.dtype = torch.float32) -> dict[str, Any]:
    """Stack preprocessed inputs (all of one kind) into the batch a model forward takes."""
    if len(inputs) == 0:
        raise BatchError("cannot collate an empty list of inputs")
    kinds = {item.kind for item in inputs}
    if len(kinds) != 1:
        raise BatchError(f"inputs of several kinds cannot share a batch: {sorted(kinds)}")
    kind = kinds.pop()
    if kind == "sparse":
        for i, item in enumerate(inputs):
            if item.coords is None or item.feats is None:
                raise BatchError(f"input {i}: a sparse input needs coords and feats")
        tensor = sparse_batch([i.coords for i in inputs], [i.feats for i in inputs], dtype)
        return {"kind": "sparse", "batch_size": len(inputs), "sparse": tensor}
    if kind == "points":
        shapes = {None if i.points is None else np.shape(i.points) for i in inputs}
        if len(shapes) != 1 or None in shapes:
            raise BatchError(
                f"point inputs must all have one (N, 3) shape, got {sorted(map(str, shapes))}"
            )
        shape = shapes.pop()
        if len(shape) != 2 or shape[1] < 3:
            raise BatchError(f"point inputs must be (N, 3), got {shape}")
        points = np.stack([np.asarray(i.points)[:, :3] for i in inputs]).astype(np.float32)
        return {
            "kind": "points",
            "batch_size": len(inputs),
            "points": torch.from_numpy(points).to(dtype),
        }
    raise BatchError(
        f"inputs of kind {kind!r} have no batch form (Scan Context describes raw clouds)"
    )


def batch_to(batch: dict[str, Any], device: str | torch.device) -> dict[str, Any]:
    """The batch with its tensors on ``device`` (a new dict; the input is left alone)."""
    device = torch.device(device)
    out = dict(batch)
    if "sparse" in out and out["sparse"].device != device:
        out["sparse"] = out["sparse"].to(device)
    if "points" in out:
        out["points"] = out["points"].to(device)
    return out


def unpack_batch(batch: Any, kind: str, model: str) -> Any:
    """The tensor of ``kind`` in ``batch`` (a collated dict, or the tensor itself)."""
    if isinstance(batch, dict):
        if kind not in batch:
            got = batch.get("kind", sorted(batch))
            raise BatchError(f"{model} takes a {kind!r} batch, got {got}")
        batch = batch[kind]
    if kind == "sparse" and not isinstance(batch, SparseTensor):
        raise BatchError(f"{model} takes a SparseTensor, got {type(batch).__name__}")
    if kind == "points" and not (isinstance(batch, torch.Tensor) and batch.dim() == 3):
        raise BatchError(f"{model} takes a (B, N, 3) point tensor")
    return batch
