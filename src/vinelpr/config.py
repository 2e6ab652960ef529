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
import types
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from vinelpr.errors import ConfigError
from vinelpr.utils import atomic_write_text, read_text_file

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
    "parse_yaml",
    "read_yaml_mapping",
    "save_config",
    "validate_config",
    "yaml_error_text",
]


def _number_kinds(annotation: Any) -> set[type]:
    """Which of bool, int and float an annotation accepts (through Optional / Union)."""
    if annotation in (bool, int, float):
        return {annotation}
    if get_origin(annotation) in (Union, types.UnionType):
        return set().union(*(_number_kinds(arg) for arg in get_args(annotation)))
    return set()


def _element_annotation(annotation: Any) -> Any:
    """The element type of ``list[X]`` / ``tuple[X, ...]`` / ``tuple[X, X]`` (else None)."""
    if get_origin(annotation) in (list, tuple):
        args = [arg for arg in get_args(annotation) if arg is not Ellipsis]
        if args and all(arg == args[0] for arg in args):
            return args[0]
    return None


def _reject_bool_number(value: Any, annotation: Any) -> None:
    """Raise when a boolean stands for a number (YAML ``true`` silently became 1)."""
    if isinstance(value, bool):
        kinds = _number_kinds(annotation)
        if kinds and bool not in kinds:
            raise ValueError(f"expected a number, got the boolean {str(value).lower()}")
    elif isinstance(value, (list, tuple)):
        element = _element_annotation(annotation)
        if element is not None:
            for item in value:
                _reject_bool_number(item, element)


class StrictModel(BaseModel):
    """Base of every configuration section: unknown keys are errors, numbers are finite
    (``.inf`` and ``.nan`` are refused) and a boolean is never taken for a number."""

    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )

    @field_validator("*", mode="before")
    @classmethod
    def _strict_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        if field is not None:
            _reject_bool_number(value, field.annotation)
        return value


#: Bounds of distances and voxel sizes in metres: finite, and far from values that
#: overflow a voxel grid (1e-300) or make every scan one voxel.
MAX_DISTANCE_M = 100_000.0
MAX_RANGE_M = 10_000.0
MIN_VOXEL_M = 1e-3
MAX_VOXEL_M = 100.0
#: Default fastest plausible GPS motion (m/s); faster jumps are refused.
DEFAULT_GPS_MAX_SPEED = 30.0
#: Default longest time (s) from a scan to the GPS fix(es) that position it (the
#: reasoning is in :mod:`vinelpr.datasets.gps`).
DEFAULT_GPS_MAX_GAP_S = 0.5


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
    layout: str = Field(
        "auto",
        description="'auto' or a layout of vinelpr.datasets.layouts (checked by the configs "
        "that read data, e.g. TrainingRunConfig)",
    )
    sensors: list[str] = Field(default_factory=lambda: ["livox", "velodyne"])
    resample_distance: float = Field(
        1.0, ge=0.0, le=MAX_DISTANCE_M, description="keep a scan every N m of travel"
    )
    gps_max_gap_s: float = Field(
        DEFAULT_GPS_MAX_GAP_S,
        gt=0.0,
        le=3600.0,
        description="max time from a scan to its GPS fix",
    )
    gps_max_speed: float = Field(
        DEFAULT_GPS_MAX_SPEED,
        gt=0.0,
        le=1000.0,
        description="refuse GPS tracks jumping faster than this (m/s)",
    )
    zone: str | None = Field(None, description="force every run into this UTM zone, e.g. 32N")
    allow_mixed_zones: bool = Field(
        False, description="let the runs of one site lie in different UTM zones"
    )
    positive_radius: float = Field(5.0, gt=0.0, le=MAX_DISTANCE_M)
    negative_radius: float = Field(13.0, gt=0.0, le=MAX_DISTANCE_M)
    scans: str | None = Field(
        None, description="generic sequences: the scan folder, relative to each sequence"
    )
    poses: str | None = Field(
        None, description="generic sequences: the pose file, relative to each sequence"
    )
    shared_frame: bool = Field(
        False, description="generic sequences: their poses share one frame (one map)"
    )

    @model_validator(mode="after")
    def _check(self) -> DataConfig:
        if self.negative_radius < self.positive_radius:
            raise ValueError(
                f"negative_radius {self.negative_radius} < positive_radius {self.positive_radius}"
            )
        return self


class FusionConfig(StrictModel):
    """Heterogeneous early fusion (METHOD.md section 1)."""

    split_range: float = Field(10.0, gt=0.0, le=MAX_RANGE_M)
    voxel_size: float = Field(0.1, ge=MIN_VOXEL_M, le=MAX_VOXEL_M)
    range_mode: Literal["xy", "xyz"] = "xy"
    min_range: float = Field(0.5, ge=0.0, le=MAX_RANGE_M)
    max_range: float = Field(60.0, gt=0.0, le=MAX_RANGE_M)
    pair_tolerance_s: float = Field(0.05, gt=0.0, le=10.0)

    @model_validator(mode="after")
    def _check(self) -> FusionConfig:
        if not self.min_range < self.split_range <= self.max_range:
            raise ValueError(
                f"need min_range < split_range <= max_range, got {self.min_range}, "
                f"{self.split_range}, {self.max_range}"
            )
        return self


class PreprocessConfig(StrictModel):
    """Backbone input preprocessing (METHOD.md section 2).

    The defaults are MinkUNeXt-VINE's: a 60 m crop divided by 60, 0.01 voxels (0.6 m).
    ``scaling="extent"`` with ``sample_points=4096`` is the point-cloud benchmark input
    the baselines were published with: a fixed number of points, centred and scaled
    into [-1, 1] by each cloud's own extent.
    """

    max_range: float = Field(60.0, gt=0.0, le=MAX_RANGE_M)
    scale: float = Field(60.0, gt=0.0, le=MAX_RANGE_M)
    scaling: Literal["fixed", "extent"] = Field(
        "fixed",
        description="fixed: divide by scale; extent: by the cloud's largest |coordinate| "
        "after centring, so that it fills [-1, 1]",
    )
    sample_points: int | None = Field(
        None, ge=1, description="sample exactly this many points first; null keeps every point"
    )
    quantization: float = Field(0.01, ge=1e-5, le=1.0, description="voxel size in normalised units")
    use_intensity: bool = False
    use_range: bool = Field(
        False,
        description="feature: the voxel's mean horizontal range from the sensor / max_range "
        "(beyond the paper; lets the pooled descriptor see where structure lies)",
    )

    @model_validator(mode="after")
    def _one_feature(self) -> PreprocessConfig:
        if self.use_intensity and self.use_range:
            raise ValueError("use_intensity and use_range: a voxel has one input feature")
        return self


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


class _ConfigLoader(yaml.SafeLoader):
    """Safe YAML without aliases (no "billion laughs", no recursive structures) and
    without duplicate keys (a repeated key is an error, not "the last one wins")."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None,
                None,
                f"YAML aliases (*{event.anchor}) are not allowed in vinelpr files; "
                "write the value out",
                event.start_mark,
            )
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: set[Any] = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                try:
                    duplicate = key in seen
                except TypeError:  # unhashable: the base class reports it
                    continue
                if duplicate:
                    raise yaml.constructor.ConstructorError(
                        "while reading a mapping",
                        node.start_mark,
                        f"duplicate key {key!r}",
                        key_node.start_mark,
                    )
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str) -> Any:
    """Parse YAML text safely: no aliases, no duplicate keys (``yaml.YAMLError`` otherwise)."""
    return yaml.load(text, Loader=_ConfigLoader)


def yaml_error_text(error: yaml.YAMLError) -> str:
    """One line for a YAML error: the problem and where it is (line, column)."""
    if isinstance(error, yaml.MarkedYAMLError):
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or "invalid YAML"
        if mark is not None:
            return f"{problem} (line {mark.line + 1}, column {mark.column + 1})"
        return str(problem)
    return " ".join(str(error).split())


class _NoAliasDumper(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True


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
        value = parse_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"override {key}: value {raw!r} is not valid YAML ({yaml_error_text(exc)})"
        ) from None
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
    text = read_text_file(file, what, ConfigError)
    try:
        loaded = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"cannot read {what} {file}: {yaml_error_text(exc)}") from None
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
    text = yaml.dump(config_to_dict(config), Dumper=_NoAliasDumper, sort_keys=False)
    return atomic_write_text(path, text)


def config_hash(config: BaseModel | Mapping[str, Any], length: int = 16) -> str:
    """Stable short hash of a configuration (or section), for cache keys."""
    data = config_to_dict(config) if isinstance(config, BaseModel) else dict(config)
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:length]
