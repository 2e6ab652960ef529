"""Model names -> classes, and :func:`build_model`."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from vinelpr.config import format_validation_error
from vinelpr.errors import ConfigError
from vinelpr.models.base import DescriptorModel
from vinelpr.models.minkloc3dv2 import MinkLoc3Dv2
from vinelpr.models.minkunext import MinkUNeXt, MinkUNeXtVine
from vinelpr.models.pointnetvlad import PointNetVLAD

__all__ = ["MODELS", "build_model", "model_config"]

#: Every trainable descriptor model by name.
MODELS: dict[str, type[DescriptorModel]] = {
    cls.name: cls for cls in (MinkUNeXtVine, MinkUNeXt, MinkLoc3Dv2, PointNetVLAD)
}


def _model_class(name: str) -> type[DescriptorModel]:
    try:
        return MODELS[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown model {name!r}; known models: {', '.join(sorted(MODELS))}"
        ) from None


def model_config(name: str, **kwargs: Any) -> Any:
    """The validated configuration of model ``name`` with ``kwargs`` overriding defaults."""
    cls = _model_class(name)
    try:
        return cls.config_class(**kwargs)
    except ValidationError as exc:
        raise ConfigError(f"model {name}: {format_validation_error(exc)}") from None


def build_model(name: str, **kwargs: Any) -> DescriptorModel:
    """Build a descriptor model by name with its defaults overridden by ``kwargs``.

    Names: ``minkunext_vine`` (192-d), ``minkunext`` (512-d), ``minkloc3dv2`` (256-d),
    ``pointnetvlad`` (256-d). Keyword arguments are fields of the model's config class
    (e.g. ``descriptor_dim=128``, ``encoder_channels=[16, 32, 64, 128]``,
    ``input_feature="intensity"``); an unknown or invalid one raises ConfigError.
    """
    cls = _model_class(name)
    return cls(model_config(name, **kwargs))
