"""Error types raised by vinelpr.

Every error that bad input can cause is a subclass of :class:`VinelprError`, so a
caller (or the command line) can catch them all and print a one-line message.
They also subclass :class:`ValueError`, as they all describe a bad value.
"""

from __future__ import annotations


class VinelprError(ValueError):
    """Base class of every error vinelpr raises for bad input or bad files."""


class CloudFormatError(VinelprError):
    """A point-cloud file is missing, unreadable, truncated or malformed."""


class DatasetError(VinelprError):
    """A dataset folder does not follow a known layout or is inconsistent."""


class ConfigError(VinelprError):
    """A configuration file or override is invalid (unknown key, wrong type)."""


class GpsError(VinelprError):
    """GPS data is missing, malformed or cannot be converted."""


class BagImportError(VinelprError):
    """A ROS bag cannot be read or holds no usable messages."""


class CalibrationError(VinelprError):
    """An extrinsic calibration is missing or not a rigid transform."""


class BundleError(VinelprError):
    """A map bundle is missing, truncated, corrupt, of another format or version."""


class OutputError(VinelprError):
    """An output path cannot be written (a missing or read-only folder, a file in the way)."""


class LockError(VinelprError):
    """A folder or file is being written by another vinelpr process (or a stale lock is left)."""


class ChecksumError(VinelprError):
    """A file does not match the SHA-256 recorded beside it (corrupt or edited)."""


class NonFiniteError(VinelprError):
    """A loss, gradient, weight or descriptor is NaN or infinite (``row``: the first bad
    row of an array, when known)."""

    def __init__(self, message: str, row: int | None = None) -> None:
        super().__init__(message)
        self.row = row
