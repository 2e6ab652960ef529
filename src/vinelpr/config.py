"""Typed configuration: YAML files plus ``a.b=c`` overrides, validated strictly.

Every section is a pydantic model that forbids unknown keys, so a typo in a YAML
file or on the command line is an error that names the key path (for example
``data.resample_distnce: unknown key``) instead of being silently ignored.

Configuration is always passed in as an object; nothing in vinelpr reads it from a
global at import time.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from vinelpr.errors import ConfigError
from vinelpr.utils import atomic_write_text

__all__ = [
    "DataConfig",
    "FusionConfig",
    "PreprocessConfig",
    "RunConfig",
    "StrictModel",
    "VinelprConfig",
    "apply_overrides",
    "config_hash",
    "format_validation_error",
    "load_config",
    "parse_override",
    "read_yaml_mapping",
    "save_config",
    "validate_config",
]


class StrictModel(BaseModel):
    """Base of every configuration section: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class RunConfig(StrictModel):
    """Where a run writes its outputs, and how it seeds and threads itself."""

    name: str = "default"
    runs_dir: Path = Path("runs")
    seed: int = 0
    threads: int = Field(2, ge=1, description="torch intra-op threads")

    @property
    def run_dir(self) -> Path:
        """Folder of this run: ``runs_dir / name``."""
        return self.runs_dir / self.name


class DataConfig(StrictModel):
    """Which dataset to read and how scans are selected and labelled."""

    root: Path | None = None
    layout: Literal["auto", "tempo-vine", "blt", "generic"] = "auto"
    sensors: list[str] = Field(default_factory=lambda: ["livox", "velodyne"])
    resample_distance: float = Field(1.0, ge=0.0, description="keep a scan every N m of travel")
    gps_max_gap_s: float = Field(0.2, gt=0.0, description="max time from a scan to its GPS fix")
    positive_radius: float = Field(5.0, gt=0.0)
    negative_radius: float = Field(13.0, gt=0.0)


class FusionConfig(StrictModel):
    """Heterogeneous early fusion (METHOD.md section 1)."""

    split_range: float = Field(10.0, gt=0.0)
    voxel_size: float = Field(0.1, gt=0.0)
    range_mode: Literal["xy", "xyz"] = "xy"
    min_range: float = Field(0.5, ge=0.0)
    max_range: float = Field(60.0, gt=0.0)
    pair_tolerance_s: float = Field(0.05, gt=0.0)


class PreprocessConfig(StrictModel):
    """Backbone input preprocessing (METHOD.md section 2)."""

    max_range: float = Field(60.0, gt=0.0)
    scale: float = Field(60.0, gt=0.0)
    quantization: float = Field(0.01, gt=0.0, description="voxel size in normalised units")
    use_intensity: bool = False


class VinelprConfig(StrictModel):
    """The whole configuration of a vinelpr run."""

    run: RunConfig = Field(default_factory=RunConfig)
    data: DataConfig = Field(default_factory=DataConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    preprocess: PreprocessConfig = Field(default_factory=PreprocessConfig)


ModelT = TypeVar("ModelT", bound=BaseModel)


def format_validation_error(error: ValidationError) -> str:
    """Turn a pydantic error into one line per problem, each naming its key path."""
    lines = []
    for item in error.errors():
        path = ".".join(str(part) for part in item["loc"]) or "<root>"
        if item["type"] == "extra_forbidden":
            lines.append(f"{path}: unknown key")
        else:
            lines.append(f"{path}: {item['msg']} (got {item.get('input')!r})")
    return "; ".join(lines)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value`` into ``(["a", "b", "c"], value)``.

    The value is read as YAML, so ``3`` is an int, ``0.5`` a float, ``true`` a bool,
    ``[a, b]`` a list and ``null`` None; anything else stays a string.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r} is not of the form key.path=value")
    parts = key.split(".")
    if any(not part for part in parts):
        raise ConfigError(f"override {text!r} has an empty key in its path")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {key}: value {raw!r} is not valid YAML ({exc})") from exc
    return parts, value


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of the nested mapping ``data`` with ``key.path=value`` overrides applied."""
    result: dict[str, Any] = json.loads(json.dumps(data, default=str))
    for text in overrides:
        parts, value = parse_override(text)
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                prefix = ".".join(parts[: depth + 1])
                raise ConfigError(f"override {text!r}: {prefix} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return result


def validate_config(data: Mapping[str, Any], schema: type[ModelT] = VinelprConfig) -> ModelT:
    """Validate a nested mapping against ``schema``; errors name the key paths."""
    try:
        return schema.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(f"invalid configuration: {format_validation_error(exc)}") from exc


def load_config(
    path: str | Path | None = None,
    overrides: Iterable[str] = (),
    schema: type[ModelT] = VinelprConfig,  # type: ignore[assignment]
) -> ModelT:
    """Load a YAML configuration file (or the defaults), apply overrides, validate.

    Raises :class:`ConfigError` for a missing or unreadable file, YAML that is not a
    mapping, an unknown key or a value of the wrong type.
    """
    data = read_yaml_mapping(path) if path is not None else {}
    return validate_config(apply_overrides(data, overrides), schema)


def read_yaml_mapping(path: str | Path, what: str = "configuration") -> dict[str, Any]:
    """The mapping at the top of a YAML file (an empty file gives ``{}``).

    Raises :class:`ConfigError` naming ``what`` the file is for a missing or unreadable
    file and for YAML that is not a mapping.
    """
    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"{what} file not found: {file}")
    try:
        loaded = yaml.safe_load(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read {what} {file}: {exc}") from exc
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"{what} {file} must be a mapping at the top level")
    return loaded


def config_to_dict(config: BaseModel) -> dict[str, Any]:
    """Plain JSON-compatible dict of a configuration (paths as strings)."""
    return config.model_dump(mode="json")


def save_config(config: BaseModel, path: str | Path) -> Path:
    """Write the resolved configuration as YAML, atomically."""
    text = yaml.safe_dump(config_to_dict(config), sort_keys=False)
    return atomic_write_text(path, text)


def config_hash(config: BaseModel | Mapping[str, Any], length: int = 16) -> str:
    """Stable short hash of a configuration (or section), for cache keys."""
    data = config_to_dict(config) if isinstance(config, BaseModel) else dict(config)
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:length]
