"""LoadReport: what a dataset reader skipped, and why."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

# Reasons a reader skips something (keys of LoadReport.skipped).
UNPARSABLE_FOLDER = "folder name not recognised"
NON_INTEGER_SCAN = "scan file name is not an integer timestamp"
SCAN_WITHOUT_GPS = "scan without a GPS fix within the maximum time gap"
RUN_WITHOUT_GPS = "run without usable GPS"
INVALID_GPS_FIX = "GPS fix marked invalid"
SCAN_WITHOUT_POSE = "scan without a pose"
UNSUPPORTED_FILE = "file type not readable as a scan"
SCAN_IS_FOLDER = "scan path is a folder, not a file"

_EXAMPLES = 5


class DatasetWarning(UserWarning):
    """A dataset reader skipped data or lacks metadata (details in its LoadReport)."""


@dataclass
class LoadReport:
    """Counts of skipped items by reason, a few examples of each, and free-form notes."""

    root: str = ""
    layout: str = ""
    skipped: dict[str, int] = field(default_factory=dict)
    examples: dict[str, list[str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def skip(self, reason: str, item: str = "", count: int = 1) -> None:
        """Count ``count`` skipped items for ``reason``; keep ``item`` as an example."""
        if count <= 0:
            return
        self.skipped[reason] = self.skipped.get(reason, 0) + count
        examples = self.examples.setdefault(reason, [])
        if item and len(examples) < _EXAMPLES:
            examples.append(item)

    def note(self, message: str) -> None:
        """Record a message about the data (missing metadata, odd values)."""
        if message not in self.notes:
            self.notes.append(message)

    def count(self, reason: str) -> int:
        """How many items were skipped for ``reason``."""
        return self.skipped.get(reason, 0)

    @property
    def total_skipped(self) -> int:
        """Items skipped for any reason (runs and scans together)."""
        return sum(self.skipped.values())

    def merge(self, other: LoadReport) -> None:
        """Add the counts, examples and notes of ``other``."""
        for reason, count in other.skipped.items():
            self.skipped[reason] = self.skipped.get(reason, 0) + count
            examples = self.examples.setdefault(reason, [])
            for item in other.examples.get(reason, []):
                if len(examples) < _EXAMPLES:
                    examples.append(item)
        for message in other.notes:
            self.note(message)

    def lines(self) -> list[str]:
        """Human-readable lines: one per skip reason (with examples), then the notes."""
        out = []
        for reason, count in self.skipped.items():
            examples = self.examples.get(reason, [])
            more = ", ..." if count > len(examples) else ""
            suffix = f" (e.g. {', '.join(examples)}{more})" if examples else ""
            out.append(f"skipped {count}: {reason}{suffix}")
        out.extend(self.notes)
        return out

    def __str__(self) -> str:
        return "\n".join(self.lines()) or "nothing skipped"

    def warn(self, stacklevel: int = 3) -> None:
        """Emit one DatasetWarning per skip reason and note."""
        where = f"{self.root}: " if self.root else ""
        for line in self.lines():
            warnings.warn(f"{where}{line}", DatasetWarning, stacklevel=stacklevel)
