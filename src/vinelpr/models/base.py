"""What every descriptor model shares: a name, a typed configuration, its input kind."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import torch
from pydantic import Field
from torch import nn

from vinelpr.config import PreprocessConfig, StrictModel
from vinelpr.models.batch import unpack_batch
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.sparse import BatchNorm, Conv3d, MapPlan, SparseTensor

__all__ = [
    "DescriptorModel",
    "ModelConfig",
    "SparseDescriptorModel",
    "SparseModelConfig",
    "kaiming_init_sparse",
]


class ModelConfig(StrictModel):
    """Base of the model configurations (plain, JSON-able; unknown keys are errors)."""

    descriptor_dim: int = Field(..., ge=1, description="size of the global descriptor")


class SparseModelConfig(ModelConfig):
    """Options shared by the sparse-convolution models."""

    input_feature: Literal["ones", "intensity", "range"] = Field(
        "ones",
        description="per-voxel input feature: 1, the mean intensity / 255, or the mean "
        "horizontal range from the sensor / preprocess.max_range",
    )
    conv0_kernel_size: int = Field(5, ge=1)
    gem_p: float = Field(3.0, gt=0.0, description="initial GeM exponent (learnable)")
    gem_eps: float = Field(1e-6, gt=0.0)


class DescriptorModel(nn.Module):
    """A network whose forward maps a collated batch to ``{"global": (B, D)}``.

    Subclasses set ``name`` (the :func:`~vinelpr.models.build_model` key), ``input_kind``
    (``"sparse"`` or ``"points"``) and ``config_class``, and take their config as the only
    constructor argument.
    """

    name: ClassVar[str]
    input_kind: ClassVar[str]
    config_class: ClassVar[type[ModelConfig]]

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config

    @property
    def descriptor_dim(self) -> int:
        """Length of the global descriptor."""
        return int(self.config.descriptor_dim)

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain JSON types (what a checkpoint stores)."""
        return self.config.model_dump(mode="json")

    def input_config(self) -> ModelInputConfig:
        """The preprocessing this model expects (METHOD.md section 2 defaults)."""
        feature = getattr(self.config, "input_feature", "ones")
        return ModelInputConfig(
            kind=self.input_kind,  # type: ignore[arg-type]
            cloud=PreprocessConfig(
                use_intensity=feature == "intensity", use_range=feature == "range"
            ),
            **self._input_overrides(),
        )

    def _input_overrides(self) -> dict[str, Any]:
        return {}

    def num_parameters(self) -> int:
        """Number of learnable scalars (buffers such as BatchNorm statistics excluded)."""
        return sum(p.numel() for p in self.parameters())


class SparseDescriptorModel(DescriptorModel):
    """A sparse-convolution backbone: :meth:`features` per voxel, then ``self.pool``.

    Its forward first builds the kernel maps that the previous forward built (its
    :class:`~vinelpr.sparse.MapPlan`, kept in ``map_plan``), one after another before any
    product: built between large products, which evict the caches, the many small
    operations of a map run several times slower (a full forward gains 3-4 %). The plan
    depends on the architecture only; the first forward records it.
    """

    input_kind: ClassVar[str] = "sparse"
    pool: nn.Module

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        self.map_plan: MapPlan | None = None

    def features(self, x: SparseTensor) -> SparseTensor:
        """Per-voxel output features of the backbone (before pooling)."""
        raise NotImplementedError

    def forward(self, batch: Any) -> dict[str, torch.Tensor]:
        x = unpack_batch(batch, "sparse", self.name)
        if self.map_plan is not None:
            x.manager.build_maps(self.map_plan)
        out = {"global": self.pool(self.features(x))}
        self.map_plan = x.manager.map_plan()
        return out


def kaiming_init_sparse(module: nn.Module) -> None:
    """Initialise as the MinkowskiEngine ResNet/U-Net examples do: sparse (non-transposed)
    convolution kernels ~ N(0, 2 / (C_out * K)), BatchNorm weight 1 and bias 0."""

    for m in module.modules():
        if isinstance(m, Conv3d):
            fan_out = m.weight.shape[0] * m.weight.shape[2]
            with torch.no_grad():
                m.weight.normal_(0.0, (2.0 / fan_out) ** 0.5)
        elif isinstance(m, BatchNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
