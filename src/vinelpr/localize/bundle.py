"""Map bundles (``.vlmap``): everything a robot needs to localise, in one versioned file.

A bundle is an uncompressed zip archive holding only plain data (nothing is
unpickled when it is read)::

    manifest.json   format name and version, creation time, vinelpr version and the
                    sha256 of every other member
    config.json     model name + constructor config, ModelInputConfig, map sensor,
                    fusion config and Livox<-Velodyne extrinsic, re-ranking settings,
                    UTM zone, distance scale of the confidence, provenance
    model.pt        backbone weights (``torch.load(weights_only=True)``)
    head.pt         optional re-ranking head (:func:`vinelpr.rerank.save_head` format)
    database.npz    descriptors (N, D) float32 and per scan: ids, easting, northing,
                    timestamp, site, campaign, stage, run, sensor, path
                    (``np.load(allow_pickle=False)``)

Every read checks the format, the version and the checksums; any mismatch, a
truncated or corrupt file is a :class:`~vinelpr.errors.BundleError`.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vinelpr import __version__
from vinelpr.artefacts import UNREADABLE, Artefact
from vinelpr.checksum import sha256_bytes
from vinelpr.config import FusionConfig, validate_config
from vinelpr.errors import BundleError, ConfigError, VinelprError
from vinelpr.finite import require_finite_state
from vinelpr.io.arrays import load_npz
from vinelpr.models.checkpoint import torch_bytes, torch_payload
from vinelpr.models.describe import DescriptorSpec
from vinelpr.models.registry import build_model
from vinelpr.preprocess.backbone import ModelInputConfig
from vinelpr.rerank import HeadFileError, RerankHead, load_head, save_head

__all__ = [
    "BUNDLE_FORMAT",
    "BUNDLE_VERSION",
    "MapBundle",
    "MapDatabase",
    "MapInfo",
    "read_bundle",
    "read_map_info",
    "write_bundle",
]

BUNDLE_FORMAT = "vinelpr-map"
BUNDLE_VERSION = 1
MANIFEST = "manifest.json"
CONFIG = "config.json"
MODEL = "model.pt"
HEAD = "head.pt"
DATABASE = "database.npz"
_TEXT_COLUMNS = ("site", "campaign", "stage", "run", "sensor", "path")
#: Largest map database read (descriptors and columns together).
MAX_DATABASE_BYTES = 4 << 30
BUNDLE_FILE = Artefact("map bundle", BUNDLE_FORMAT, BUNDLE_VERSION, BundleError)


@dataclass(frozen=True)
class MapDatabase:
    """The mapped scans: descriptors (N, D) float32 and one entry per scan in each column;
    ``scan_context`` (N, R, S) float32, the scans' Scan Context matrices, is there when
    the map's re-ranking head takes the pairs' Scan Context distance ("sc")."""

    descriptors: np.ndarray
    ids: np.ndarray  # int64, unique
    easting: np.ndarray  # float64
    northing: np.ndarray  # float64
    timestamp: np.ndarray  # int64 ns
    site: np.ndarray
    campaign: np.ndarray
    stage: np.ndarray
    run: np.ndarray
    sensor: np.ndarray
    path: np.ndarray  # scan path relative to the dataset root it came from
    zone: str = ""
    scan_context: np.ndarray | None = None

    def __post_init__(self) -> None:
        descriptors = np.asarray(self.descriptors)
        if descriptors.ndim != 2:
            raise BundleError(f"map descriptors must be (N, D), got shape {descriptors.shape}")
        n = descriptors.shape[0]
        for name in ("ids", "easting", "northing", "timestamp", *_TEXT_COLUMNS):
            if np.asarray(getattr(self, name)).shape != (n,):
                raise BundleError(f"map column {name!r} must have {n} entries")
        if len(np.unique(self.ids)) != n:
            raise BundleError("map scan ids are not unique")
        numeric = ["descriptors", "easting", "northing"]
        if self.scan_context is not None:
            shape = np.asarray(self.scan_context).shape
            if len(shape) != 3 or shape[0] != n:
                raise BundleError(f"map Scan Context matrices must be ({n}, R, S), got {shape}")
            numeric.append("scan_context")
        for name in numeric:
            values = np.asarray(getattr(self, name))
            if values.dtype.kind not in "fiu":
                raise BundleError(f"map column {name!r} is not numeric ({values.dtype})")
            bad = ~np.isfinite(values.reshape(n, -1)).all(axis=1)
            if bad.any():
                raise BundleError(
                    f"{int(bad.sum())} of {n} map scans have a NaN or infinite {name} "
                    f"(first: id {int(np.asarray(self.ids)[np.flatnonzero(bad)[0]])})"
                )

    def __len__(self) -> int:
        return int(self.descriptors.shape[0])

    @property
    def dim(self) -> int:
        """Descriptor dimension."""
        return int(self.descriptors.shape[1])

    def positions(self) -> np.ndarray:
        """(N, 2) easting, northing."""
        return np.column_stack([self.easting, self.northing])

    def run_keys(self) -> np.ndarray:
        """``site/campaign/run`` of every scan (how runs are told apart)."""
        return np.array(
            [f"{s}/{c}/{r}" for s, c, r in zip(self.site, self.campaign, self.run, strict=True)],
            dtype=np.str_,
        )

    def append(self, other: MapDatabase) -> MapDatabase:
        """This database followed by ``other`` (its ids shifted past the largest id here)."""
        if other.dim != self.dim and len(other):
            raise BundleError(
                f"descriptor dimension {other.dim} does not match the map's {self.dim}"
            )
        if len(self) and len(other) and other.zone and self.zone and other.zone != self.zone:
            raise BundleError(f"UTM zone {other.zone} does not match the map's zone {self.zone}")
        if (self.scan_context is None) != (other.scan_context is None):
            raise BundleError(
                "the map and the added scans must both carry Scan Context matrices or "
                "neither (the map's re-ranking head decides)"
            )
        start = int(self.ids.max()) + 1 if len(self) else 0
        names = ["descriptors", "easting", "northing", "timestamp", *_TEXT_COLUMNS]
        if self.scan_context is not None:
            names.append("scan_context")
        columns = {
            name: np.concatenate(
                [np.asarray(getattr(self, name)), np.asarray(getattr(other, name))]
            )
            for name in names
        }
        ids = np.concatenate([self.ids, start + np.arange(len(other), dtype=np.int64)])
        return MapDatabase(ids=ids, zone=self.zone or other.zone, **columns)

    def arrays(self) -> dict[str, np.ndarray]:
        """The columns as arrays for ``np.savez``."""
        out = {
            "descriptors": np.ascontiguousarray(self.descriptors, dtype=np.float32),
            "ids": np.asarray(self.ids, dtype=np.int64),
            "easting": np.asarray(self.easting, dtype=np.float64),
            "northing": np.asarray(self.northing, dtype=np.float64),
            "timestamp": np.asarray(self.timestamp, dtype=np.int64),
        }
        out.update({name: np.asarray(getattr(self, name), dtype=np.str_) for name in _TEXT_COLUMNS})
        if self.scan_context is not None:
            out["scan_context"] = np.ascontiguousarray(self.scan_context, dtype=np.float32)
        return out


@dataclass
class MapBundle:
    """A map bundle in memory (see the module docstring for the file)."""

    model_name: str
    model_config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    input_config: dict[str, Any]
    sensor: str
    database: MapDatabase
    fusion: dict[str, Any] | None = None
    extrinsic: np.ndarray | None = None  # T_livox_velodyne, 4x4
    head: RerankHead | None = None
    rerank_k: int = 25
    distance_scale: float = 1.0
    source: dict[str, Any] = field(default_factory=dict)
    descriptor: dict[str, Any] = field(default_factory=dict)  # DescriptorSpec.to_dict()
    created: str = ""
    vinelpr_version: str = ""

    def build_model(self, device: str = "cpu") -> torch.nn.Module:
        """The backbone with its weights, in eval mode on ``device``."""
        try:
            model = build_model(self.model_name, **self.model_config)
            model.load_state_dict(self.state_dict, strict=True)
        except (ConfigError, RuntimeError, TypeError) as exc:
            raise BundleError(
                f"map bundle model {self.model_name!r} cannot be rebuilt: {exc}"
            ) from None
        return model.to(device).eval()

    def config_dict(self) -> dict[str, Any]:
        """What ``config.json`` holds."""
        return {
            "model": {"name": self.model_name, "config": self.model_config},
            "input_config": self.input_config,
            "descriptor": self.descriptor,
            "sensor": self.sensor,
            "fusion": self.fusion,
            "extrinsics": (
                None if self.extrinsic is None else {"T_livox_velodyne": self.extrinsic.tolist()}
            ),
            "rerank": (
                None
                if self.head is None
                else {"k": int(self.rerank_k), "head": self.head.config_dict()}
            ),
            "distance_scale": float(self.distance_scale),
            "zone": self.database.zone,
            "source": self.source,
        }


@dataclass(frozen=True)
class MapInfo:
    """Summary of a bundle (what ``vinelpr map info`` prints)."""

    path: Path
    format_version: int
    created: str
    vinelpr_version: str
    model: str
    sensor: str
    descriptor_dim: int
    num_scans: int
    runs: dict[str, int]
    zone: str
    rerank: dict[str, Any] | None
    fusion: dict[str, Any] | None
    size_bytes: int

    def format(self) -> str:
        """Human-readable lines."""
        lines = [
            f"map bundle      {self.path} ({self.size_bytes / 2**20:.1f} MiB)",
            f"format          {BUNDLE_FORMAT} v{self.format_version}, created {self.created} "
            f"with vinelpr {self.vinelpr_version}",
            f"model           {self.model} (descriptor dim {self.descriptor_dim})",
            f"sensor          {self.sensor}",
            f"scans           {self.num_scans} in UTM zone {self.zone or '?'}",
            "re-ranking      "
            + (
                "none"
                if self.rerank is None
                else f"head {self.rerank['head']['inputs']}, top {self.rerank['k']}"
            ),
        ]
        if self.fusion is not None:
            lines.append(
                "fusion          "
                + ", ".join(f"{key}={value}" for key, value in sorted(self.fusion.items()))
            )
        lines += [f"  {key:<28} {count} scans" for key, count in sorted(self.runs.items())]
        return "\n".join(lines)


def _head_bytes(head: RerankHead) -> bytes:
    with tempfile.TemporaryDirectory() as folder:
        target = Path(folder) / HEAD
        save_head(target, head)
        return target.read_bytes()


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def write_bundle(path: str | os.PathLike[str], bundle: MapBundle) -> Path:
    """Write ``bundle`` to ``path`` atomically (an uncompressed zip, see the module doc)."""
    require_finite_state(bundle.state_dict, f"map bundle {path}")
    members = {
        CONFIG: json.dumps(bundle.config_dict(), indent=2, allow_nan=False).encode("utf-8"),
        MODEL: torch_bytes({k: v.detach().cpu() for k, v in bundle.state_dict.items()}),
        DATABASE: _npz_bytes(bundle.database.arrays()),
    }
    if bundle.head is not None:
        members[HEAD] = _head_bytes(bundle.head)
    manifest = {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "vinelpr_version": __version__,
        "members": {name: sha256_bytes(data) for name, data in members.items()},
    }
    target = Path(path)
    with BUNDLE_FILE.writing(target) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as archive:
            archive.writestr(MANIFEST, json.dumps(manifest, indent=2) + "\n")
            for name, data in members.items():
                archive.writestr(name, data)
    return target


class _Reader:
    """Checked access to the members of a bundle file."""

    def __init__(self, path: Path) -> None:
        self.path = BUNDLE_FILE.source(path)
        try:
            self.archive = zipfile.ZipFile(path, "r")
            self.manifest = json.loads(self._raw(MANIFEST))
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
            raise BUNDLE_FILE.unreadable(path, exc) from None
        BUNDLE_FILE.check_format(self.manifest, path)
        members = self.manifest.get("members")
        if not isinstance(members, dict) or not {CONFIG, MODEL, DATABASE} <= set(members):
            raise BundleError(f"{path}: manifest lists no {CONFIG}, {MODEL} and {DATABASE}")
        self.members: dict[str, str] = members
        self._check_sizes()

    def _check_sizes(self) -> None:
        """Bundles store their members uncompressed: a member is never larger than the
        file, so nothing is inflated before its checksum is known to match."""
        size = self.path.stat().st_size
        for info in self.archive.infolist():
            if info.compress_type != zipfile.ZIP_STORED or info.file_size != info.compress_size:
                raise BundleError(
                    f"{self.path}: member {info.filename!r} is compressed "
                    f"({info.compress_size} bytes declared to inflate to {info.file_size}); "
                    "vinelpr bundles store their members uncompressed (corrupt or forged file)"
                )
            if info.file_size > size:
                raise BundleError(
                    f"{self.path}: member {info.filename!r} declares {info.file_size} bytes, more "
                    f"than the whole file ({size}): truncated or corrupt"
                )

    def _raw(self, name: str) -> bytes:
        try:
            return self.archive.read(name)
        except KeyError:
            raise BundleError(f"{self.path}: member {name!r} missing") from None

    def read(self, name: str) -> bytes:
        """A member's bytes, checked against the manifest's checksum."""
        try:
            data = self._raw(name)
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise BundleError(f"{self.path}: member {name!r} is corrupt: {exc}") from None
        if sha256_bytes(data) != self.members.get(name):
            raise BundleError(f"{self.path}: checksum mismatch for member {name!r} (file corrupt)")
        return data

    def json(self, name: str) -> Any:
        try:
            return json.loads(self.read(name))
        except ValueError as exc:
            raise BundleError(f"{self.path}: member {name!r} is not valid JSON: {exc}") from None

    def database(self, zone: str) -> MapDatabase:
        arrays = load_npz(
            self.read(DATABASE),
            name=f"{self.path}: {DATABASE}",
            max_bytes=MAX_DATABASE_BYTES,
            compressed=False,
            error=BundleError,
        )
        try:
            return MapDatabase(zone=zone, **arrays)
        except BundleError as exc:
            raise BundleError(f"{self.path}: {DATABASE}: {exc}") from None
        except TypeError as exc:
            raise BundleError(f"{self.path}: {DATABASE} malformed: {exc}") from None

    def close(self) -> None:
        self.archive.close()


def _config_field(config: dict[str, Any], key: str, kind: type, path: Path) -> Any:
    value = config.get(key)
    if not isinstance(value, kind):
        raise BundleError(f"{path}: {CONFIG} field {key!r} missing or not a {kind.__name__}")
    return value


def read_bundle(path: str | os.PathLike[str]) -> MapBundle:
    """Read and check a bundle written by :func:`write_bundle`."""
    source = Path(path)
    reader = _Reader(source)
    try:
        config = reader.json(CONFIG)
        if not isinstance(config, dict):
            raise BundleError(f"{source}: {CONFIG} is not an object")
        model = _config_field(config, "model", dict, source)
        try:
            state_dict = torch_payload(io.BytesIO(reader.read(MODEL)))
        except UNREADABLE as exc:
            raise BundleError(f"{source}: {MODEL} unreadable: {exc}") from None
        if not isinstance(state_dict, dict):
            raise BundleError(f"{source}: {MODEL} holds no state dict")
        require_finite_state(state_dict, f"{source}: {MODEL}", saving=False)
        head = None
        rerank = config.get("rerank")
        if rerank is not None:
            head = _read_head(reader.read(HEAD), source)
        extrinsics = config.get("extrinsics")
        extrinsic = None
        if extrinsics is not None:
            extrinsic = np.asarray(extrinsics["T_livox_velodyne"], dtype=np.float64)
        zone = str(config.get("zone") or "")
        _check_settings(config, source)
        return MapBundle(
            model_name=str(_config_field(model, "name", str, source)),
            model_config=_config_field(model, "config", dict, source),
            state_dict=state_dict,
            input_config=_config_field(config, "input_config", dict, source),
            sensor=str(_config_field(config, "sensor", str, source)),
            database=reader.database(zone),
            fusion=config.get("fusion"),
            extrinsic=extrinsic,
            head=head,
            rerank_k=int(rerank["k"]) if rerank else 25,
            distance_scale=float(config.get("distance_scale", 1.0)),
            source=dict(config.get("source") or {}),
            descriptor=_descriptor_settings(config.get("descriptor"), source),
            created=str(reader.manifest.get("created", "")),
            vinelpr_version=str(reader.manifest.get("vinelpr_version", "")),
        )
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, VinelprError):
            raise
        raise BundleError(f"{source}: {CONFIG} malformed: {exc!r}") from None
    finally:
        reader.close()


def _descriptor_settings(value: Any, source: Path) -> dict[str, Any]:
    """The bundle's descriptor settings, checked (absent in older bundles: raw output)."""
    if value is not None and not isinstance(value, dict):
        raise BundleError(f"{source}: {CONFIG} descriptor must be an object")
    try:
        return DescriptorSpec.from_dict(value).to_dict()
    except (VinelprError, TypeError, ValueError) as exc:
        raise BundleError(f"{source}: {CONFIG} descriptor: {exc}") from None


def _check_settings(config: dict[str, Any], source: Path) -> None:
    """Validate the settings a localiser uses (an edited ``config.json`` fails here, before
    any scan is read, with the key named)."""
    sections = [("input_config", ModelInputConfig, config.get("input_config"))]
    if config.get("fusion") is not None:
        sections.append(("fusion", FusionConfig, config.get("fusion")))
    for key, schema, value in sections:
        if not isinstance(value, dict):
            raise BundleError(f"{source}: {CONFIG} field {key!r} missing or not an object")
        try:
            validate_config(value, schema)
        except ConfigError as exc:
            detail = str(exc).removeprefix("invalid configuration: ")
            raise BundleError(
                f"{source}: {CONFIG} {key} is invalid: {detail} (was the bundle edited?)"
            ) from None
    scale = config.get("distance_scale", 1.0)
    if not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale <= 0:
        raise BundleError(f"{source}: {CONFIG} distance_scale {scale!r} is not a positive number")


def _read_head(data: bytes, source: Path) -> RerankHead:
    with tempfile.TemporaryDirectory() as folder:
        target = Path(folder) / HEAD
        target.write_bytes(data)
        try:
            return load_head(target)
        except HeadFileError as exc:
            raise BundleError(f"{source}: re-ranking head unreadable: {exc}") from None


def read_map_info(path: str | os.PathLike[str]) -> MapInfo:
    """Summary of a bundle; checks it like :func:`read_bundle` does."""
    bundle = read_bundle(path)
    keys, counts = np.unique(bundle.database.run_keys(), return_counts=True)
    config = bundle.config_dict()
    return MapInfo(
        path=Path(path),
        format_version=BUNDLE_VERSION,
        created=bundle.created,
        vinelpr_version=bundle.vinelpr_version,
        model=bundle.model_name,
        sensor=bundle.sensor,
        descriptor_dim=bundle.database.dim,
        num_scans=len(bundle.database),
        runs={str(k): int(c) for k, c in zip(keys, counts, strict=True)},
        zone=bundle.database.zone,
        rerank=config["rerank"],
        fusion=bundle.fusion,
        size_bytes=Path(path).stat().st_size,
    )
