"""Voxel quantisation of point clouds and collation of clouds into one sparse batch."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.kernel_map import downsample_coords
from vinelpr.sparse.tensor import SparseTensor

_INT32_MAX = (1 << 31) - 1


def _voxel_sizes(voxel_size: float | Sequence[float]) -> np.ndarray:
    sizes = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(sizes)) or np.any(sizes <= 0):
        raise SparseTensorError(f"voxel_size must be positive and finite, got {voxel_size!r}")
    return sizes


def _quantize_torch(points: Tensor, sizes: np.ndarray) -> tuple[Tensor, Tensor]:
    """(unique int32 voxel coords (M, 3), first point index per voxel (M,))."""
    if points.dim() != 2 or points.shape[1] != 3:
        raise SparseTensorError(
            f"points must have shape (N, 3), got {tuple(points.shape)} (pass points[:, :3])"
        )
    if not points.is_floating_point():
        points = points.double()
    if not bool(torch.isfinite(points).all()):
        raise SparseTensorError("points contain NaN or infinite values")
    scaled = torch.floor(points.double() / torch.as_tensor(sizes, device=points.device))
    if scaled.numel() and float(scaled.abs().max()) > _INT32_MAX:
        raise SparseTensorError("points too far from the origin for int32 voxel coordinates")
    n = points.shape[0]
    if n == 0:
        empty = torch.zeros(0, dtype=torch.long, device=points.device)
        return torch.zeros((0, 3), dtype=torch.int32, device=points.device), empty
    rows = torch.cat([torch.zeros_like(scaled[:, :1]), scaled], 1).long()
    voxels, parent = downsample_coords(rows, 1, 1)
    first = torch.full((voxels.shape[0],), n, dtype=torch.long, device=points.device)
    first.scatter_reduce_(0, parent, torch.arange(n, device=points.device), reduce="amin")
    return voxels[:, 1:].contiguous(), first


def sparse_quantize(
    points: np.ndarray | Tensor, voxel_size: float | Sequence[float]
) -> tuple[np.ndarray, np.ndarray] | tuple[Tensor, Tensor]:
    """Quantise points (N, 3) to voxels of ``voxel_size`` (scalar or per axis).

    Returns ``(coords, index)``: ``coords`` (M, 3) int32 = ``floor(points / voxel_size)``,
    one row per occupied voxel, sorted by (x, y, z); ``index`` (M,) int64 is the first point
    (lowest index) that fell into each voxel, so ``points[index]`` or ``features[index]``
    select one representative per voxel. numpy in, numpy out; torch in, torch out.
    """
    sizes = _voxel_sizes(voxel_size)
    if isinstance(points, Tensor):
        return _quantize_torch(points, sizes)
    arr = np.asarray(points)
    if not np.issubdtype(arr.dtype, np.number):
        raise SparseTensorError(f"points must be numeric, got dtype {arr.dtype}")
    coords, index = _quantize_torch(torch.from_numpy(np.ascontiguousarray(arr)), sizes)
    return coords.numpy(), index.numpy()


def collate(
    clouds: Sequence[np.ndarray | Tensor],
    voxel_size: float | Sequence[float],
    features: Sequence[np.ndarray | Tensor] | None = None,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> SparseTensor:
    """Quantise each cloud (N_i, 3) and stack them into one batch (batch index = list order).

    Features are ones (M, 1) unless ``features`` gives an (N_i, C) array per cloud, of which
    the representative point's row (see :func:`sparse_quantize`) is kept per voxel.
    """
    if len(clouds) == 0:
        raise SparseTensorError("collate needs at least one cloud")
    if features is not None and len(features) != len(clouds):
        raise SparseTensorError(f"{len(clouds)} clouds but {len(features)} feature arrays")
    coords_parts: list[Tensor] = []
    feat_parts: list[Tensor] = []
    channels: int | None = None
    for i, cloud in enumerate(clouds):
        pts = cloud if isinstance(cloud, Tensor) else torch.from_numpy(np.asarray(cloud))
        try:
            vox, index = _quantize_torch(pts, _voxel_sizes(voxel_size))
        except SparseTensorError as err:
            raise SparseTensorError(f"cloud {i}: {err}") from None
        if vox.shape[0] == 0:
            raise SparseTensorError(f"cloud {i} has no points")
        batch = torch.full((vox.shape[0], 1), i, dtype=torch.int32, device=vox.device)
        coords_parts.append(torch.cat([batch, vox], 1))
        if features is None:
            feat_parts.append(torch.ones((vox.shape[0], 1), dtype=dtype))
            continue
        f = features[i]
        f = f if isinstance(f, Tensor) else torch.from_numpy(np.asarray(f))
        if f.dim() == 1:
            f = f.unsqueeze(1)
        if f.dim() != 2 or f.shape[0] != pts.shape[0]:
            raise SparseTensorError(
                f"features {i} must have shape ({pts.shape[0]}, C), got {tuple(f.shape)}"
            )
        if channels is not None and f.shape[1] != channels:
            raise SparseTensorError(f"features {i} have {f.shape[1]} channels, expected {channels}")
        channels = int(f.shape[1])
        feat_parts.append(f.index_select(0, index.to(f.device)).to(dtype=dtype, device="cpu"))
    coords = torch.cat([c.cpu() for c in coords_parts], 0)
    feats = torch.cat(feat_parts, 0)
    if device is not None:
        coords, feats = coords.to(device), feats.to(device)
    return SparseTensor(coords, feats, stride=1, batch_size=len(clouds))
