"""Operations that combine sparse tensors."""

from __future__ import annotations

import torch

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.tensor import SparseTensor


def cat(*tensors: SparseTensor) -> SparseTensor:
    """Concatenate the channels of tensors that lie on the same coordinates."""
    if len(tensors) == 1 and isinstance(tensors[0], list | tuple):
        tensors = tuple(tensors[0])
    if len(tensors) < 2:
        raise SparseTensorError("cat needs at least two sparse tensors")
    first = tensors[0]
    for i, t in enumerate(tensors):
        if not isinstance(t, SparseTensor):
            raise SparseTensorError(f"cat: argument {i} is not a SparseTensor")
        if not first.same_coordinates(t):
            raise SparseTensorError(
                f"cat: tensor {i} does not lie on the coordinates of tensor 0 "
                f"(strides {first.stride} and {t.stride})"
            )
    return first.replace(torch.cat([t.feats for t in tensors], 1))
