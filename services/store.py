"""The API's persistent store: estimates and alarms in SQLite (WAL), surviving restarts.

Writes are batched by the caller; every commit is durable before it returns, so what was
acknowledged is there after a crash. Reads are paged: a history query returns at most
``limit`` rows and says whether it was cut.
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

ESTIMATE_FIELDS = ("t", "mu0", "mu0_std", "mu", "creepage", "creep_force", "t_e", "t_load", "omega_roller", "condition")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS estimates (
    vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq INTEGER, received REAL NOT NULL,
    t REAL, mu0 REAL, mu0_std REAL, mu REAL, creepage REAL, creep_force REAL, t_e REAL, t_load REAL,
    omega_roller REAL, condition TEXT
);
CREATE INDEX IF NOT EXISTS estimates_axle_t ON estimates (vehicle, axle, t);
CREATE TABLE IF NOT EXISTS alarms (
    vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq INTEGER, received REAL NOT NULL,
    t REAL, event TEXT, condition TEXT
);
CREATE TABLE IF NOT EXISTS events (
    vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq INTEGER, received REAL NOT NULL,
    t REAL, event TEXT, detail TEXT
);
"""
# columns added after the first release: added to older files when they are opened
_ADDED_COLUMNS = {"alarms": (("acknowledged", "REAL"), ("acknowledged_note", "TEXT"))}
ALARM_FIELDS = ("id", "vehicle", "axle", "t", "event", "condition", "received", "acknowledged", "acknowledged_note")


class Store:
    def __init__(self, path: str | Path):
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)
        for table, cols in _ADDED_COLUMNS.items():
            have = {r[1] for r in self._db.execute(f"PRAGMA table_info({table})")}
            for name, typ in cols:
                if name not in have:
                    self._db.execute(f"ALTER TABLE {table} ADD COLUMN {name} {typ}")
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def add_estimates(self, rows: list[dict], received: float) -> None:
        if not rows:
            return
        values = [(r["vehicle"], r["axle"], r.get("seq"), received, *(r.get(f) for f in ESTIMATE_FIELDS)) for r in rows]
        with self._lock:
            self._db.execute("BEGIN")
            self._db.executemany(f"INSERT INTO estimates VALUES ({', '.join('?' * 14)})", values)
            self._db.execute("COMMIT")

    def add_alarm(self, a: dict, received: float) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO alarms (vehicle, axle, seq, received, t, event, condition) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (a["vehicle"], a["axle"], a.get("seq"), received, a.get("t"), a.get("event"), a.get("condition")),
            )

    def acknowledge_alarm(self, alarm_id: int, when: float, note: str) -> dict | None:
        """Mark an alarm acknowledged; the alarm as now stored, None if there is no such alarm."""
        with self._lock:
            cur = self._db.execute(
                "UPDATE alarms SET acknowledged = ?, acknowledged_note = ? WHERE rowid = ?", (when, note, alarm_id)
            )
            if cur.rowcount == 0:
                return None
            row = self._db.execute(f"SELECT rowid, {', '.join(ALARM_FIELDS[1:])} FROM alarms WHERE rowid = ?",
                                   (alarm_id,)).fetchone()  # fmt: skip
        return dict(zip(ALARM_FIELDS, row, strict=True))

    def add_event(self, e: dict, received: float) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO events VALUES (?, ?, ?, ?, ?, ?, ?)",
                (e["vehicle"], e["axle"], e.get("seq"), received, e.get("t"), e.get("event"), e.get("detail")),
            )

    def events(self, limit: int) -> list[dict]:
        names = ("vehicle", "axle", "t", "event", "detail", "received")
        with self._lock:
            cur = self._db.execute(
                f"SELECT {', '.join(names)} FROM events ORDER BY received DESC, rowid DESC LIMIT ?", (limit,)
            )
            return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]

    def history(self, vehicle: str, axle: str, start: float, end: float, limit: int) -> tuple[list[dict], bool]:
        with self._lock:
            cur = self._db.execute(
                f"SELECT {', '.join(ESTIMATE_FIELDS)} FROM estimates"
                " WHERE vehicle = ? AND axle = ? AND t >= ? AND t <= ? ORDER BY t LIMIT ?",
                (vehicle, axle, start, end, limit + 1),
            )
            rows = [dict(zip(ESTIMATE_FIELDS, r, strict=True)) for r in cur.fetchall()]
        return rows[:limit], len(rows) > limit

    def alarms(self, limit: int) -> list[dict]:
        with self._lock:
            cur = self._db.execute(
                f"SELECT rowid, {', '.join(ALARM_FIELDS[1:])} FROM alarms ORDER BY received DESC, rowid DESC LIMIT ?",
                (limit,),
            )
            return [dict(zip(ALARM_FIELDS, r, strict=True)) for r in cur.fetchall()]

    def axles(self) -> list[tuple[str, str]]:
        with self._lock:
            return [tuple(r) for r in self._db.execute("SELECT DISTINCT vehicle, axle FROM estimates ORDER BY 1, 2")]

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM estimates").fetchone()[0])
