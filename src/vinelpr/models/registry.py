"""Model names -> classes, and :func:`build_model`.

The names and the classes behind them are listed once, in
:data:`vinelpr.model_names.MODEL_CLASSES` (importable without torch, so configurations
validate a model name without building anything); :data:`MODELS` imports those classes.
"""

from __future__ import annotations

import importlib
from typing import Any

from pydantic import ValidationError

from vinelpr.config import format_validation_error
from vinelpr.errors import ConfigError
from vinelpr.model_names import MODEL_CLASSES
from vinelpr.models.base import DescriptorModel

__all__ = ["MODELS", "build_model", "model_config"]


def _import_class(name: str, target: str) -> type[DescriptorModel]:
    module, _, attribute = target.partition(":")
    cls = getattr(importlib.import_module(module), attribute)
    if cls.name != name:
        raise ImportError(f"{target} is named {cls.name!r}, listed as {name!r}")
    return cls


#: Every trainable descriptor model by name.
MODELS: dict[str, type[DescriptorModel]] = {
    name: _import_class(name, target) for name, target in MODEL_CLASSES.items()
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
