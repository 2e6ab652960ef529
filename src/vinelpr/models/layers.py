"""Sparse building blocks of the backbones: conv-BN-ReLU, MinkNeXt block, ECA block."""

from __future__ import annotations

import math

import torch
from torch import nn

from vinelpr.sparse import (
    GELU,
    BatchNorm,
    Conv3d,
    ConvTranspose3d,
    LayerNorm,
    ReLU,
    SparseTensor,
    global_avg_pool,
)

__all__ = [
    "ECA",
    "ECABasicBlock",
    "MinkNeXtBlock",
    "conv_bn_relu",
    "eca_kernel_size",
    "tconv_bn_relu",
]


def conv_bn_relu(c_in: int, c_out: int, kernel_size: int, stride: int = 1) -> nn.Sequential:
    """Sparse convolution (no bias) + BatchNorm + ReLU."""
    return nn.Sequential(Conv3d(c_in, c_out, kernel_size, stride=stride), BatchNorm(c_out), ReLU())


class TransposedBNReLU(nn.Module):
    """k2 s2 transposed convolution onto the parent coordinates + BatchNorm + ReLU."""

    #: (convolution, BatchNorm) pairs applied one right after the other (see models.fold)
    FOLDABLE = (("conv", "bn"),)

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = ConvTranspose3d(c_in, c_out, kernel_size=2, stride=2)
        self.bn = BatchNorm(c_out)
        self.relu = ReLU()

    def forward(self, x: SparseTensor, target: SparseTensor | None = None) -> SparseTensor:
        return self.relu(self.bn(self.conv(x, target)))


def tconv_bn_relu(c_in: int, c_out: int) -> TransposedBNReLU:
    """k2 s2 transposed convolution (no bias) + BatchNorm + ReLU."""
    return TransposedBNReLU(c_in, c_out)


class MinkNeXtBlock(nn.Module):
    """MinkNeXt block (METHOD.md section 3): 1x1 in->p, LN, GELU; k3 p->4p, LN, GELU;
    k3 4p->p, LN; plus the residual (identity, or 1x1 conv + BatchNorm when in != p);
    GELU. LayerNorm normalises each voxel's channel vector."""

    def __init__(self, c_in: int, planes: int, expansion: int = 4) -> None:
        super().__init__()
        wide = expansion * planes
        self.body = nn.Sequential(
            Conv3d(c_in, planes, 1),
            LayerNorm(planes),
            GELU(),
            Conv3d(planes, wide, 3),
            LayerNorm(wide),
            GELU(),
            Conv3d(wide, planes, 3),
            LayerNorm(planes),
        )
        self.shortcut: nn.Module | None = None
        if c_in != planes:
            self.shortcut = nn.Sequential(Conv3d(c_in, planes, 1), BatchNorm(planes))
        self.act = GELU()

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = self.body(x)
        residual = x if self.shortcut is None else self.shortcut(x)
        return self.act(out.replace(out.feats + residual.feats))


def eca_kernel_size(channels: int, gamma: float = 2.0, b: float = 1.0) -> int:
    """ECA-Net's adaptive kernel size ``int(|(log2 C + b) / gamma|)``, made odd."""
    t = int(abs((math.log2(channels) + b) / gamma))
    return t if t % 2 else t + 1


class ECA(nn.Module):
    """Efficient channel attention on a sparse tensor, per batch item: global average
    pool, 1-D convolution (no bias) across channels, sigmoid, channel-wise rescaling."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        k = eca_kernel_size(channels)
        self.conv = nn.Conv1d(1, 1, kernel_size=k, padding=(k - 1) // 2, bias=False)

    @property
    def kernel_size(self) -> int:
        return int(self.conv.kernel_size[0])

    def forward(self, x: SparseTensor) -> SparseTensor:
        pooled = global_avg_pool(x)  # (B, C)
        gate = torch.sigmoid(self.conv(pooled.unsqueeze(1)).squeeze(1))
        return x.replace(x.feats * gate.index_select(0, x.batch_index()))


class ECABasicBlock(nn.Module):
    """ResNet basic block (two k3 convolutions with BatchNorm) with ECA applied after the
    second BatchNorm, before the residual sum (MinkLoc3Dv2)."""

    FOLDABLE = (("conv1", "bn1"), ("conv2", "bn2"))

    def __init__(self, c_in: int, planes: int) -> None:
        super().__init__()
        self.conv1 = Conv3d(c_in, planes, 3)
        self.bn1 = BatchNorm(planes)
        self.conv2 = Conv3d(planes, planes, 3)
        self.bn2 = BatchNorm(planes)
        self.eca = ECA(planes)
        self.relu = ReLU()
        self.downsample: nn.Module | None = None
        if c_in != planes:
            self.downsample = nn.Sequential(Conv3d(c_in, planes, 1), BatchNorm(planes))

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.eca(self.bn2(self.conv2(out)))
        residual = x if self.downsample is None else self.downsample(x)
        return self.relu(out.replace(out.feats + residual.feats))
