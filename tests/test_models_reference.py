"""The sparse backbones against dense float64 re-computations of METHOD.md section 3.

A sparse convolution equals a dense one evaluated on the active voxels when inactive
voxels hold zeros, so each model is re-run with ``torch.nn.functional`` dense 3-D
convolutions on a 32^3 grid and masks of the active voxels at every tensor stride. This
checks the wiring of every layer (strides, skips, residuals, normalisation, ECA, the
feature pyramid, GeM) independently of the sparse engine's kernel maps.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vinelpr.models import MinkUNeXtVine, build_model, collate_inputs
from vinelpr.models.layers import ECABasicBlock, MinkNeXtBlock
from vinelpr.preprocess.backbone import ModelInput
from vinelpr.sparse import GELU, BatchNorm, Conv3d, ConvTranspose3d, LayerNorm, ReLU

GRID = 32


pytestmark = pytest.mark.usefixtures("one_torch_thread_per_module")


def voxel_sets(seed: int, count: int = 2) -> list[np.ndarray]:
    """Clustered unique voxels inside [0, GRID)^3 (blobs, so neighbourhoods are full)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        centres = rng.uniform(4, GRID - 4, (4, 3))
        pts = np.vstack([c + rng.normal(0, 2.5, (120, 3)) for c in centres])
        out.append(np.unique(np.clip(np.round(pts), 0, GRID - 1).astype(np.int32), axis=0))
    return out


def randomise(model: nn.Module, seed: int) -> nn.Module:
    """Non-trivial normalisation parameters and statistics (float64, eval mode)."""
    gen = torch.Generator().manual_seed(seed)
    model = model.double().eval()
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm1d | nn.LayerNorm):
                m.weight.copy_(1 + 0.2 * torch.randn(m.weight.shape, generator=gen))
                m.bias.copy_(0.1 * torch.randn(m.bias.shape, generator=gen))
            if isinstance(m, nn.BatchNorm1d):
                m.running_mean.copy_(0.1 * torch.randn(m.running_mean.shape, generator=gen))
                m.running_var.uniform_(0.5, 1.5, generator=gen)
    return model


class Dense:
    """Dense re-computation helpers; tensors are (B, C, D, D, D), masks (B, 1, D, D, D)."""

    def __init__(self, voxels: list[np.ndarray]) -> None:
        mask = torch.zeros(len(voxels), 1, GRID, GRID, GRID, dtype=torch.float64)
        for b, v in enumerate(voxels):
            mask[b, 0, v[:, 0], v[:, 1], v[:, 2]] = 1.0
        self.masks = {1: mask}
        for s in (2, 4, 8, 16):
            self.masks[s] = F.max_pool3d(self.masks[s // 2], 2)

    @staticmethod
    def conv(layer: Conv3d, x: Tensor, mask: Tensor) -> Tensor:
        k, (_, c_in, c_out) = layer.kernel_size, layer.weight.shape
        w = layer.weight.detach().reshape(k, k, k, c_in, c_out).permute(4, 3, 0, 1, 2)
        if layer.stride == 1:
            y = F.conv3d(x, w, padding=k // 2)
        else:
            y = F.conv3d(x, w, stride=layer.stride)
        if layer.bias is not None:
            y = y + layer.bias.detach().view(1, -1, 1, 1, 1)
        return y * mask

    @staticmethod
    def tconv(layer: ConvTranspose3d, x: Tensor, mask: Tensor) -> Tensor:
        k, (_, c_in, c_out) = layer.kernel_size, layer.weight.shape
        w = layer.weight.detach().reshape(k, k, k, c_in, c_out).permute(3, 4, 0, 1, 2)
        return F.conv_transpose3d(x, w, stride=layer.stride) * mask

    def apply(self, layer: nn.Module, x: Tensor, mask: Tensor) -> Tensor:
        if isinstance(layer, nn.Sequential):
            for sub in layer:
                x = self.apply(sub, x, mask)
            return x
        if isinstance(layer, Conv3d):
            return self.conv(layer, x, mask)
        if isinstance(layer, BatchNorm):
            y = F.batch_norm(
                x,
                layer.running_mean,
                layer.running_var,
                layer.weight,
                layer.bias,
                False,
                0.0,
                layer.eps,
            )
            return y * mask
        if isinstance(layer, LayerNorm):
            y = F.layer_norm(
                x.movedim(1, -1), layer.normalized_shape, layer.weight, layer.bias, layer.eps
            )
            return y.movedim(-1, 1) * mask
        if isinstance(layer, GELU):
            return F.gelu(x) * mask
        if isinstance(layer, ReLU):
            return F.relu(x) * mask
        raise TypeError(type(layer))

    def minknext(self, block: MinkNeXtBlock, x: Tensor, mask: Tensor) -> Tensor:
        y = self.apply(block.body, x, mask)
        res = x if block.shortcut is None else self.apply(block.shortcut, x, mask)
        return F.gelu(y + res) * mask

    def eca_block(self, block: ECABasicBlock, x: Tensor, mask: Tensor) -> Tensor:
        y = self.apply(nn.Sequential(block.conv1, block.bn1, block.relu), x, mask)
        y = self.apply(nn.Sequential(block.conv2, block.bn2), y, mask)
        pooled = y.sum((2, 3, 4)) / mask.sum((2, 3, 4))  # (B, C) mean over active voxels
        gate = torch.sigmoid(block.eca.conv(pooled.unsqueeze(1)).squeeze(1))
        y = y * gate[:, :, None, None, None]
        res = x if block.downsample is None else self.apply(block.downsample, x, mask)
        return F.relu(y + res) * mask

    @staticmethod
    def gem(x: Tensor, mask: Tensor, p: float, eps: float) -> Tensor:
        powered = (x.clamp(min=eps) ** p * mask).sum((2, 3, 4)) / mask.sum((2, 3, 4))
        return powered ** (1.0 / p)

    def encoder(self, enc: nn.Module, x: Tensor) -> list[Tensor]:
        outs = [self.apply(enc.conv0, x, self.masks[1])]
        for i, (down, block) in enumerate(zip(enc.down, enc.blocks, strict=True)):
            m = self.masks[2 ** (i + 1)]
            outs.append(self.minknext(block, self.apply(down, outs[-1], m), m))
        return outs

    def minkunext_vine(self, model: MinkUNeXtVine, x: Tensor) -> Tensor:
        outs = self.encoder(model.encoder, x)
        m8, m4 = self.masks[8], self.masks[4]
        up = self.tconv(model.up4.conv, outs[4], m8)
        up = self.apply(nn.Sequential(model.up4.bn, model.up4.relu), up, m8)
        y = self.minknext(model.block5, torch.cat([up, outs[3]], 1), m8)
        y = self.tconv(model.up5, y, m4)
        return self.gem(y, m4, float(model.pool.p), model.pool.eps)

    def minkloc3dv2(self, model: nn.Module, x: Tensor) -> Tensor:
        x = self.apply(model.conv0, x, self.masks[1])
        feats = []
        for i, (down, stage) in enumerate(zip(model.down, model.stages, strict=True)):
            m = self.masks[2 ** (i + 1)]
            x = self.apply(down, x, m)
            for block in stage:
                x = self.eca_block(block, x, m)
            feats.append(x)
        # two top-down levels: stride 16 -> 8 (+ stage 3) -> 4 (+ stage 2)
        y = self.conv(model.lateral[0], feats[3], self.masks[16])
        for i, (skip, stride) in enumerate(((feats[2], 8), (feats[1], 4))):
            m = self.masks[stride]
            y = self.tconv(model.tconvs[i], y, m) + self.conv(model.lateral[i + 1], skip, m)
        return self.gem(y, self.masks[4], float(model.pool.p), model.pool.eps)


def run_both(model: nn.Module, voxels: list[np.ndarray], dense_forward) -> tuple[Tensor, Tensor]:
    inputs = [ModelInput("sparse", v, np.ones((len(v), 1), np.float32)) for v in voxels]
    with torch.no_grad():
        sparse = model(collate_inputs(inputs, dtype=torch.float64))["global"]
        dense_in = Dense(voxels)
        ref = dense_forward(dense_in, model, dense_in.masks[1].clone())
    return sparse, ref


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_minkunext_vine_equals_dense_reference(seed: int) -> None:
    model = randomise(build_model("minkunext_vine"), seed)
    sparse, ref = run_both(model, voxel_sets(seed), Dense.minkunext_vine)
    assert sparse.shape == ref.shape == (2, 192)
    torch.testing.assert_close(sparse, ref, rtol=1e-9, atol=1e-11)


def test_minkloc3dv2_equals_dense_reference() -> None:
    model = randomise(build_model("minkloc3dv2"), 3)
    sparse, ref = run_both(model, voxel_sets(3), Dense.minkloc3dv2)
    assert sparse.shape == ref.shape == (2, 256)
    torch.testing.assert_close(sparse, ref, rtol=1e-9, atol=1e-11)
