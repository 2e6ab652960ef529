"""Place-recognition models: sparse CNN backbones, PointNetVLAD and Scan Context.

- :func:`build_model` (``minkunext_vine``, ``minkunext``, ``minkloc3dv2``,
  ``pointnetvlad``): forward takes a batch from :func:`collate_inputs` and returns
  ``{"global": (B, D)}``;
- :class:`SparseDescriptorModel`: the base of the sparse backbones (a subclass gives
  ``features`` and ``pool``; the shared forward builds the kernel maps of the previous
  forward first);
- :class:`ScanContext`: handcrafted descriptor with ``describe(points)`` and
  ``distance(a, b)``;
- :class:`ModelDescriber` / :class:`ScanContext` share one retrieval interface
  (``describe_clouds``, ``build_database``, ``query``; :func:`describe_manifest`);
- :func:`count_macs`: multiply-accumulates per layer from the real kernel maps;
- :func:`save_checkpoint` / :func:`load_checkpoint`: self-describing checkpoints.
"""

from __future__ import annotations

from vinelpr.models.base import (
    DescriptorModel,
    ModelConfig,
    SparseDescriptorModel,
    SparseModelConfig,
)
from vinelpr.models.batch import BatchError, batch_to, collate_inputs, sparse_batch
from vinelpr.models.checkpoint import (
    CHECKPOINT_VERSION,
    CheckpointError,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from vinelpr.models.describe import (
    DescriptorSpec,
    EuclideanDatabase,
    ModelDescriber,
    PlaceDatabase,
    PlaceDescriber,
    QueryResult,
    describe_manifest,
)
from vinelpr.models.macs import LayerMacs, MacReport, count_macs
from vinelpr.models.minkloc3dv2 import MinkLoc3Dv2, MinkLoc3Dv2Config
from vinelpr.models.minkunext import MinkUNeXt, MinkUNeXtConfig, MinkUNeXtVine, MinkUNeXtVineConfig
from vinelpr.models.pointnetvlad import PointNetVLAD, PointNetVLADConfig
from vinelpr.models.registry import MODELS, build_model, model_config
from vinelpr.models.scancontext import (
    ScanContext,
    ScanContextConfig,
    ScanContextDatabase,
    ScanContextMatch,
)

__all__ = [
    "CHECKPOINT_VERSION",
    "MODELS",
    "BatchError",
    "CheckpointError",
    "DescriptorModel",
    "DescriptorSpec",
    "EuclideanDatabase",
    "LayerMacs",
    "MacReport",
    "MinkLoc3Dv2",
    "MinkLoc3Dv2Config",
    "MinkUNeXt",
    "MinkUNeXtConfig",
    "MinkUNeXtVine",
    "MinkUNeXtVineConfig",
    "ModelConfig",
    "ModelDescriber",
    "PlaceDatabase",
    "PlaceDescriber",
    "PointNetVLAD",
    "PointNetVLADConfig",
    "QueryResult",
    "ScanContext",
    "ScanContextConfig",
    "ScanContextDatabase",
    "ScanContextMatch",
    "SparseDescriptorModel",
    "SparseModelConfig",
    "batch_to",
    "build_model",
    "collate_inputs",
    "count_macs",
    "describe_manifest",
    "load_checkpoint",
    "model_config",
    "read_checkpoint",
    "save_checkpoint",
    "sparse_batch",
]
