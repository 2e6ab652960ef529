"""Error type of descriptor retrieval, evaluation and re-ranking."""

from __future__ import annotations

from vinelpr.errors import VinelprError

__all__ = ["RetrievalError"]


class RetrievalError(VinelprError):
    """Descriptors, positions, a search request or an evaluation input is malformed."""
