"""Error type of the sparse engine."""

from __future__ import annotations

from vinelpr.errors import VinelprError


class SparseTensorError(VinelprError):
    """A sparse tensor, its coordinates or a layer's input is malformed or inconsistent."""
