"""One router module per resource; to add an endpoint, add it to its resource's module (or a new
module listed here)."""

from services.api.routes import alarms, axles, docs, events, health, line, live, overview, sessions

ROUTERS = [overview.router, docs.router, health.router, axles.router, alarms.router, sessions.router, events.router,
           line.router, live.router]  # fmt: skip

__all__ = ["ROUTERS"]
