"""vinelpr.sparse: sparse 3-D convolution in pure PyTorch (MinkowskiEngine semantics).

Coordinates are (batch, x, y, z) integer voxel indices; at tensor stride ``s`` they are
multiples of ``s``. Layers share a per-batch coordinate manager that caches every
coordinate set and kernel map, so a forward pass builds each map once. Only torch
operations are used (sort, searchsorted, index_select, index_add_, mm), so the same code
runs on CPU and CUDA; on a CPU with AVX-512 the float32 matrix products go through
oneDNN's linear primitive, which torch's CPU wheel carries, when it is there, and through
``torch.mm`` (MKL) on other processors, where it was as fast or faster (:mod:`.products`;
``set_onednn_products(True | False)`` chooses), reading packed copies of the weights in
inference mode when oneDNN computes them (``set_packed_weights(False)``: the weights as
they are). ``Conv3d.set_product_dtype(torch.int8)`` runs a layer's inference products
in int8 through FBGEMM on x86-64 CPUs (:mod:`.int8`).

Results are reproducible bit for bit on a given device and thread count: no scatter of a
convolution writes a row twice within one operation, so nothing depends on scheduling or
atomics. Global pooling sums with ``index_add_``; on CUDA, enable
``torch.use_deterministic_algorithms(True)`` to make it reproducible as well.
"""

from __future__ import annotations

from vinelpr.sparse.conv import Conv3d, ConvTranspose3d, pack_conv_weights
from vinelpr.sparse.errors import SparseTensorError
from vinelpr.sparse.kernel_map import KernelMap, ParentMap, kernel_offsets
from vinelpr.sparse.nn import GELU, BatchNorm, Dropout, LayerNorm, ReLU
from vinelpr.sparse.ops import cat
from vinelpr.sparse.pooling import GeM, global_avg_pool, global_max_pool
from vinelpr.sparse.products import (
    onednn_products,
    packed_weights_on,
    set_onednn_products,
    set_packed_weights,
)
from vinelpr.sparse.quantize import collate, sparse_quantize
from vinelpr.sparse.tensor import CoordinateManager, MapPlan, SparseTensor
from vinelpr.sparse.workers import product_workers, set_product_workers

__all__ = [
    "GELU",
    "BatchNorm",
    "Conv3d",
    "ConvTranspose3d",
    "CoordinateManager",
    "Dropout",
    "GeM",
    "KernelMap",
    "LayerNorm",
    "MapPlan",
    "ParentMap",
    "ReLU",
    "SparseTensor",
    "SparseTensorError",
    "cat",
    "collate",
    "global_avg_pool",
    "global_max_pool",
    "kernel_offsets",
    "onednn_products",
    "pack_conv_weights",
    "packed_weights_on",
    "product_workers",
    "set_onednn_products",
    "set_packed_weights",
    "set_product_workers",
    "sparse_quantize",
]
