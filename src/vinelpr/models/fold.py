"""Inference models: BatchNorm folded into the convolution it follows.

In eval mode a BatchNorm is the per-channel affine map ``y = s * x + t`` with
``s = gamma / sqrt(running_var + eps)`` and ``t = beta - running_mean * s``. When it
directly follows a sparse convolution (nothing in between), multiplying the
convolution's weights by ``s`` per output channel and adding ``t`` as its bias gives
the same output with one pass over the features fewer. Folding is done where the order
is known: consecutive children of an ``nn.Sequential``, and the (convolution,
BatchNorm) attribute pairs a module lists in ``FOLDABLE``. LayerNorm (MinkNeXt blocks)
depends on each voxel's features and cannot be folded.
"""

from __future__ import annotations

import copy
import itertools

import torch
from torch import nn

from vinelpr.sparse.conv import _ConvBase
from vinelpr.sparse.nn import BatchNorm

__all__ = ["fold_batchnorm"]


def _fold_into(conv: _ConvBase, norm: BatchNorm) -> None:
    """Fold the eval-mode ``norm`` into ``conv`` (weights scaled, bias set)."""
    assert norm.running_mean is not None and norm.running_var is not None
    with torch.no_grad():
        scale = torch.rsqrt(norm.running_var.double() + norm.eps)
        if norm.weight is not None:
            scale = scale * norm.weight.double()
        shift = -norm.running_mean.double() * scale
        if norm.bias is not None:
            shift = shift + norm.bias.double()
        if conv.bias is not None:
            shift = shift + conv.bias.double() * scale
        weight = (conv.weight.double() * scale).to(conv.weight.dtype)
        conv.weight = nn.Parameter(weight, requires_grad=False)
        conv.bias = nn.Parameter(shift.to(conv.weight.dtype), requires_grad=False)


def fold_batchnorm(model: nn.Module) -> tuple[nn.Module, int]:
    """An eval-mode copy of ``model`` with every foldable BatchNorm folded into its
    convolution (and replaced by an identity), and how many were folded. The copy is for
    inference only: its BatchNorms no longer learn."""
    folded = copy.deepcopy(model).eval()
    count = 0
    for module in list(folded.modules()):
        if isinstance(module, nn.Sequential):
            names = list(module._modules)
            for first, second in itertools.pairwise(names):
                conv, norm = module._modules[first], module._modules[second]
                if isinstance(conv, _ConvBase) and isinstance(norm, BatchNorm):
                    _fold_into(conv, norm)
                    module._modules[second] = nn.Identity()
                    count += 1
        for conv_name, norm_name in getattr(module, "FOLDABLE", ()):
            conv, norm = getattr(module, conv_name), getattr(module, norm_name)
            if isinstance(conv, _ConvBase) and isinstance(norm, BatchNorm):
                _fold_into(conv, norm)
                setattr(module, norm_name, nn.Identity())
                count += 1
    return folded, count
