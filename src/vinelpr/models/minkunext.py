"""MinkUNeXt-VINE (192-d, one decoder stage) and the full MinkUNeXt (512-d).

Both share the encoder of METHOD.md section 3: a k5 stem, then four stages of
[k2 s2 conv + BN + ReLU, MinkNeXt block]. Skip connections concatenate the upsampled
tensor first, then the encoder tensor.
"""

from __future__ import annotations

from pydantic import Field, field_validator
from torch import nn

from vinelpr.models.base import SparseDescriptorModel, SparseModelConfig, kaiming_init_sparse
from vinelpr.models.layers import MinkNeXtBlock, conv_bn_relu, tconv_bn_relu
from vinelpr.sparse import Conv3d, ConvTranspose3d, GeM, SparseTensor, cat

__all__ = ["MinkUNeXt", "MinkUNeXtConfig", "MinkUNeXtVine", "MinkUNeXtVineConfig"]


def _four_positive(value: list[int]) -> list[int]:
    if len(value) != 4 or any(v < 1 for v in value):
        raise ValueError(f"needs four positive channel widths, got {value}")
    return value


class MinkUNeXtVineConfig(SparseModelConfig):
    """MinkUNeXt-VINE: encoder widths, stem width, decoder width, descriptor size."""

    descriptor_dim: int = Field(192, ge=1, description="channels of up5 = descriptor size")
    stem_channels: int = Field(32, ge=1)
    encoder_channels: list[int] = Field(default_factory=lambda: [32, 64, 128, 256])
    decoder_channels: int = Field(192, ge=1, description="up4 and block5 width")

    _check_encoder = field_validator("encoder_channels")(_four_positive)


class MinkUNeXtConfig(SparseModelConfig):
    """MinkUNeXt (full): three decoder stages and a 1x1 projection to the descriptor."""

    descriptor_dim: int = Field(512, ge=1, description="output of the final 1x1 conv")
    stem_channels: int = Field(32, ge=1)
    encoder_channels: list[int] = Field(default_factory=lambda: [32, 64, 128, 256])
    decoder_channels: list[int] = Field(
        default_factory=lambda: [192, 192, 128], description="widths at strides 8, 4, 2"
    )

    _check_encoder = field_validator("encoder_channels")(_four_positive)

    @field_validator("decoder_channels")
    @classmethod
    def _check_decoder(cls, value: list[int]) -> list[int]:
        if len(value) != 3 or any(v < 1 for v in value):
            raise ValueError(f"needs three positive channel widths, got {value}")
        return value


class _Encoder(nn.Module):
    """Stem (stride 1) and four downsampling stages (strides 2, 4, 8, 16)."""

    def __init__(self, in_channels: int, stem: int, widths: list[int], k0: int) -> None:
        super().__init__()
        self.conv0 = conv_bn_relu(in_channels, stem, k0)
        downs, blocks = [], []
        c = stem
        for width in widths:
            downs.append(conv_bn_relu(c, c, 2, stride=2))
            blocks.append(MinkNeXtBlock(c, width))
            c = width
        self.down = nn.ModuleList(downs)
        self.blocks = nn.ModuleList(blocks)

    def forward(self, x: SparseTensor) -> list[SparseTensor]:
        """Outputs of the stem and of every stage, finest first."""
        outs = [self.conv0(x)]
        for down, block in zip(self.down, self.blocks, strict=True):
            outs.append(block(down(outs[-1])))
        return outs


class MinkUNeXtVine(SparseDescriptorModel):
    """MinkUNeXt-VINE: encoder, up4 + BN + ReLU onto stride 8, concatenation with the
    stride-8 encoder output, MinkNeXt block, up5 onto stride 4 (no BN/ReLU), GeM."""

    name = "minkunext_vine"
    config_class = MinkUNeXtVineConfig

    def __init__(self, config: MinkUNeXtVineConfig | None = None) -> None:
        config = config or MinkUNeXtVineConfig()
        super().__init__(config)
        enc = config.encoder_channels
        dec = config.decoder_channels
        self.encoder = _Encoder(1, config.stem_channels, enc, config.conv0_kernel_size)
        self.up4 = tconv_bn_relu(enc[3], dec)
        self.block5 = MinkNeXtBlock(dec + enc[2], dec)
        self.up5 = ConvTranspose3d(dec, config.descriptor_dim, kernel_size=2, stride=2)
        self.pool = GeM(config.gem_p, config.gem_eps)
        kaiming_init_sparse(self)

    def features(self, x: SparseTensor) -> SparseTensor:
        """Per-voxel features at tensor stride 4 (before pooling)."""
        outs = self.encoder(x)
        y = self.block5(cat(self.up4(outs[4]), outs[3]))
        return self.up5(y)


class MinkUNeXt(SparseDescriptorModel):
    """The full MinkUNeXt: MinkUNeXt-VINE's encoder and first decoder stage, then two more
    stages (transposed conv + BN + ReLU, concatenation, MinkNeXt block) down to stride 2,
    a 1x1 convolution with bias to the descriptor size, and GeM. The reference code's
    unused last stage is not built."""

    name = "minkunext"
    config_class = MinkUNeXtConfig

    def __init__(self, config: MinkUNeXtConfig | None = None) -> None:
        config = config or MinkUNeXtConfig()
        super().__init__(config)
        enc = config.encoder_channels
        d8, d4, d2 = config.decoder_channels
        self.encoder = _Encoder(1, config.stem_channels, enc, config.conv0_kernel_size)
        self.up4 = tconv_bn_relu(enc[3], d8)
        self.block5 = MinkNeXtBlock(d8 + enc[2], d8)
        self.up5 = tconv_bn_relu(d8, d4)
        self.block6 = MinkNeXtBlock(d4 + enc[1], d4)
        self.up6 = tconv_bn_relu(d4, d2)
        self.block7 = MinkNeXtBlock(d2 + enc[0], d2)
        self.final = Conv3d(d2, config.descriptor_dim, 1, bias=True)
        self.pool = GeM(config.gem_p, config.gem_eps)
        kaiming_init_sparse(self)

    def features(self, x: SparseTensor) -> SparseTensor:
        """Per-voxel descriptor features at tensor stride 2 (before pooling)."""
        outs = self.encoder(x)
        y = self.block5(cat(self.up4(outs[4]), outs[3]))
        y = self.block6(cat(self.up5(y), outs[2]))
        y = self.block7(cat(self.up6(y), outs[1]))
        return self.final(y)
