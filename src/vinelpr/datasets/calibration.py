"""Sensor extrinsics (``calibration.yaml``): ``T_common_<sensor>`` 4x4 rigid transforms.

File format::

    common_frame: livox
    T_common_velodyne: [[r11, r12, r13, tx], [...], [...], [0, 0, 0, 1]]

``T_common_<sensor>`` maps points from the sensor frame into the common frame.
The common frame's own transform is the identity and may be omitted.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from vinelpr.config import parse_yaml, yaml_error_text
from vinelpr.errors import CalibrationError
from vinelpr.geometry import check_rigid_transform
from vinelpr.utils import atomic_write_text, read_text_file

CALIBRATION_FILE = "calibration.yaml"
_PREFIX = "T_common_"


def _calibration_file(root_or_path: str | os.PathLike[str], site: str | None) -> Path:
    path = Path(root_or_path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise CalibrationError(f"calibration not found: {path} does not exist")
    vmd = path / "vmd"
    candidates = []
    if site is not None:
        candidates += [vmd / site, path / site]
    candidates += [vmd, path]
    for folder in candidates:
        if (folder / CALIBRATION_FILE).is_file():
            return folder / CALIBRATION_FILE
    site_files = sorted(vmd.glob(f"*/{CALIBRATION_FILE}")) if vmd.is_dir() else []
    if not site_files and (path.parent / CALIBRATION_FILE).is_file():
        return path.parent / CALIBRATION_FILE  # a sequence in a folder of sequences
    if len(site_files) == 1:
        return site_files[0]
    if len(site_files) > 1:
        raise CalibrationError(
            f"several site calibrations under {vmd}; pass site= to choose one of "
            f"{[p.parent.name for p in site_files]}"
        )
    raise CalibrationError(
        f"no {CALIBRATION_FILE} in {path} (nor in its vmd/, site or parent folders)"
    )


def read_calibration_yaml(
    root_or_path: str | os.PathLike[str], site: str | None = None
) -> dict[str, np.ndarray]:
    """Read extrinsics as ``{sensor: T_common_sensor (4x4 float64)}``.

    ``root_or_path`` is the YAML file or a dataset root; for a root the nearest file
    wins (site folder, then ``<root>/vmd``, then the root). The common frame is
    included with the identity when the file omits it. Raises CalibrationError for a
    missing file, a malformed entry or a matrix that is not rigid.
    """
    path = _calibration_file(root_or_path, site)
    text = read_text_file(path, "calibration", CalibrationError)
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"cannot read calibration {path}: {yaml_error_text(exc)}") from None
    if not isinstance(data, Mapping):
        raise CalibrationError(f"calibration {path}: expected a mapping of T_common_<sensor>")
    common = data.get("common_frame")
    if common is not None and (not isinstance(common, str) or not common.strip()):
        raise CalibrationError(f"calibration {path}: common_frame must be a sensor name")
    extrinsics: dict[str, np.ndarray] = {}
    for key, value in data.items():
        if key == "common_frame":
            continue
        if not isinstance(key, str) or not key.startswith(_PREFIX) or key == _PREFIX:
            raise CalibrationError(f"calibration {path}: unknown key {key!r}")
        sensor = key[len(_PREFIX) :]
        extrinsics[sensor] = check_rigid_transform(value, f"calibration {path}, {key}")
    if common is not None:
        common = common.strip()
        if common in extrinsics:
            if not np.allclose(extrinsics[common], np.eye(4), atol=1e-4):
                raise CalibrationError(
                    f"calibration {path}: T_common_{common} must be the identity, as "
                    f"{common!r} is the common frame"
                )
        else:
            extrinsics[common] = np.eye(4)
    return extrinsics


def write_calibration_yaml(
    root: str | os.PathLike[str],
    extrinsics: Mapping[str, np.ndarray],
    common_frame: str = "livox",
) -> Path:
    """Write ``<root>/calibration.yaml`` atomically; every matrix must be rigid."""
    data: dict[str, object] = {"common_frame": str(common_frame)}
    for sensor, matrix in sorted(extrinsics.items()):
        if not sensor or "/" in sensor:
            raise CalibrationError(f"invalid sensor name {sensor!r}")
        checked = check_rigid_transform(matrix, f"T_common_{sensor}")
        data[f"{_PREFIX}{sensor}"] = [[float(v) for v in row] for row in checked]
    path = Path(root) / CALIBRATION_FILE
    atomic_write_text(path, yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    return path
