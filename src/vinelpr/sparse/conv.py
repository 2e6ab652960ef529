"""Sparse 3-D convolution and transposed convolution modules."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from vinelpr.sparse.dispatch import ALGORITHMS, convolve
from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.functional import pointwise_product
from vinelpr.sparse.int8 import int8_conv, int8_pointwise, require_int8
from vinelpr.sparse.kernel_map import (
    KernelMap,
    ParentMap,
    as_kernel_map,
    build_kernel_map,
    build_parent_map,
    kernel_offsets,
)
from vinelpr.sparse.products import pack_weights
from vinelpr.sparse.tensor import SparseTensor


class _ConvBase(nn.Module):
    """Shared parameters of the convolution modules."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        stride: int,
        bias: bool,
        algorithm: str,
        transposed: bool,
    ) -> None:
        super().__init__()
        for name, value in (
            ("in_channels", in_channels),
            ("out_channels", out_channels),
            ("kernel_size", kernel_size),
            ("stride", stride),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise SparseTensorError(f"{name} must be a positive integer, got {value!r}")
        if algorithm not in ALGORITHMS:
            raise SparseTensorError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        if algorithm == "slots" and not (kernel_size == stride and kernel_size % 2 == 0):
            raise SparseTensorError("algorithm 'slots' needs kernel_size == stride (even)")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.stride = stride
        self.algorithm = algorithm
        offsets = kernel_offsets(kernel_size)
        self.register_buffer("kernel_offsets", offsets, persistent=False)
        kv = offsets.shape[0]
        self.weight = nn.Parameter(torch.empty(kv, in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        fan = (out_channels if transposed else in_channels) * kv
        self._init_bound = 1.0 / math.sqrt(fan)
        self.product_dtype: torch.dtype | None = None
        self._product_copy: tuple[Tensor, int] | None = None
        self.reset_parameters()

    def set_product_dtype(self, dtype: torch.dtype | None) -> None:
        """Run the products of forwards without autograd in ``dtype`` (e.g.
        ``torch.bfloat16``) from a copy of the weight made on first use and again after the
        weight changes; the outputs keep the features' dtype. ``None``: the weight's dtype.
        ``torch.int8``: quantized products on the CPU (:mod:`vinelpr.sparse.int8`, float32
        features only). Forwards that autograd records always use the weight itself."""
        if dtype == torch.int8:
            require_int8()
        elif dtype is not None and not dtype.is_floating_point:
            raise SparseTensorError(
                f"product dtype must be floating point or torch.int8, got {dtype}"
            )
        self.product_dtype = dtype
        self._product_copy = None

    def runs_int8(self, feats: Tensor) -> bool:
        """Whether this forward's products run in int8 (set so, no autograd, float32)."""
        return (
            self.product_dtype == torch.int8
            and not torch.is_grad_enabled()
            and feats.dtype == torch.float32
        )

    def product_weight(self) -> Tensor:
        """The weight the products use now (see :meth:`set_product_dtype`)."""
        weight = self.weight
        dtype = self.product_dtype
        if dtype is None or dtype in (weight.dtype, torch.int8) or torch.is_grad_enabled():
            return weight
        copy = self._product_copy
        if copy is None or copy[1] != weight._version or copy[0].device != weight.device:
            with torch.no_grad():
                copy = (weight.detach().to(dtype).contiguous(), weight._version)
            self._product_copy = copy
        return copy[0]

    def reset_parameters(self) -> None:
        """Uniform in +-1/sqrt(fan) (fan = C_in * K, or C_out * K when transposed)."""
        with torch.no_grad():
            self.weight.uniform_(-self._init_bound, self._init_bound)
            if self.bias is not None:
                self.bias.uniform_(-self._init_bound, self._init_bound)

    def _check_input(self, x: SparseTensor) -> None:
        if not isinstance(x, SparseTensor):
            raise SparseTensorError(f"{type(self).__name__} expects a SparseTensor")
        if x.num_channels != self.in_channels:
            raise SparseTensorError(
                f"{type(self).__name__} expects {self.in_channels} input channels, "
                f"got {x.num_channels}"
            )

    def _finish(self, feats: Tensor) -> Tensor:
        return feats if self.bias is None else feats + self.bias

    def extra_repr(self) -> str:
        s = f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}"
        s += f", stride={self.stride}, bias={self.bias is not None}"
        if self.algorithm != "auto":
            s += f", algorithm={self.algorithm!r}"
        return s


def pack_conv_weights(module: nn.Module) -> int:
    """Pack now the weights that the per-offset products of ``module``'s sparse
    convolutions read in inference mode (:func:`~vinelpr.sparse.products.pack_weights`):
    kernels of more than one offset in the weight's own dtype, except those of kernel ==
    stride (even), whose products run per parent slot; returns how many were packed."""
    return pack_weights(
        conv.weight
        for conv in module.modules()
        if isinstance(conv, _ConvBase)
        and conv.product_dtype in (None, conv.weight.dtype)
        and conv.kernel_size > 1
        and not (conv.kernel_size == conv.stride and conv.kernel_size % 2 == 0)
    )


class Conv3d(_ConvBase):
    """Sparse 3-D convolution.

    Stride 1 keeps the input coordinates (submanifold for odd kernels). Stride t writes to
    ``floor(c / (t * s)) * t * s`` of the input coordinates ``c`` at tensor stride ``s``.
    ``weight`` is (K, C_in, C_out); ``kernel_offsets`` (K, 3) gives each weight's input
    offset in units of the input stride (odd kernels centred, even kernels ``0 .. k-1``).
    ``algorithm`` picks the arithmetic: ``auto`` (default), ``pairs``, ``im2col``, ``col2im`` or
    ``slots`` (kernel == stride only).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        stride: int = 1,
        bias: bool = False,
        *,
        algorithm: str = "auto",
    ) -> None:
        super().__init__(
            in_channels, out_channels, kernel_size, stride, bias, algorithm, transposed=False
        )

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        out_stride = x.stride * self.stride
        weight = self.product_weight()
        int8 = self.runs_int8(x.feats)
        if self.kernel_size == 1 and self.stride == 1:  # a per-voxel linear map, no kernel map
            if int8:
                feats = int8_pointwise(x.feats, weight)
            else:
                feats = pointwise_product(x.feats, weight[0])
            return x.replace(self._finish(feats.to(x.feats.dtype)))
        kmap = x.manager.kernel_map(x.stride, out_stride, self.kernel_size)
        if int8:
            feats = int8_conv(x.feats, weight, as_kernel_map(kmap), transposed=False)
        else:
            feats = convolve(x.feats, weight, kmap, self.algorithm, transposed=False)
        return SparseTensor.from_manager(self._finish(feats), x.manager, out_stride)


class ConvTranspose3d(_ConvBase):
    """Sparse 3-D transposed convolution onto finer coordinates.

    ``forward(x, target)`` writes onto ``target``'s coordinates (tensor stride
    ``x.stride / stride``); with ``target=None`` onto the coordinates of that stride in the
    batch that ``x`` was downsampled from. ``kernel_offsets`` give each weight's output
    offset relative to its parent, in output-stride units.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 2,
        stride: int = 2,
        bias: bool = False,
        *,
        algorithm: str = "auto",
    ) -> None:
        super().__init__(
            in_channels, out_channels, kernel_size, stride, bias, algorithm, transposed=True
        )

    def forward(self, x: SparseTensor, target: SparseTensor | None = None) -> SparseTensor:
        self._check_input(x)
        if x.stride % self.stride:
            raise SparseTensorError(
                f"input tensor stride {x.stride} is not divisible by the stride {self.stride}"
            )
        out_stride = x.stride // self.stride
        if target is None:
            manager = x.manager
            if not manager.has_stride(out_stride):
                raise SparseTensorError(
                    f"the input was not downsampled from tensor stride {out_stride}; "
                    "pass target coordinates"
                )
            kmap = manager.kernel_map(out_stride, x.stride, self.kernel_size)
        else:
            if not isinstance(target, SparseTensor):
                raise SparseTensorError("target must be a SparseTensor")
            if target.stride != out_stride:
                raise SparseTensorError(
                    f"target has tensor stride {target.stride}, expected {out_stride}"
                )
            if target.device != x.device:
                raise SparseTensorError(f"target on {target.device} but input on {x.device}")
            manager = target.manager
            if manager is x.manager:
                kmap = manager.kernel_map(out_stride, x.stride, self.kernel_size)
            else:
                kmap = self._foreign_map(target.coords, x.coords, out_stride)
        if self.runs_int8(x.feats):
            feats = int8_conv(x.feats, self.weight, as_kernel_map(kmap), transposed=True)
        else:
            feats = convolve(x.feats, self.product_weight(), kmap, self.algorithm, transposed=True)
        return SparseTensor.from_manager(self._finish(feats), manager, out_stride)

    def _foreign_map(self, fine: Tensor, coarse: Tensor, fine_stride: int) -> KernelMap | ParentMap:
        """Uncached map onto a target that does not share the input's manager."""
        if self.kernel_size == self.stride and self.kernel_size % 2 == 0:
            return build_parent_map(fine, fine_stride, self.stride, coarse)[0]
        offsets = self.kernel_offsets.to(fine.device)
        return build_kernel_map(fine, coarse, fine_stride, offsets)
