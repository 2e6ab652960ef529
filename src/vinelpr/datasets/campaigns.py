"""The campaign table (``campaigns.yaml``): campaign key -> (date, phenological stage).

File format::

    campaigns:
      "01": {date: "2025-02-15", stage: early_growth}
      "05": {date: "2025-06-25", stage: flowering}

Keys are the two-digit campaign index of TEMPO-VINE run names (an unquoted YAML
integer such as ``5`` is read as ``"05"``) or, for BLT, a session name or date.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from vinelpr.config import parse_yaml, yaml_error_text
from vinelpr.errors import DatasetError
from vinelpr.utils import atomic_write_text, read_text_file

CAMPAIGNS_FILE = "campaigns.yaml"

#: The phenological stages, in seasonal order.
STAGES: tuple[str, ...] = ("early_growth", "flowering", "pre_harvest", "post_harvest")


@dataclass(frozen=True)
class Campaign:
    """One entry of the campaign table."""

    key: str
    date: str
    stage: str


def _normalise_key(key: object) -> str:
    if isinstance(key, bool):
        raise DatasetError(f"campaign key {key!r} is not a campaign index or name")
    if isinstance(key, int):
        return f"{key:02d}"
    if isinstance(key, _dt.date):
        return key.isoformat()
    return str(key).strip()


def _normalise_date(value: object, where: str) -> str:
    if value is None:
        return ""
    if isinstance(value, _dt.datetime):
        return value.date().isoformat()
    if isinstance(value, _dt.date):
        return value.isoformat()
    text = str(value).strip()
    if text:
        try:
            _dt.date.fromisoformat(text)
        except ValueError as exc:
            raise DatasetError(f"{where}: date {text!r} is not YYYY-MM-DD") from exc
    return text


def read_campaigns_yaml(path: str | os.PathLike[str]) -> dict[str, Campaign]:
    """Read a campaign table; raises DatasetError naming the file for a malformed one.

    Stages outside :data:`STAGES` are kept as written (callers may warn about them).
    """
    path = Path(path)
    text = read_text_file(path, "campaign table", DatasetError)
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise DatasetError(
            f"campaign table {path} is not valid YAML: {yaml_error_text(exc)}"
        ) from None
    if data is None:
        return {}
    if not isinstance(data, Mapping) or not isinstance(data.get("campaigns", {}), Mapping):
        raise DatasetError(f"campaign table {path}: expected a mapping 'campaigns: {{NN: ...}}'")
    table: dict[str, Campaign] = {}
    for raw_key, entry in (data.get("campaigns") or {}).items():
        key = _normalise_key(raw_key)
        where = f"campaign table {path}, entry {key!r}"
        if not isinstance(entry, Mapping):
            raise DatasetError(f"{where}: expected {{date: ..., stage: ...}}, got {entry!r}")
        unknown = set(entry) - {"date", "stage", "run3"}
        if unknown:
            raise DatasetError(f"{where}: unknown keys {sorted(unknown)}")
        date = _normalise_date(entry.get("date"), where)
        stage = "" if entry.get("stage") is None else str(entry["stage"]).strip()
        table[key] = Campaign(key=key, date=date, stage=stage)
    return table


def find_campaigns_yaml(search_dirs: Iterable[str | os.PathLike[str]]) -> Path | None:
    """Return the first ``campaigns.yaml`` found in ``search_dirs`` (nearest first), else None."""
    for folder in search_dirs:
        candidate = Path(folder) / CAMPAIGNS_FILE
        if candidate.is_file():
            return candidate
    return None


def write_campaigns_yaml(
    root: str | os.PathLike[str], campaigns: Mapping[str, tuple[str, str]]
) -> Path:
    """Write ``<root>/campaigns.yaml`` from ``{key: (date, stage)}``; returns its path.

    Dates must be ``YYYY-MM-DD`` and stages one of :data:`STAGES`.
    """
    entries: dict[str, dict[str, str]] = {}
    for raw_key, value in campaigns.items():
        key = _normalise_key(raw_key)
        if not key:
            raise DatasetError("campaign keys must be non-empty")
        try:
            date, stage = value
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"campaign {key!r}: expected (date, stage), got {value!r}") from exc
        date = _normalise_date(date, f"campaign {key!r}")
        if stage not in STAGES:
            raise DatasetError(f"campaign {key!r}: stage {stage!r} is not one of {STAGES}")
        entries[key] = {"date": date, "stage": str(stage)}
    text = yaml.safe_dump({"campaigns": entries}, sort_keys=True, default_flow_style=None)
    path = Path(root) / CAMPAIGNS_FILE
    atomic_write_text(path, text)
    return path
