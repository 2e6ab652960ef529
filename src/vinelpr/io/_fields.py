"""Field-name conventions shared by the point-cloud readers."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vinelpr.errors import CloudFormatError

#: Names accepted for the intensity channel, in order of preference (lower case).
#: The first one present in a file is used; a cloud with none gets intensity 0.
INTENSITY_ALIASES: tuple[str, ...] = (
    "intensity",
    "scalar_intensity",
    "i",
    "reflectivity",
    "reflectance",
    "remission",
)

XYZ = ("x", "y", "z")


def locate_fields(path: Path, names: Sequence[str], kind: str) -> tuple[list[int], int | None]:
    """Return the indices of x, y, z and of the intensity field (or None) in ``names``.

    ``names`` must already be normalised (lower case, stripped). ``kind`` names what
    the names are (``"columns"``, ``"fields"``, ``"vertex properties"``) for messages.
    """
    positions: dict[str, int] = {}
    for index, name in enumerate(names):
        positions.setdefault(name, index)
    missing = [axis for axis in XYZ if axis not in positions]
    if missing:
        shown = ", ".join(repr(name) for name in names) or "none"
        raise CloudFormatError(f"{path}: no {'/'.join(missing)} among the {kind} (found: {shown})")
    for axis in XYZ:
        if list(names).count(axis) > 1:
            raise CloudFormatError(f"{path}: {kind} name {axis!r} appears more than once")
    intensity = next((positions[name] for name in INTENSITY_ALIASES if name in positions), None)
    return [positions[axis] for axis in XYZ], intensity


def assemble(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, intensity: np.ndarray | None
) -> np.ndarray:
    """Stack columns into a float32 (N, 4) array; a missing intensity is 0."""
    points = np.empty((len(x), 4), dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        points[:, 0] = x
        points[:, 1] = y
        points[:, 2] = z
        points[:, 3] = 0.0 if intensity is None else intensity
    return points
