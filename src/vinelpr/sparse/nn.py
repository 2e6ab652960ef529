"""Feature-wise modules: they transform each voxel's features and keep the coordinates."""

from __future__ import annotations

from torch import nn

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.tensor import SparseTensor


def _check(module: nn.Module, x: SparseTensor) -> SparseTensor:
    if not isinstance(x, SparseTensor):
        raise SparseTensorError(f"{type(module).__name__} expects a SparseTensor")
    return x


class BatchNorm(nn.BatchNorm1d):
    """Batch normalisation of the channels over all voxels of the batch."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        return x.replace(super().forward(x.feats))


class LayerNorm(nn.LayerNorm):
    """Layer normalisation of each voxel's channel vector."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        return x.replace(super().forward(x.feats))


class ReLU(nn.ReLU):
    """Rectified linear unit on the features."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        return x.replace(super().forward(x.feats))


class GELU(nn.GELU):
    """Gaussian error linear unit on the features."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        return x.replace(super().forward(x.feats))


class Dropout(nn.Dropout):
    """Dropout of individual feature values (training mode only)."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        return x.replace(super().forward(x.feats))
