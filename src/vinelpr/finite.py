"""Checks that weights and descriptors hold no NaN or infinity before they are used or saved."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from vinelpr.errors import NonFiniteError

__all__ = ["nonfinite_tensors", "require_finite_rows", "require_finite_state"]


def nonfinite_tensors(state: Mapping[str, Any]) -> list[str]:
    """Names of the floating-point tensors of a state dict that hold NaN or infinity."""
    import torch

    return [
        name
        for name, tensor in state.items()
        if isinstance(tensor, torch.Tensor)
        and tensor.is_floating_point()
        and not bool(torch.isfinite(tensor).all())
    ]


def require_finite_state(state: Mapping[str, Any], what: str, saving: bool = True) -> None:
    """Raise :class:`NonFiniteError` when a tensor of ``state`` holds NaN or infinity
    (``saving``: ``what`` is about to be written, else it was just read)."""
    bad = nonfinite_tensors(state)
    if bad:
        counts = f"{len(bad)} of {len(state)} tensors hold NaN or infinity (first: {bad[0]})"
        if saving:
            raise NonFiniteError(
                f"refusing to save {what}: {counts}; the training diverged (lower the learning "
                "rate)"
            )
        raise NonFiniteError(f"{what}: {counts}; the training that wrote it diverged")


def require_finite_rows(values: np.ndarray, what: str, labels: Any = None) -> None:
    """Raise :class:`NonFiniteError` when a row of ``values`` (N, ...) holds NaN or infinity;
    the message names the first bad row (``labels[row]`` when given)."""
    array = np.asarray(values)
    if array.size == 0 or array.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(array.reshape(array.shape[0], -1)).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        name = labels[first] if labels is not None else f"row {first}"
        raise NonFiniteError(
            f"{int(bad.sum())} of {len(bad)} {what} hold NaN or infinity (first: {name}); "
            "the model's weights are probably not finite",
            row=first,
        )
