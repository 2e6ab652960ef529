"""Multiply-accumulate (MAC) accounting of one forward pass on a given batch.

Sparse convolutions are counted from the kernel maps that input really produces:
``pairs * C_in * C_out``, where ``pairs`` is the number of (input voxel, output voxel,
kernel offset) triples of the map. Dense layers are counted by their shapes
(``nn.Linear``: outputs x in_features; ``nn.ConvNd``: outputs x C_in/groups x kernel
volume). Products written directly in a forward (PointNet transforms, NetVLAD
aggregation) are reported by the module's ``macs_extra(*inputs)``. Normalisation,
activations, pooling, softmax and bias additions are element-wise and not counted.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from vinelpr.sparse import Conv3d, ConvTranspose3d, KernelMap, ParentMap, SparseTensor
from vinelpr.sparse.kernel_map import build_kernel_map, build_parent_map

__all__ = ["LayerMacs", "MacReport", "count_macs"]


@dataclass(frozen=True)
class LayerMacs:
    """MACs of one module call; ``pairs`` is the kernel-map size for sparse convolutions."""

    name: str
    kind: str
    macs: int
    pairs: int | None = None


@dataclass
class MacReport:
    """Per-layer MACs of a forward pass, their total and the model's parameter count."""

    batch_size: int
    params: int
    layers: list[LayerMacs] = field(default_factory=list)

    @property
    def total(self) -> int:
        """MACs of the whole batch."""
        return sum(layer.macs for layer in self.layers)

    @property
    def per_cloud(self) -> float:
        """Mean MACs per batch item."""
        return self.total / max(1, self.batch_size)

    def by_kind(self) -> dict[str, int]:
        """Total MACs per layer type."""
        out: dict[str, int] = defaultdict(int)
        for layer in self.layers:
            out[layer.kind] += layer.macs
        return dict(out)

    def format(self, top: int | None = None) -> str:
        """A readable table, largest layers first."""
        rows = sorted(self.layers, key=lambda r: -r.macs)[:top]
        lines = [f"{'layer':<48} {'type':<16} {'pairs':>10} {'MMACs':>10}"]
        for r in rows:
            pairs = "" if r.pairs is None else str(r.pairs)
            lines.append(f"{r.name:<48} {r.kind:<16} {pairs:>10} {r.macs / 1e6:>10.2f}")
        lines.append(
            f"total {self.total / 1e9:.3f} GMACs for {self.batch_size} cloud(s), "
            f"{self.params:,} parameters"
        )
        return "\n".join(lines)


def _map_pairs(kmap: KernelMap | ParentMap) -> int:
    if isinstance(kmap, ParentMap):
        return int(kmap.coarse_idx.numel())
    return int(kmap.num_pairs)


def _sparse_conv_pairs(module: nn.Module, args: tuple, kwargs: dict, output: Any) -> int:
    x: SparseTensor = args[0]
    if isinstance(module, ConvTranspose3d):
        target = args[1] if len(args) > 1 else kwargs.get("target")
        if target is None or target.manager is x.manager:
            return _map_pairs(
                output.manager.kernel_map(output.stride, x.stride, module.kernel_size)
            )

        if module.kernel_size == module.stride and module.kernel_size % 2 == 0:
            pmap = build_parent_map(target.coords, output.stride, module.stride, x.coords)[0]
            return _map_pairs(pmap)
        offsets = module.kernel_offsets
        return _map_pairs(build_kernel_map(target.coords, x.coords, output.stride, offsets))
    return _map_pairs(x.manager.kernel_map(x.stride, output.stride, module.kernel_size))


def _layer_macs(
    module: nn.Module, args: tuple, kwargs: dict, output: Any
) -> tuple[int, int | None]:
    """(MACs, kernel-map pairs or None) of one call of a counted module type."""
    if isinstance(module, Conv3d | ConvTranspose3d):
        pairs = _sparse_conv_pairs(module, args, kwargs, output)
        return pairs * module.in_channels * module.out_channels, pairs
    if isinstance(module, nn.Linear):
        return output.numel() * module.in_features, None
    if isinstance(module, nn.Conv1d | nn.Conv2d | nn.Conv3d):
        kernel = math.prod(module.kernel_size)
        return output.numel() * (module.in_channels // module.groups) * kernel, None
    return 0, None


def count_macs(model: nn.Module, batch: Any) -> MacReport:
    """MACs of ``model(batch)`` per layer, from the kernel maps of this very input.

    The forward runs once in eval mode without gradients (the model's mode is restored).
    """
    records: list[LayerMacs] = []
    handles = []

    def hook(name: str):
        def record(module: nn.Module, args: tuple, kwargs: dict, output: Any) -> None:
            macs, pairs = _layer_macs(module, args, kwargs, output)
            extra = getattr(module, "macs_extra", None)
            if callable(extra):
                macs += int(extra(*args, **kwargs))
            if macs or pairs is not None:
                records.append(LayerMacs(name, type(module).__name__, int(macs), pairs))

        return record

    for name, module in model.named_modules():
        handles.append(module.register_forward_hook(hook(name or "<model>"), with_kwargs=True))
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            model(batch)
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    batch_size = _batch_size(batch)
    params = sum(p.numel() for p in model.parameters())
    return MacReport(batch_size=batch_size, params=params, layers=records)


def _batch_size(batch: Any) -> int:
    if isinstance(batch, dict) and "batch_size" in batch:
        return int(batch["batch_size"])
    if isinstance(batch, SparseTensor):
        return batch.batch_size
    if isinstance(batch, torch.Tensor):
        return int(batch.shape[0])
    return 1
