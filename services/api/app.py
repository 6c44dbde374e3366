"""The API's app factory: the store and the bus at startup, the 404 page, the static files and
the routers (services.api.routes); no route does numerical work (that is adhesion's)."""

from __future__ import annotations

import asyncio
import os
import sqlite3
from contextlib import asynccontextmanager
from html import escape
from typing import cast

from fastapi import FastAPI
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from services import bus
from services.api.hub import Hub
from services.api.routes import ROUTERS
from services.api.routes.docs import ASSETS, ASSETS_URL
from services.api.routes.overview import STATIC
from services.api.security import SecurityMiddleware
from services.api.settings import TOKEN_ENV, ApiSettings
from services.store import open_store
from services.store.spool import spool_path_for

DESCRIPTION = """
The friction of every axle, as estimated from its traction motor's signals.

**Live streams** (not in the operations below, which OpenAPI cannot describe):

- `GET /stream`: Server-Sent Events, event `estimate`, `alarm` or `event`, data the message as on the bus.
- `WS /ws`: a WebSocket sending `{"event": "estimate" | "alarm" | "event", "data": {...}}`.

An **estimate** message is interval-first: `mu_used` and `mu_used_std` [-, the adhesion in use,
|F| / F_N, a fact while the wheel works]; `mu0_low` and `mu0_high` [-, mu0's published 2-sigma
interval; `mu0_low` never below what `mu_used` proves, `mu0_high` null where nothing bounds it
above]; `mu0` [-, the interval's geometric middle, null where either end is]; `log_mu0_std` [-, the
standard deviation of ln mu0]; `tested_low`, `tested_high` [-] and `tested_age` [s]: the last
interval narrow enough to name the contact, and how long ago. Beside them `t` [s, sample time],
`mu` and `mu_std` [-, the friction at the slip velocity], `creepage` [-], `creep_force` [N],
`t_e` and `t_load` [N m], `omega_roller` [rad/s], `condition` (what the interval admits: dry,
wet, low, very_low; a range at_least_wet, at_least_low, wet_or_low, low_or_very_low,
at_most_wet; unknown only without a measurement, with a sensor fault or an inconsistent model),
`certainty` (definite: one band; uncertain: a range; unknown), `inconsistent`, `degraded`,
`faults` and `torque_limit` [N m; null: none or no control]. Values that are not numbers are
`null`, never NaN.

A browser opening `/stream` or `/ws` from a page of another origin is refused (403); at most
`--max-streams` are served at once (503 past them).
"""
BUS_KINDS = ("estimate", "alarm", "event")  # what the API keeps: sample batches (MB/s on a train) never reach it
BUS_QUEUE = 65536  # messages of a kind queued for the hub's reader (20 s of 32 axles' estimates)


@asynccontextmanager
async def lifespan(app: FastAPI):
    settings: ApiSettings = app.state.settings
    store = open_store(settings.db)
    hub = app.state.hub = Hub(store, settings.flush_period, settings.stream_queue, spool_path_for(settings.db))
    app.state.session, app.state.subs = None, []
    if settings.connect or settings.zenoh_config:
        import zenoh
        from zenoh.handlers import FifoChannel

        from services.bus.sessions import session_config

        conf = session_config("client", connect=settings.connect or None, config_file=settings.zenoh_config)
        app.state.session = await asyncio.to_thread(zenoh.open, conf)
        app.state.subs = [
            app.state.session.declare_subscriber(f"adhesion/*/*/{kind}", FifoChannel(BUS_QUEUE)) for kind in BUS_KINDS
        ]
        hub.bus_key = settings.bus_key
        hub.listen(app.state.subs)
        hub.warn = _warner(app.state.session, settings.bus_key)
    try:
        yield
    finally:
        hub.stop_listening()
        for sub in app.state.subs:
            sub.undeclare()
        if app.state.session is not None:
            await asyncio.to_thread(app.state.session.close)
        hub.close()
        store.close()


def _warner(session, bus_key=None):
    """warn(vehicle, t, detail): a "low_adhesion_ahead" event on the vehicle's car key."""
    from services.bus.events import EventPublisher

    publishers: dict[str, EventPublisher] = {}

    def warn(vehicle: str, t: float, detail: str) -> None:
        if vehicle not in publishers:
            publishers[vehicle] = EventPublisher(session, vehicle, bus.CAR, bus_key)
        publishers[vehicle].put(t, "low_adhesion_ahead", detail)

    return warn


async def not_found_page(request, error: Exception):
    """A person with a browser gets a page; programs get FastAPI's JSON."""
    exc = cast(StarletteHTTPException, error)  # registered for StarletteHTTPException only
    if exc.status_code == 404 and "text/html" in request.headers.get("accept", ""):
        body = (
            f"<!doctype html><meta charset='utf-8'><title>Not found</title><h1>Not found</h1>"
            f"<p>{escape(str(exc.detail))}</p><p><a href='/'>Back to the overview</a></p>"
        )
        return HTMLResponse(body, status_code=404)
    return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=exc.headers)


async def store_unavailable(request, exc: Exception):
    """A read of the store while it cannot be read (locked, gone, reopening): 503, said in words;
    what it was asked to write waits in the spool."""
    return JSONResponse(
        {"detail": f"the store is not available now: {type(exc).__name__}: {exc}"},
        status_code=503,
        headers={"Retry-After": "5"},
    )


def create_app(settings: ApiSettings | None = None, rig=None) -> FastAPI:
    """The API over a store and (if configured) the bus; ``rig`` for the curve fit and reports."""
    app = FastAPI(
        title="adhesion",
        summary="Wheel-rail adhesion of every axle, live",
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )  # /docs from files of the project
    app.state.settings = settings = settings or ApiSettings()
    app.state.rig = rig
    app.state.token = settings.token if settings.token is not None else os.environ.get(TOKEN_ENV) or None
    app.add_exception_handler(StarletteHTTPException, not_found_page)
    app.add_exception_handler(sqlite3.Error, store_unavailable)
    app.add_middleware(
        SecurityMiddleware,
        allowed_hosts=tuple(settings.allowed_hosts),
        max_streams=settings.max_streams,
        streams=lambda: len(app.state.hub.listeners),
        allowed_origins=tuple(settings.allowed_origins),
    )
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.mount(ASSETS_URL, StaticFiles(directory=ASSETS), name="docs-static")
    for router in ROUTERS:
        app.include_router(router)
    return app
