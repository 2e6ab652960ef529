"""Global pooling of a sparse tensor into one feature vector per batch item.

Batch items without any voxel pool to zeros.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.tensor import SparseTensor


def _check(x: SparseTensor) -> None:
    if not isinstance(x, SparseTensor):
        raise SparseTensorError("global pooling expects a SparseTensor")


def _sum_count(feats: Tensor, batch: Tensor, batch_size: int) -> tuple[Tensor, Tensor]:
    sums = feats.new_zeros((batch_size, feats.shape[1])).index_add(0, batch, feats)
    counts = torch.bincount(batch, minlength=batch_size).clamp_(min=1).to(feats.dtype)
    return sums, counts.unsqueeze(1)


def global_avg_pool(x: SparseTensor) -> Tensor:
    """Mean of the features of each batch item: (B, C)."""
    _check(x)
    sums, counts = _sum_count(x.feats, x.batch_index(), x.batch_size)
    return sums / counts


def global_max_pool(x: SparseTensor) -> Tensor:
    """Channel-wise maximum over each batch item: (B, C)."""
    _check(x)
    feats = x.feats
    index = x.batch_index().unsqueeze(1).expand(-1, feats.shape[1])
    out = feats.new_zeros((x.batch_size, feats.shape[1]))
    return out.scatter_reduce(0, index, feats, reduce="amax", include_self=False)


class GeM(nn.Module):
    """Generalised-mean pooling: ``(mean(clamp(f, eps) ** p)) ** (1 / p)`` per batch item.

    ``p`` is a learnable scalar (initial value ``p``) unless ``learnable=False``. The clamp
    at ``eps`` acts as a ReLU on the features.
    """

    def __init__(self, p: float = 3.0, eps: float = 1e-6, learnable: bool = True) -> None:
        super().__init__()
        if p <= 0 or eps <= 0:
            raise SparseTensorError(f"GeM needs p > 0 and eps > 0, got p={p}, eps={eps}")
        p_tensor = torch.full((1,), float(p))
        if learnable:
            self.p = nn.Parameter(p_tensor)
        else:
            self.register_buffer("p", p_tensor)
        self.eps = eps

    def forward(self, x: SparseTensor) -> Tensor:
        _check(x)
        p = self.p.to(x.feats.dtype)
        powered = x.feats.clamp(min=self.eps).pow(p)
        sums, counts = _sum_count(powered, x.batch_index(), x.batch_size)
        # empty batch items have sum 0; keep them at 0 without a NaN gradient
        mean = (sums / counts).clamp(min=torch.finfo(sums.dtype).tiny)
        return torch.where(sums > 0, mean.pow(1.0 / p), torch.zeros_like(mean))

    def extra_repr(self) -> str:
        return f"p={float(self.p.detach()[0]):.4g}, eps={self.eps}"
