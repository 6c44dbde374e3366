"""The API's persistent store (SQLite, WAL): estimates, alarms, events and sessions."""

from services.store.sqlite import ESTIMATE_FIELDS, Store

__all__ = ["ESTIMATE_FIELDS", "Store"]
