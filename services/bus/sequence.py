"""Gaps, duplicates and reordering in a source's batch numbers."""

from __future__ import annotations


class SequenceTracker:
    """Counts gaps, duplicates and reordering in the sequence numbers of one source."""

    def __init__(self):
        self.last: int | None = None
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self.out_of_order = 0
        self._seen_recent: set[int] = set()

    def accept(self, sequence: int) -> bool:
        """Record a batch's number; False for a duplicate or a late batch (drop it)."""
        if sequence in self._seen_recent:
            self.duplicates += 1
            return False
        if self.last is not None and sequence < self.last:
            self.out_of_order += 1
            self.lost = max(0, self.lost - 1)  # it was counted as lost when its successor came
            self._remember(sequence)
            return False
        if self.last is not None and sequence > self.last + 1:
            self.lost += sequence - self.last - 1
        self.last = sequence
        self.received += 1
        self._remember(sequence)
        return True

    def _remember(self, sequence: int) -> None:
        self._seen_recent.add(sequence)
        if len(self._seen_recent) > 4096:
            floor = (self.last or 0) - 2048
            self._seen_recent = {s for s in self._seen_recent if s >= floor}
