"""Feature-wise modules: they transform each voxel's features and keep the coordinates."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.products import padded_rows, padded_rows_below
from vinelpr.sparse.tensor import SparseTensor

#: Fewest rows that :func:`gelu` runs in windows of a few row counts (below, the second
#: call, 30-70 us in a forward, would cost more than most of those GELUs).
GELU_WINDOW_MIN_ROWS = 64


def gelu(feats: Tensor) -> Tensor:
    """Exact GELU of a feature matrix: ``torch.nn.functional.gelu``, bit for bit.

    torch runs a contiguous float32 GELU on the CPU through oneDNN, which sets up a kernel
    for every new shape: 0.3-0.5 ms, more than the GELU of 10,000 x 32 values takes, and
    every scan brings new row counts (1,919 set-ups in 600 demo scans with the full-size
    model, one forward each; still 2 per scan after 500). Without autograd, rows of at
    least :data:`GELU_WINDOW_MIN_ROWS` run in two windows whose row counts are sizes of
    :func:`~vinelpr.sparse.products.padded_rows` (8 per octave), the second ending at the
    last row and overlapping the first by a few rows, written twice with the same values:
    a few kernels then serve every scan: 232 GELU set-ups in 300 demo scans, 0.1-0.9 per
    scan after the first 150. On 250 new demo scans after 150 others, in separate
    processes alternated over five rounds, the median forward took 43.9-52.8 ms against
    48.9-64.4 ms with torch's GELU (0.81x-0.93x per round); on one cloud repeated, whose
    kernels are all set up after the first forward, it took 1.01x-1.03x.
    """
    n = feats.shape[0]
    if (
        n < GELU_WINDOW_MIN_ROWS
        or feats.dtype != torch.float32
        or feats.device.type != "cpu"
        or not feats.is_contiguous()
        or (torch.is_grad_enabled() and feats.requires_grad)
    ):
        return F.gelu(feats)
    head = padded_rows_below(n)
    out = torch.empty_like(feats)
    torch.ops.aten.gelu.out(feats[:head], out=out[:head])
    if head < n:
        start = n - padded_rows(n - head)
        torch.ops.aten.gelu.out(feats[start:], out=out[start:])
    return out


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
    """Gaussian error linear unit on the features (the exact one through :func:`gelu`)."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        if self.approximate != "none":
            return x.replace(F.gelu(x.feats, approximate=self.approximate))
        return x.replace(gelu(x.feats))


class Dropout(nn.Dropout):
    """Dropout of individual feature values (training mode only)."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        x = _check(self, x)
        return x.replace(super().forward(x.feats))
