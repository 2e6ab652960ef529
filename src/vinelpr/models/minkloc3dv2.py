"""MinkLoc3Dv2: a sparse ResNet-FPN with ECA blocks and GeM pooling (256-d)."""

from __future__ import annotations

from pydantic import Field, model_validator
from torch import nn

from vinelpr.models.base import SparseDescriptorModel, SparseModelConfig, kaiming_init_sparse
from vinelpr.models.layers import ECABasicBlock, conv_bn_relu
from vinelpr.sparse import Conv3d, ConvTranspose3d, GeM, SparseTensor

__all__ = ["MinkLoc3Dv2", "MinkLoc3Dv2Config"]


class MinkLoc3Dv2Config(SparseModelConfig):
    """Stage widths (``planes``), blocks per stage, top-down levels, descriptor size."""

    descriptor_dim: int = Field(256, ge=1, description="FPN lateral width = descriptor size")
    planes: list[int] = Field(default_factory=lambda: [64, 128, 64, 32])
    layers: list[int] = Field(default_factory=lambda: [1, 1, 1, 1])
    num_top_down: int = Field(2, ge=0)

    @model_validator(mode="after")
    def _check(self) -> MinkLoc3Dv2Config:
        if not self.planes or any(p < 1 for p in self.planes):
            raise ValueError(f"planes must be positive widths, got {self.planes}")
        if len(self.layers) != len(self.planes) or any(n < 1 for n in self.layers):
            raise ValueError(f"layers needs one count >= 1 per stage, got {self.layers}")
        if self.num_top_down > len(self.planes):
            raise ValueError(
                f"num_top_down={self.num_top_down} exceeds the {len(self.planes)} stages"
            )
        return self


class MinkLoc3Dv2(SparseDescriptorModel):
    """k5 stem, stages of [k2 s2 conv + BN + ReLU, ECA basic blocks], a feature pyramid of
    ``num_top_down`` levels (1x1 lateral convs, k2 s2 transposed convs, sums), GeM."""

    name = "minkloc3dv2"
    config_class = MinkLoc3Dv2Config

    def __init__(self, config: MinkLoc3Dv2Config | None = None) -> None:
        config = config or MinkLoc3Dv2Config()
        super().__init__(config)
        planes, lateral = config.planes, config.descriptor_dim
        n_up, n_down = config.num_top_down, len(planes)
        self.conv0 = conv_bn_relu(1, planes[0], config.conv0_kernel_size)
        downs, stages = [], []
        c = planes[0]
        for width, count in zip(planes, config.layers, strict=True):
            downs.append(conv_bn_relu(c, c, 2, stride=2))
            blocks = [ECABasicBlock(c, width)] + [
                ECABasicBlock(width, width) for _ in range(count - 1)
            ]
            stages.append(nn.Sequential(*blocks))
            c = width
        self.down = nn.ModuleList(downs)
        self.stages = nn.ModuleList(stages)
        # lateral[0] on the last stage; lateral[i + 1] on the input of top-down level i
        # (when every stage has a top-down level, the stem, of width planes[0], feeds the
        # finest one)
        sources = [planes[-1]] + [planes[max(n_down - 2 - i, 0)] for i in range(n_up)]
        self.lateral = nn.ModuleList([Conv3d(s, lateral, 1) for s in sources])
        self.tconvs = nn.ModuleList(
            [ConvTranspose3d(lateral, lateral, kernel_size=2, stride=2) for _ in range(n_up)]
        )
        self.pool = GeM(config.gem_p, config.gem_eps)
        kaiming_init_sparse(self)

    def features(self, x: SparseTensor) -> SparseTensor:
        """Per-voxel pyramid output at tensor stride 2 ** (stages - num_top_down)."""
        n_up, n_down = self.config.num_top_down, len(self.config.planes)
        x = self.conv0(x)
        skips = [x] if n_up == n_down else []
        for i, (down, stage) in enumerate(zip(self.down, self.stages, strict=True)):
            x = stage(down(x))
            if n_down - 1 - n_up <= i < n_down - 1:
                skips.append(x)
        y = self.lateral[0](x)
        for i, tconv in enumerate(self.tconvs):
            up = tconv(y)
            side = self.lateral[i + 1](skips[-1 - i])
            y = up.replace(up.feats + side.feats)
        return y
