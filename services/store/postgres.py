"""The store on PostgreSQL: one schema that many APIs and a fleet view share.

The same tables and queries as the SQLite store (services.store.sqlite), in PostgreSQL's
dialect: ``rowid`` an identity column, estimates indexed by BRIN on the time they were received
(a fleet's history is appended in time order, so the index is a few pages for millions of
rows) beside the B-trees by axle and time and by session. Sessions are kept per vehicle by
whichever API writes its estimates.

>>> store = open_store("postgresql://user@host/adhesion")   # or a file path: SQLite
"""

from __future__ import annotations

import threading
from typing import Any, cast

from services.store.sqlite import SESSION_GAP, Store

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id BIGSERIAL PRIMARY KEY, vehicle TEXT NOT NULL, started DOUBLE PRECISION NOT NULL,
    last DOUBLE PRECISION NOT NULL
);
CREATE TABLE IF NOT EXISTS estimates (
    rowid BIGSERIAL PRIMARY KEY, vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq BIGINT,
    received DOUBLE PRECISION NOT NULL, t DOUBLE PRECISION, mu0 DOUBLE PRECISION, mu0_std DOUBLE PRECISION,
    mu DOUBLE PRECISION, creepage DOUBLE PRECISION, creep_force DOUBLE PRECISION, t_e DOUBLE PRECISION,
    t_load DOUBLE PRECISION, omega_roller DOUBLE PRECISION, condition TEXT, session BIGINT,
    mu_std DOUBLE PRECISION, certainty TEXT
);
CREATE INDEX IF NOT EXISTS estimates_axle_t ON estimates (vehicle, axle, t);
CREATE INDEX IF NOT EXISTS estimates_session ON estimates (session, axle, t);
CREATE INDEX IF NOT EXISTS estimates_received ON estimates USING brin (received);
CREATE TABLE IF NOT EXISTS alarms (
    rowid BIGSERIAL PRIMARY KEY, vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq BIGINT,
    received DOUBLE PRECISION NOT NULL, t DOUBLE PRECISION, event TEXT, condition TEXT,
    acknowledged DOUBLE PRECISION, acknowledged_note TEXT, certainty TEXT
);
ALTER TABLE alarms ADD COLUMN IF NOT EXISTS position DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS log_mu0_std DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS mu0_low DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS mu0_high DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS mu_used DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS mu_used_std DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS tested_low DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS tested_high DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN IF NOT EXISTS tested_age DOUBLE PRECISION;
ALTER TABLE alarms ADD COLUMN IF NOT EXISTS mu_low DOUBLE PRECISION;
ALTER TABLE alarms ADD COLUMN IF NOT EXISTS mu_high DOUBLE PRECISION;
CREATE TABLE IF NOT EXISTS events (
    rowid BIGSERIAL PRIMARY KEY, vehicle TEXT NOT NULL, axle TEXT NOT NULL, seq BIGINT,
    received DOUBLE PRECISION NOT NULL, t DOUBLE PRECISION, event TEXT, detail TEXT
);
CREATE INDEX IF NOT EXISTS events_received ON events USING brin (received);
"""


def is_postgres_url(db: str) -> bool:
    return str(db).startswith(("postgresql://", "postgres://"))


def open_store(db: str, session_gap: float = SESSION_GAP) -> Store:
    """The store a ``--db`` names: a PostgreSQL URL, else an SQLite file."""
    return PostgresStore(db, session_gap) if is_postgres_url(db) else Store(db, session_gap)


class PostgresStore(Store):
    """Store on a PostgreSQL server (psycopg 3), the connection in autocommit with explicit
    transactions around every write, as the SQLite store has them."""

    _BEGIN = "BEGIN"
    _AXLE_LIST = "string_agg(DISTINCT e.axle, ',')"

    def __init__(self, url: str, session_gap: float = SESSION_GAP):
        import psycopg

        self.path = _without_password(url)
        self.session_gap = session_gap
        self._ERRORS = (psycopg.Error,)
        self._pg = db = psycopg.connect(url, autocommit=True)
        self._db = cast(Any, db)  # the base class's handle: what it closes and commits
        with db.transaction():
            # one API at a time creates the schema: a lock of the transaction, released with it
            db.execute("SELECT pg_advisory_xact_lock(8270001)")
            for statement in filter(str.strip, _SCHEMA.split(";")):
                db.execute(statement)
        self._lock = threading.Lock()
        self._load_open_sessions()

    def replaced(self) -> bool:
        return False

    def reopen(self) -> bool:
        """A server's connection comes back by itself or not at all here: nothing to reopen."""
        return not self._pg.closed

    def _x(self, sql: str, params: tuple = ()):
        return self._pg.execute(sql.replace("?", "%s"), params)

    def _many(self, sql: str, rows: list[tuple]) -> None:
        with self._pg.cursor() as cur:
            cur.executemany(sql.replace("?", "%s"), rows)

    def _insert_session(self, vehicle: str, received: float) -> int:
        return self._x(
            "INSERT INTO sessions (vehicle, started, last) VALUES (?, ?, ?) RETURNING id", (vehicle, received, received)
        ).fetchone()[0]


def _without_password(url: str) -> str:
    """The URL as logs and reports may show it."""
    scheme, sep, rest = url.partition("://")
    creds, at, host = rest.rpartition("@")
    if not at or ":" not in creds:
        return url
    return f"{scheme}{sep}{creds.split(':', 1)[0]}:***@{host}"
