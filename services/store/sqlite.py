"""The API's persistent store: estimates and alarms in SQLite (WAL), surviving restarts.

A session is what a lab would call a run: the estimates of one vehicle until it has been
silent for ``session_gap`` seconds (of wall time). A restarted API continues the session it
was writing if the vehicle speaks again within the gap.

Writes are batched by the caller; every commit is durable before it returns, so what was
acknowledged is there after a crash. Reads are paged: a history query returns at most
``limit`` rows and says whether it was cut.
"""

from __future__ import annotations

import sqlite3
import threading
from contextlib import contextmanager
from pathlib import Path

# the interval of mu0 and the adhesion in use came with interval-first estimates; an older file's
# mu0_std column (a half-width, not a standard deviation) is kept but no longer written
INTERVAL_FIELDS = (
    "log_mu0_std",
    "mu0_low",
    "mu0_high",
    "mu_used",
    "mu_used_std",
    "tested_low",
    "tested_high",
    "tested_age",
)
ESTIMATE_FIELDS = ("t", "mu0", "mu", "creepage", "creep_force", "t_e", "t_load", "omega_roller", "condition",
                   "mu_std", "certainty", *INTERVAL_FIELDS)  # fmt: skip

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
CREATE TABLE IF NOT EXISTS sessions (
    id INTEGER PRIMARY KEY AUTOINCREMENT, vehicle TEXT NOT NULL, started REAL NOT NULL, last REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq INTEGER, received REAL NOT NULL,
    t REAL, event TEXT, detail TEXT
);
"""
# columns added after the first release: added to older files when they are opened
_ADDED_COLUMNS = {
    "alarms": (
        ("acknowledged", "REAL"),
        ("acknowledged_note", "TEXT"),
        ("certainty", "TEXT"),
        # a vehicle's: where on the line [m] and the friction found there
        ("position", "REAL"),
        ("mu_low", "REAL"),
        ("mu_high", "REAL"),
    ),
    "estimates": (
        ("session", "INTEGER"),
        ("mu_std", "REAL"),
        ("certainty", "TEXT"),
        *((name, "REAL") for name in INTERVAL_FIELDS),
    ),
}
SESSION_GAP = 600.0  # s of silence of a vehicle that ends its session
BUSY_TIMEOUT = 2.0  # s a write waits for a lock another process holds
SESSION_FIELDS = ("id", "vehicle", "started", "last", "estimates", "axles")
ALARM_FIELDS = ("id", "vehicle", "axle", "t", "event", "condition", "received", "acknowledged", "acknowledged_note",
                "certainty", "position", "mu_low", "mu_high")  # fmt: skip


class StoreUnavailable(sqlite3.OperationalError):
    """The database cannot be opened read-write now (read-only, vanished, its disk gone); the
    caller keeps what it wanted written, and the store tries again at the next call to reopen."""


class Store:
    def __init__(self, path: str | Path, session_gap: float = SESSION_GAP):
        self.path = str(path)
        self.session_gap = session_gap
        self._lock = threading.Lock()
        self._db: sqlite3.Connection | None = None
        self._open: dict = {}
        self._inode: tuple[int, int] | None = None
        self.open_error: str | None = None  # why the database is not open read-write now
        try:
            self._connect()
        except sqlite3.Error as exc:  # the API starts all the same; its writer keeps the rows and retries
            self.open_error = f"{type(exc).__name__}: {exc}"

    def _connect(self) -> None:
        """Open the file read-write (never silently read-only), with its schema and migrations."""
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        # another process holding the file waits this long before an error (then the writer retries)
        db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=BUSY_TIMEOUT)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=FULL")
            db.executescript(_SCHEMA)
            for table, cols in _ADDED_COLUMNS.items():
                have = {r[1] for r in db.execute(f"PRAGMA table_info({table})")}
                for name, typ in cols:
                    if name not in have:
                        db.execute(f"ALTER TABLE {table} ADD COLUMN {name} {typ}")
            db.execute("CREATE INDEX IF NOT EXISTS estimates_session ON estimates (session, axle, t)")
            # SQLite opens a write-protected file read-only without a word: a write to the header says
            version = db.execute("PRAGMA user_version").fetchone()[0]
            db.execute(f"PRAGMA user_version = {int(version)}")
        except BaseException:
            db.close()
            raise
        self._db = db
        self._inode = self._file_identity()
        self._load_open_sessions()

    def _file_identity(self) -> tuple[int, int] | None:
        try:
            st = Path(self.path).stat()
        except OSError:
            return None
        return st.st_dev, st.st_ino

    def replaced(self) -> bool:
        """True if the file under the open connection was deleted or replaced (its writes would go
        nowhere anyone reads)."""
        return self.path != ":memory:" and self._db is not None and self._file_identity() != self._inode

    def reopen(self) -> bool:
        """Close and open again, read-write: after the file was made read-only, replaced or deleted
        under the store. True if it is open read-write now."""
        with self._lock:
            old, self._db = self._db, None
            if old is not None:
                try:
                    old.close()
                except sqlite3.Error:
                    pass
            try:
                self._connect()
            except sqlite3.Error as exc:
                self.open_error = f"{type(exc).__name__}: {exc}"
                return False
            self.open_error = None
            return True

    def _load_open_sessions(self) -> None:
        # the open session of each vehicle: (id, last received)
        self._open = {
            v: (i, last)
            for i, v, last in self._x(
                "SELECT id, vehicle, last FROM sessions WHERE id IN (SELECT MAX(id) FROM sessions GROUP BY vehicle)"
            )
        }

    def _session_of(self, vehicle: str, received: float) -> int:
        """The session an estimate of ``vehicle`` received now belongs to (opening one if due)."""
        sid, last = self._open.get(vehicle, (None, -1e300))
        if sid is None or received - last > self.session_gap:
            sid = self._insert_session(vehicle, received)
        else:
            self._x("UPDATE sessions SET last = ? WHERE id = ?", (received, sid))
        self._open[vehicle] = (sid, received)
        return sid

    # --- what differs between the SQL dialects (services.store.postgres overrides these) ---------

    def _x(self, sql: str, params: tuple = ()):
        if self._db is None:
            raise StoreUnavailable(f"{self.path}: not open read-write ({self.open_error})")
        return self._db.execute(sql, params)

    def _many(self, sql: str, rows: list[tuple]) -> None:
        if self._db is None:
            raise StoreUnavailable(f"{self.path}: not open read-write ({self.open_error})")
        self._db.executemany(sql, rows)

    def _insert_session(self, vehicle: str, received: float) -> int:
        return self._x(
            "INSERT INTO sessions (vehicle, started, last) VALUES (?, ?, ?)", (vehicle, received, received)
        ).lastrowid

    _BEGIN = "BEGIN IMMEDIATE"
    _AXLE_LIST = "GROUP_CONCAT(DISTINCT e.axle)"
    _ERRORS: tuple[type[BaseException], ...] = (sqlite3.Error,)

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()

    def add_estimates(self, rows: list[dict], received: float) -> None:
        if not rows:
            return
        names = ("vehicle", "axle", "seq", "received", *ESTIMATE_FIELDS, "session")
        with self._lock, self._transaction():
            sessions = {v: self._session_of(v, received) for v in {r["vehicle"] for r in rows}}
            values = [(r["vehicle"], r["axle"], r.get("seq"), received, *(r.get(f) for f in ESTIMATE_FIELDS),
                       sessions[r["vehicle"]]) for r in rows]  # fmt: skip
            self._many(f"INSERT INTO estimates ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})", values)

    @contextmanager
    def _transaction(self):
        """BEGIN ... COMMIT, or ROLLBACK on any error (the open sessions as they were) and re-raise:
        the caller keeps what it wanted written and tries again."""
        open_before = dict(self._open)
        self._x(self._BEGIN)
        try:
            yield
            self._x("COMMIT")
        except BaseException:
            self._open = open_before
            try:
                self._x("ROLLBACK")
            except self._ERRORS:
                pass  # no transaction left to roll back (the database ended it itself)
            raise

    def _sessions(self, where: str, params: tuple) -> list[dict]:
        with self._lock:
            rows = self._x(
                f"SELECT s.id, s.vehicle, s.started, s.last, COUNT(e.received), {self._AXLE_LIST}"
                f" FROM sessions s LEFT JOIN estimates e ON e.session = s.id {where}",
                params,
            ).fetchall()
        out = []
        for r in rows:
            d = dict(zip(SESSION_FIELDS, r, strict=True))
            d["axles"] = sorted(d["axles"].split(",")) if d["axles"] else []
            out.append(d)
        return out

    def sessions(self, limit: int = 100) -> list[dict]:
        """Sessions, newest first, with their estimate counts and axles."""
        return self._sessions("GROUP BY s.id ORDER BY s.id DESC LIMIT ?", (limit,))

    def session(self, session_id: int) -> dict | None:
        """One session as :meth:`sessions` lists it; None if there is no such session."""
        found = self._sessions("WHERE s.id = ? GROUP BY s.id", (session_id,))
        return found[0] if found else None

    def session_estimates(self, session_id: int, axle: str, limit: int = 2_000_000) -> list[tuple]:
        """(ESTIMATE_FIELDS...) rows of one axle of a session, in time order."""
        with self._lock:
            return self._x(
                f"SELECT {', '.join(ESTIMATE_FIELDS)} FROM estimates WHERE session = ? AND axle = ? ORDER BY t LIMIT ?",
                (session_id, axle, limit),
            ).fetchall()

    def between(self, table: str, vehicle: str, start: float, end: float) -> list[dict]:
        """Alarms or events of a vehicle received in [start, end], oldest first."""
        fields = {
            "alarms": ("axle", "t", "event", "condition", "received"),
            "events": ("axle", "t", "event", "detail", "received"),
        }[table]
        with self._lock:
            cur = self._x(
                f"SELECT {', '.join(fields)} FROM {table} WHERE vehicle = ? AND received >= ? AND received <= ?"
                " ORDER BY received, rowid",
                (vehicle, start, end),
            )
            return [dict(zip(fields, r, strict=True)) for r in cur.fetchall()]

    def add_alarm(self, a: dict, received: float) -> None:
        with self._lock, self._transaction():
            self._x(
                "INSERT INTO alarms (vehicle, axle, seq, received, t, event, condition, certainty, position, mu_low,"
                " mu_high) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    a["vehicle"],
                    a["axle"],
                    a.get("seq"),
                    received,
                    a.get("t"),
                    a.get("event"),
                    a.get("condition"),
                    a.get("certainty"),
                    a.get("position"),
                    a.get("mu_low"),
                    a.get("mu_high"),
                ),
            )

    def acknowledge_alarm(self, alarm_id: int, when: float, note: str) -> dict | None:
        """Mark an alarm acknowledged; the alarm as now stored, None if there is no such alarm."""
        with self._lock:
            cur = self._x(
                "UPDATE alarms SET acknowledged = ?, acknowledged_note = ? WHERE rowid = ?", (when, note, alarm_id)
            )
            if cur.rowcount == 0:
                return None
            row = self._x(
                f"SELECT rowid, {', '.join(ALARM_FIELDS[1:])} FROM alarms WHERE rowid = ?", (alarm_id,)
            ).fetchone()
        return dict(zip(ALARM_FIELDS, row, strict=True))

    def add_event(self, e: dict, received: float) -> None:
        with self._lock, self._transaction():
            self._x(
                "INSERT INTO events (vehicle, axle, seq, received, t, event, detail) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (e["vehicle"], e["axle"], e.get("seq"), received, e.get("t"), e.get("event"), e.get("detail")),
            )

    def events(self, limit: int) -> list[dict]:
        names = ("vehicle", "axle", "t", "event", "detail", "received")
        with self._lock:
            cur = self._x(f"SELECT {', '.join(names)} FROM events ORDER BY received DESC, rowid DESC LIMIT ?", (limit,))
            return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]

    def history(
        self, vehicle: str, axle: str, start: float, end: float, limit: int, session: int | None = None
    ) -> tuple[list[dict], bool]:
        """An axle's estimates from start to end [s], of one session if given (a restarted source's
        times start again, so only within a session are they one timeline)."""
        where, params = "", tuple[int, ...]()
        if session is not None:
            where, params = " AND session = ?", (session,)
        with self._lock:
            cur = self._x(
                f"SELECT {', '.join(ESTIMATE_FIELDS)} FROM estimates"
                f" WHERE vehicle = ? AND axle = ? AND t >= ? AND t <= ?{where} ORDER BY t LIMIT ?",
                (vehicle, axle, start, end, *params, limit + 1),
            )
            rows = [dict(zip(ESTIMATE_FIELDS, r, strict=True)) for r in cur.fetchall()]
        return rows[:limit], len(rows) > limit

    def alarms(self, limit: int) -> list[dict]:
        with self._lock:
            cur = self._x(
                f"SELECT rowid, {', '.join(ALARM_FIELDS[1:])} FROM alarms ORDER BY received DESC, rowid DESC LIMIT ?",
                (limit,),
            )
            return [dict(zip(ALARM_FIELDS, r, strict=True)) for r in cur.fetchall()]

    def placed_alarms(self, limit: int = 100_000) -> list[dict]:
        """Alarms that carry a place on the line (a vehicle's), oldest first: the map's material."""
        with self._lock:
            cur = self._x(
                f"SELECT rowid, {', '.join(ALARM_FIELDS[1:])} FROM alarms WHERE position IS NOT NULL"
                " ORDER BY received, rowid LIMIT ?",
                (limit,),
            )
            return [dict(zip(ALARM_FIELDS, r, strict=True)) for r in cur.fetchall()]

    def axles(self) -> list[tuple[str, str]]:
        with self._lock:
            return [tuple(r) for r in self._x("SELECT DISTINCT vehicle, axle FROM estimates ORDER BY 1, 2")]

    def count(self) -> int:
        with self._lock:
            return int(self._x("SELECT COUNT(*) FROM estimates").fetchone()[0])
