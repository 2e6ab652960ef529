"""Open ROS 1 and ROS 2 bags through ``rosbags``' AnyReader, with clear errors.

Accepted inputs: ROS 1 ``.bag`` files (several are read as one recording) or
ROS 2 bag folders holding ``metadata.yaml`` and their sqlite3 (``.db3``) or
MCAP storage files; a ``.db3``/``.mcap``/``metadata.yaml`` path inside such
a folder stands for the folder.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from vinelpr.errors import BagImportError

from .livox import register_livox_types

BagPaths = str | os.PathLike[str] | Sequence[str | os.PathLike[str]]

_ROS2_STORAGE_SUFFIXES = (".db3", ".mcap")


def _storage_errors() -> tuple[type[BaseException], ...]:
    """Errors of the storage libraries under rosbags (sqlite3 / apsw) for a damaged file."""
    import sqlite3

    errors: list[type[BaseException]] = [sqlite3.DatabaseError]
    try:
        import apsw
    except ImportError:  # rosbags falls back to the standard library
        pass
    else:
        errors.append(apsw.Error)
    return tuple(errors)


#: Exceptions that mean "the bag file is damaged" rather than a bug.
STORAGE_ERRORS = _storage_errors()


def resolve_bag_paths(bag_paths: BagPaths) -> list[Path]:
    """Check the inputs and return the bag paths to hand to AnyReader.

    Raises :class:`~vinelpr.errors.BagImportError` for a missing path, a path
    that is no bag, or a mix of ROS 1 and ROS 2 bags.
    """
    if isinstance(bag_paths, (str, os.PathLike)):
        bag_paths = [bag_paths]
    paths: list[Path] = []
    for item in bag_paths:
        path = Path(item)
        if not path.exists():
            raise BagImportError(f"bag not found: {path}")
        if path.is_file() and path.suffix != ".bag":
            if path.name == "metadata.yaml" or path.suffix in _ROS2_STORAGE_SUFFIXES:
                if not (path.parent / "metadata.yaml").is_file():
                    raise BagImportError(
                        f"{path}: ROS 2 storage file without a metadata.yaml beside it; "
                        "pass the bag folder that rosbag2 recorded"
                    )
                path = path.parent
            else:
                raise BagImportError(
                    f"{path}: not a ROS bag (expected a ROS 1 .bag file or a ROS 2 bag folder)"
                )
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            raise BagImportError(f"{path}: folder without metadata.yaml, not a ROS 2 bag")
        if path not in paths:
            paths.append(path)
    if not paths:
        raise BagImportError("no bag given")
    kinds = {path.suffix == ".bag" for path in paths}
    if len(kinds) > 1:
        raise BagImportError(
            "cannot read ROS 1 and ROS 2 bags together: " + ", ".join(str(path) for path in paths)
        )
    return paths


def is_ros2(paths: Sequence[Path]) -> bool:
    """True when the resolved bag paths are ROS 2 bag folders."""
    return any(path.suffix != ".bag" for path in paths)


@contextlib.contextmanager
def open_bags(bag_paths: BagPaths) -> Iterator[Any]:
    """Open bags as one ``rosbags.highlevel.AnyReader`` (context manager).

    Bags without embedded message definitions (ROS 2 Humble sqlite3) are read
    with the ROS 2 Humble types plus the Livox CustomMsg types.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, TypesysError, get_typestore

    paths = resolve_bag_paths(bag_paths)
    default = get_typestore(Stores.ROS2_HUMBLE if is_ros2(paths) else Stores.ROS1_NOETIC)
    register_livox_types(default)
    names = ", ".join(str(path) for path in paths)
    try:
        reader = AnyReader(paths, default_typestore=default)
        reader.open()
    except KeyError as err:
        # rosbag2 writes encoding 'unknown' for types whose package was not sourced.
        raise BagImportError(
            f"cannot read bag {names}: it stores a message definition with encoding {err} "
            "that rosbags cannot parse (recorded without the message package sourced?)"
        ) from err
    except (AnyReaderError, TypesysError, OSError, ValueError, *STORAGE_ERRORS) as err:
        raise BagImportError(f"cannot read bag {names}: {err} (truncated or corrupt?)") from err
    try:
        _add_missing_types(reader, default)
        yield reader
    finally:
        reader.close()


def _add_missing_types(reader: Any, default: Any) -> None:
    """Give the reader the default definitions of types its bag did not embed.

    AnyReader ignores the default typestore as soon as one connection carries a
    definition, so a bag that embeds only some of them would fail to decode the
    others.
    """
    store = reader.typestore
    if all(conn.msgtype in store.fielddefs for conn in reader.connections):
        return
    store.register(
        {name: fields for name, fields in default.fielddefs.items() if name not in store.fielddefs}
    )
