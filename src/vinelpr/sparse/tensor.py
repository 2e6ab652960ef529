"""Sparse tensors and the per-batch coordinate manager that caches their maps."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.kernel_map import (
    DENSE_LIMIT,
    KernelMap,
    ParentMap,
    build_kernel_map,
    build_parent_map,
    count_duplicates,
    downsample_coords,
    kernel_offsets,
)

_INT32_MAX = (1 << 31) - 1

MapType = KernelMap | ParentMap
#: (input stride, output stride, kernel size) of a map.
MapKey = tuple[int, int, int]


@dataclass(frozen=True)
class MapPlan:
    """The kernel maps one forward pass built, in the order it built them, each with
    whether its per-offset pairs were derived: plain data, from
    :meth:`CoordinateManager.map_plan`, for :meth:`CoordinateManager.build_maps`."""

    entries: tuple[tuple[MapKey, bool], ...] = ()


def _is_parent_kernel(kernel_size: int, factor: int) -> bool:
    return factor > 1 and kernel_size == factor and kernel_size % 2 == 0


class CoordinateManager:
    """Coordinate sets of one batch at every tensor stride, and the kernel maps between them.

    Every layer of a forward pass asks the manager for its map; a map is built once per
    (input stride, output stride, kernel size) and shared by all layers that need it,
    transposed convolutions included (they reuse the map of the matching convolution).
    """

    def __init__(
        self, coords: Tensor, stride: int, batch_size: int, dense_limit: int = DENSE_LIMIT
    ) -> None:
        self.batch_size = batch_size
        self.dense_limit = dense_limit
        self._coords: dict[int, Tensor] = {stride: coords}
        self._maps: dict[tuple[int, int, int], MapType] = {}

    @property
    def device(self) -> torch.device:
        return next(iter(self._coords.values())).device

    @property
    def strides(self) -> list[int]:
        """Tensor strides with a coordinate set, ascending."""
        return sorted(self._coords)

    def has_stride(self, stride: int) -> bool:
        return stride in self._coords

    def coords(self, stride: int) -> Tensor:
        """The coordinate set (N, 4) int32 at ``stride``."""
        try:
            return self._coords[stride]
        except KeyError:
            raise SparseTensorError(
                f"no coordinates at tensor stride {stride}; this batch has strides {self.strides}"
            ) from None

    def num_maps(self) -> int:
        """Number of kernel maps built so far."""
        return len(self._maps)

    def map_plan(self) -> MapPlan:
        """The maps built so far, in build order (see :class:`MapPlan`)."""
        return MapPlan(tuple((key, kmap.has_pairs) for key, kmap in self._maps.items()))

    def build_maps(self, plan: MapPlan) -> None:
        """Build the maps of ``plan`` now, in its order, with their pairs where it says.

        A network's maps built one after another, before its first product, run several
        times faster than when each is built between large products, which evict the
        caches its many small operations need. Entries whose input stride this batch
        does not have (a plan of another network) end the build; the forward pass then
        builds what it asks for as usual.
        """
        for (in_stride, out_stride, kernel_size), pairs in plan.entries:
            if not self.has_stride(in_stride):
                return
            kmap = self.kernel_map(in_stride, out_stride, kernel_size)
            if pairs:
                kmap.prepare_pairs()

    def kernel_map(self, in_stride: int, out_stride: int, kernel_size: int) -> MapType:
        """Map of a convolution from ``in_stride`` to ``out_stride`` (a multiple of it).

        Creates the output coordinate set when it does not exist yet. Kernel == stride
        (even) gives a :class:`ParentMap`, every other combination a :class:`KernelMap`.
        """
        if out_stride % in_stride:
            raise SparseTensorError(
                f"output stride {out_stride} is not a multiple of input stride {in_stride}"
            )
        key = (in_stride, out_stride, kernel_size)
        cached = self._maps.get(key)
        if cached is not None:
            return cached
        fine = self.coords(in_stride)
        factor = out_stride // in_stride
        kmap: MapType
        if _is_parent_kernel(kernel_size, factor):
            kmap, coarse = build_parent_map(fine, in_stride, factor, self._coords.get(out_stride))
            self._coords.setdefault(out_stride, coarse)
        else:
            offsets = kernel_offsets(kernel_size, device=fine.device)
            if factor == 1:
                same = kernel_size % 2 == 1
                kmap = build_kernel_map(
                    fine, fine, in_stride, offsets, same=same, dense_limit=self.dense_limit
                )
            else:
                if out_stride not in self._coords:
                    self._coords[out_stride] = downsample_coords(fine, in_stride, factor)[0]
                kmap = build_kernel_map(
                    fine,
                    self._coords[out_stride],
                    in_stride,
                    offsets,
                    dense_limit=self.dense_limit,
                )
        self._maps[key] = kmap
        return kmap


def _validate(coords: Tensor, feats: Tensor, stride: int) -> Tensor:
    """Check a user's coordinates and features; return coordinates as int32."""
    if not isinstance(coords, Tensor) or not isinstance(feats, Tensor):
        raise SparseTensorError("coords and feats must be torch tensors")
    if coords.dim() != 2 or coords.shape[1] != 4:
        raise SparseTensorError(
            f"coords must have shape (N, 4) = (batch, x, y, z), got {tuple(coords.shape)}"
        )
    if coords.is_floating_point() or coords.is_complex() or coords.dtype == torch.bool:
        raise SparseTensorError(f"coords must be an integer tensor, got {coords.dtype}")
    if feats.dim() != 2 or feats.shape[0] != coords.shape[0]:
        raise SparseTensorError(
            f"feats must have shape (N, C) with N = {coords.shape[0]}, got {tuple(feats.shape)}"
        )
    if not feats.is_floating_point():
        raise SparseTensorError(f"feats must be a floating-point tensor, got {feats.dtype}")
    if coords.device != feats.device:
        raise SparseTensorError(f"coords on {coords.device} but feats on {feats.device}")
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise SparseTensorError(f"stride must be a positive integer, got {stride!r}")
    if coords.shape[0] == 0:
        return coords.to(torch.int32)
    c = coords.long()
    if int(c.abs().max()) > _INT32_MAX:
        raise SparseTensorError("coordinates do not fit in int32")
    if int(c[:, 0].min()) < 0:
        raise SparseTensorError("batch indices (coords[:, 0]) must be >= 0")
    if stride > 1 and bool((c[:, 1:] % stride != 0).any()):
        raise SparseTensorError(f"coordinates at tensor stride {stride} must be multiples of it")
    duplicates = count_duplicates(c)
    if duplicates:
        raise SparseTensorError(
            f"coords hold {duplicates} duplicate rows; quantise first "
            "(sparse_quantize) so that each voxel occurs once"
        )
    return coords.to(torch.int32).contiguous()


class SparseTensor:
    """Features on a sparse set of integer voxel coordinates (MinkowskiEngine semantics).

    ``coords`` is (N, 4) int = (batch, x, y, z); at tensor stride ``s`` every x, y, z is a
    multiple of ``s``. ``feats`` is (N, C). Tensors derived from one another (by layers)
    share a :class:`CoordinateManager`, which caches the coordinate sets at every stride and
    the kernel maps, so one forward pass builds each map once.
    """

    __slots__ = ("feats", "manager", "stride")

    def __init__(
        self,
        coords: Tensor,
        feats: Tensor,
        stride: int = 1,
        *,
        batch_size: int | None = None,
        dense_limit: int = DENSE_LIMIT,
    ) -> None:
        coords = _validate(coords, feats, stride)
        seen = int(coords[:, 0].max()) + 1 if coords.shape[0] else 0
        if batch_size is None:
            batch_size = seen
        elif batch_size < seen:
            raise SparseTensorError(f"batch_size {batch_size} but batch index {seen - 1} occurs")
        self.feats = feats
        self.stride = stride
        self.manager = CoordinateManager(coords, stride, batch_size, dense_limit)

    @classmethod
    def from_manager(cls, feats: Tensor, manager: CoordinateManager, stride: int) -> SparseTensor:
        """A tensor on the manager's coordinate set at ``stride`` (no validation, no copy)."""
        n = manager.coords(stride).shape[0]
        if feats.dim() != 2 or feats.shape[0] != n:
            raise SparseTensorError(
                f"feats must have shape ({n}, C) at stride {stride}, got {tuple(feats.shape)}"
            )
        out = cls.__new__(cls)
        out.feats = feats
        out.stride = stride
        out.manager = manager
        return out

    def replace(self, feats: Tensor) -> SparseTensor:
        """The same coordinates with new features (N, C')."""
        return SparseTensor.from_manager(feats, self.manager, self.stride)

    @property
    def coords(self) -> Tensor:
        """(N, 4) int32 coordinates (batch, x, y, z)."""
        return self.manager.coords(self.stride)

    @property
    def C(self) -> Tensor:
        """Alias of :attr:`coords`."""
        return self.coords

    @property
    def F(self) -> Tensor:
        """Alias of :attr:`feats`."""
        return self.feats

    @property
    def batch_size(self) -> int:
        return self.manager.batch_size

    @property
    def num_channels(self) -> int:
        return int(self.feats.shape[1])

    @property
    def device(self) -> torch.device:
        return self.feats.device

    def __len__(self) -> int:
        return int(self.feats.shape[0])

    def batch_index(self) -> Tensor:
        """(N,) int64 batch item of every voxel."""
        return self.coords[:, 0].long()

    def same_coordinates(self, other: SparseTensor) -> bool:
        """Whether ``other`` lies on exactly the same coordinate rows (same order)."""
        if self.stride != other.stride:
            return False
        if self.manager is other.manager:
            return True
        return torch.equal(self.coords, other.coords.to(self.coords.device))

    def to(self, device: torch.device | str) -> SparseTensor:
        """Copy to ``device`` with a fresh manager (maps are rebuilt there)."""
        device = torch.device(device)
        manager = CoordinateManager(
            self.coords.to(device), self.stride, self.batch_size, self.manager.dense_limit
        )
        return SparseTensor.from_manager(self.feats.to(device), manager, self.stride)

    def __repr__(self) -> str:
        return (
            f"SparseTensor(n={len(self)}, channels={self.num_channels}, stride={self.stride}, "
            f"batch_size={self.batch_size}, dtype={self.feats.dtype}, device={self.device})"
        )
