"""PointNetVLAD (Uy & Lee, CVPR 2018): PointNet local features, NetVLAD, context gating.

Layout: points (B, N, 3) -> input transform (3x3) -> shared MLP 3->64->64 -> feature
transform (64x64) -> shared MLP 64->64->128->1024 (last without ReLU) -> NetVLAD with
``num_clusters`` clusters -> fully connected (no bias) to ``descriptor_dim`` + BatchNorm ->
context gating. Shared MLPs are 1x1 convolutions over the points.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import Tensor, nn

from vinelpr.models.base import DescriptorModel, ModelConfig
from vinelpr.models.batch import BatchError, unpack_batch

__all__ = [
    "ContextGating",
    "NetVLAD",
    "PointNetFeatures",
    "PointNetVLAD",
    "PointNetVLADConfig",
    "TransformNet",
]


class PointNetVLADConfig(ModelConfig):
    """PointNetVLAD sizes (the paper's values by default)."""

    descriptor_dim: int = Field(256, ge=1)
    num_points: int = Field(4096, ge=1, description="points per cloud")
    feature_size: int = Field(1024, ge=1, description="PointNet local feature width")
    num_clusters: int = Field(64, ge=1)
    context_gating: bool = True
    transform_batch_norm: bool = Field(
        True, description="BatchNorm inside the transform nets (as in PointNet)"
    )


def _mlp(widths: list[int], batch_norm: bool, last_relu: bool = True) -> nn.Sequential:
    """Shared point-wise MLP as 1x1 Conv1d layers on (B, C, N)."""
    layers: list[nn.Module] = []
    for i, (c_in, c_out) in enumerate(itertools.pairwise(widths)):
        layers.append(nn.Conv1d(c_in, c_out, 1))
        if batch_norm:
            layers.append(nn.BatchNorm1d(c_out))
        if last_relu or i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class TransformNet(nn.Module):
    """PointNet's T-Net: predicts a (k, k) transform from (B, k, N) features.

    MLP k->64->128->1024, max over points, FC 1024->512->256->k*k; the last layer starts
    at zero with the identity added, so the initial transform is the identity.
    """

    def __init__(self, k: int, batch_norm: bool = True) -> None:
        super().__init__()
        self.k = k
        self.mlp = _mlp([k, 64, 128, 1024], batch_norm)
        head: list[nn.Module] = []
        for c_in, c_out in ((1024, 512), (512, 256)):
            head.append(nn.Linear(c_in, c_out))
            if batch_norm:
                head.append(nn.BatchNorm1d(c_out))
            head.append(nn.ReLU())
        self.head = nn.Sequential(*head)
        self.out = nn.Linear(256, k * k)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor) -> Tensor:
        g = self.mlp(x).amax(dim=2)
        t = self.out(self.head(g)).view(-1, self.k, self.k)
        return t + torch.eye(self.k, dtype=t.dtype, device=t.device)


class PointNetFeatures(nn.Module):
    """PointNet local features (B, feature_size, N) with input and feature transforms."""

    def __init__(self, feature_size: int = 1024, transform_batch_norm: bool = True) -> None:
        super().__init__()
        self.input_transform = TransformNet(3, transform_batch_norm)
        self.mlp1 = _mlp([3, 64, 64], batch_norm=True)
        self.feature_transform = TransformNet(64, transform_batch_norm)
        self.mlp2 = _mlp([64, 64, 128, feature_size], batch_norm=True, last_relu=False)

    def forward(self, points: Tensor) -> Tensor:
        x = points.transpose(1, 2)  # (B, 3, N)
        x = torch.bmm(self.input_transform(x).transpose(1, 2), x)  # row-vector p @ T
        x = self.mlp1(x)
        x = torch.bmm(self.feature_transform(x).transpose(1, 2), x)
        return self.mlp2(x)

    def macs_extra(self, points: Tensor) -> int:
        """Multiply-accumulates of the two transform products (not in any submodule)."""
        b, n, _ = points.shape
        return b * n * (3 * 3 + 64 * 64)


class ContextGating(nn.Module):
    """``x * sigmoid(BN(x W))`` (context gating of Miech et al.)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gate = nn.Linear(dim, dim, bias=False)
        nn.init.normal_(self.gate.weight, 0.0, 1.0 / math.sqrt(dim))
        self.bn = nn.BatchNorm1d(dim)

    def forward(self, x: Tensor) -> Tensor:
        return x * torch.sigmoid(self.bn(self.gate(x)))


class NetVLAD(nn.Module):
    """NetVLAD aggregation of (B, F, N) local features into a (B, out_dim) vector.

    Soft assignment ``softmax(BN(x W_a))`` over ``num_clusters``; residuals to learned
    centres, intra-normalised per cluster, L2-normalised, projected (no bias) to
    ``out_dim``, BatchNorm, optional context gating.
    """

    def __init__(
        self, feature_size: int, num_clusters: int, out_dim: int, gating: bool = True
    ) -> None:
        super().__init__()
        scale = 1.0 / math.sqrt(feature_size)
        self.feature_size = feature_size
        self.num_clusters = num_clusters
        self.assign = nn.Linear(feature_size, num_clusters, bias=False)
        nn.init.normal_(self.assign.weight, 0.0, scale)
        self.assign_bn = nn.BatchNorm1d(num_clusters)
        self.centres = nn.Parameter(torch.randn(feature_size, num_clusters) * scale)
        self.project = nn.Linear(feature_size * num_clusters, out_dim, bias=False)
        nn.init.normal_(self.project.weight, 0.0, scale)
        self.out_bn = nn.BatchNorm1d(out_dim)
        self.gating = ContextGating(out_dim) if gating else None

    def forward(self, x: Tensor) -> Tensor:
        b, _, n = x.shape
        local = x.transpose(1, 2)  # (B, N, F)
        logits = self.assign(local)  # (B, N, K)
        logits = self.assign_bn(logits.reshape(b * n, -1)).view(b, n, -1)
        soft = torch.softmax(logits, dim=2)
        vlad = torch.bmm(local.transpose(1, 2), soft)  # (B, F, K)
        vlad = vlad - soft.sum(dim=1, keepdim=True) * self.centres
        vlad = F.normalize(vlad, p=2, dim=1)
        vlad = F.normalize(vlad.reshape(b, -1), p=2, dim=1)
        out = self.out_bn(self.project(vlad))
        return out if self.gating is None else self.gating(out)

    def macs_extra(self, x: Tensor) -> int:
        """Multiply-accumulates of the aggregation product (not in any submodule)."""
        b, f, n = x.shape
        return b * n * f * self.num_clusters


class PointNetVLAD(DescriptorModel):
    """PointNetVLAD on a (B, num_points, 3) batch of normalised points."""

    name = "pointnetvlad"
    input_kind = "points"
    config_class = PointNetVLADConfig

    def __init__(self, config: PointNetVLADConfig | None = None) -> None:
        config = config or PointNetVLADConfig()
        super().__init__(config)
        self.pointnet = PointNetFeatures(config.feature_size, config.transform_batch_norm)
        self.netvlad = NetVLAD(
            config.feature_size, config.num_clusters, config.descriptor_dim, config.context_gating
        )

    def _input_overrides(self) -> dict[str, Any]:
        return {"num_points": self.config.num_points}

    def forward(self, batch: Any) -> dict[str, Tensor]:
        points = unpack_batch(batch, "points", self.name)
        if points.shape[2] != 3:
            raise BatchError(f"pointnetvlad takes (B, N, 3) points, got {tuple(points.shape)}")
        return {"global": self.netvlad(self.pointnet(points))}
