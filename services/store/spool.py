"""What the store could not take yet, on disk beside it until it can: so that a store made
read-only, full or gone for a while, and an API restarted meanwhile, lose nothing accepted.

One JSON line per item, ``[kind, body, received]``: kind ``estimates`` (body a list of estimate
rows, one transaction), ``alarm`` or ``event`` (body the message); received the Unix time it was
taken in. The file is rewritten whole (a temporary file renamed over it) and fsync'ed, so a
crash leaves the old spool or the new one, never half of either. Bounded in bytes: past
``max_bytes`` new items are given up and counted.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

SPOOL_BYTES = 256 * 1024 * 1024  # about 10 hours of one axle's estimates at 100 Hz


class Spool:
    def __init__(self, path: str | Path | None, max_bytes: int = SPOOL_BYTES):
        self.path = Path(path) if path else None
        self.max_bytes = max_bytes
        self.dropped_items = 0  # items given up: the spool full
        self.error: str | None = None  # why the last write failed (the caller then keeps the items)
        self._bytes = self.path.stat().st_size if self.path is not None and self.path.exists() else 0
        # estimate rows waiting in it (a spool left by an earlier run: counted once, now)
        self.rows = sum(len(b) for k, b, _ in self.take() if k == "estimates") if self._bytes else 0

    def __bool__(self) -> bool:
        return self._bytes > 0

    @property
    def size(self) -> int:
        return self._bytes

    def take(self) -> list[tuple[str, Any, float]]:
        """Every item waiting, oldest first; a torn or unreadable line is skipped."""
        if self.path is None or not self._bytes:
            return []
        try:
            text = self.path.read_text()
        except OSError as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            return []
        self.error = None
        items = []
        for line in text.splitlines():
            try:
                kind, body, received = json.loads(line)
            except (ValueError, TypeError):
                continue
            if kind in ("estimates", "alarm", "event") and isinstance(received, (int, float)):
                items.append((kind, body, float(received)))
        return items

    def replace(self, items: list[tuple[str, Any, float]]) -> bool:
        """Make the spool exactly ``items`` (fewer, newest given up and counted, if they would not
        fit); False if it cannot be written (no path, a read-only or full disk)."""
        if self.path is None:
            return False
        lines, size, rows = [], 0, 0
        for i, item in enumerate(items):
            line = json.dumps(item, separators=(",", ":")) + "\n"
            if size + len(line) > self.max_bytes:
                self.dropped_items += len(items) - i
                break
            lines.append(line)
            size += len(line)
            rows += len(item[1]) if item[0] == "estimates" else 0
        try:
            if not lines:
                self.path.unlink(missing_ok=True)
            else:
                tmp = self.path.with_name(self.path.name + ".tmp")
                with open(tmp, "w") as fh:
                    fh.writelines(lines)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, self.path)
        except OSError as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            return False
        self._bytes, self.rows, self.error = size, rows, None
        return True

    def clear(self) -> bool:
        return self.replace([])


def spool_path_for(db: str) -> str | None:
    """The spool beside an SQLite file (``<db>.spool``); a server's store (a URL) and an in-memory
    one spool in memory only."""
    if db == ":memory:" or "://" in db:
        return None
    return f"{db}.spool"
