"""Refused input, counted by reason and logged at a bounded rate: a flood of bad messages must
not flood the log (one line per reason per period, with the count of those held back)."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter


class Refusals:
    """Counts of refused messages by reason, and their rate-limited log lines."""

    def __init__(self, log: logging.Logger, what: str, period: float = 5.0):
        self.log, self.what, self.period = log, what, period
        self.counts: Counter[str] = Counter()
        self._last_logged: dict[str, float] = {}
        self._held: Counter[str] = Counter()
        self._lock = threading.Lock()

    def __call__(self, reason: str, detail: str) -> None:
        """Count one refusal of ``reason`` (a short word) and log it unless one was lately."""
        now = time.monotonic()
        with self._lock:
            self.counts[reason] += 1
            if now - self._last_logged.get(reason, -float("inf")) < self.period:
                self._held[reason] += 1
                return
            self._last_logged[reason] = now
            held, self._held[reason] = self._held[reason], 0
        more = f" (and {held} more since the last line)" if held else ""
        self.log.warning("%s refused (%s): %s%s", self.what, reason, detail[:300], more)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())
