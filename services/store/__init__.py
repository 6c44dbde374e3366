"""The API's persistent store: estimates, alarms, events and sessions, in SQLite (WAL; one rig
or train, the default) or PostgreSQL (a fleet: many APIs and views on one history)."""

from services.store.postgres import PostgresStore, is_postgres_url, open_store
from services.store.sqlite import ESTIMATE_FIELDS, Store

__all__ = ["ESTIMATE_FIELDS", "PostgresStore", "Store", "is_postgres_url", "open_store"]
