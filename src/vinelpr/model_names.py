"""The trainable descriptor models by name, importable without torch.

:data:`MODEL_CLASSES` is the one list of model names: :mod:`vinelpr.models.registry`
imports the classes it names to build models, and a training configuration's
``model.name`` (:class:`vinelpr.training.config.ModelSection`) is validated against
its keys without importing torch.
"""

from __future__ import annotations

__all__ = ["MODEL_CLASSES", "MODEL_NAMES"]

#: Model name -> ``module:Class`` of the :class:`~vinelpr.models.base.DescriptorModel`
#: that implements it (its ``name`` attribute is the same name).
MODEL_CLASSES: dict[str, str] = {
    "minkunext_vine": "vinelpr.models.minkunext:MinkUNeXtVine",
    "minkunext": "vinelpr.models.minkunext:MinkUNeXt",
    "minkloc3dv2": "vinelpr.models.minkloc3dv2:MinkLoc3Dv2",
    "pointnetvlad": "vinelpr.models.pointnetvlad:PointNetVLAD",
}

#: Every model name, in the order above.
MODEL_NAMES: tuple[str, ...] = tuple(MODEL_CLASSES)
