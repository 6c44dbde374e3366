"""API service: the friction of every axle over REST, Server-Sent Events and a WebSocket.

Estimates and alarms arrive from the bus (or are handed to ``app.state.hub.ingest`` in
process); they are kept live in memory and written to the SQLite store, which survives
restarts. The API binds 127.0.0.1 unless told otherwise. OpenAPI at /docs.

Everything is read-only except acknowledging an alarm, which needs the bearer token of the
configuration (``--token-file`` or ``ADHESION_API_TOKEN``); without a configured token no
request may change anything.
"""

from __future__ import annotations

import asyncio
import math
import os
import pathlib
import secrets
import threading
import time
from collections import deque
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Path, Query, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.sse import EventSourceResponse, ServerSentEvent
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from services import bus
from services.store import Store

STALE_AFTER = 1.0  # s without a new estimate: the axle is stale
CURVE_POINTS = 3000
GAP_AFTER = 0.25  # s between consecutive stored estimates that is reported as a gap
TOKEN_ENV = "ADHESION_API_TOKEN"
BEARER = HTTPBearer(auto_error=False)
STATIC = pathlib.Path(__file__).with_name("static")  # fastapi.Path is the path parameter


@dataclass
class ApiSettings:
    db: str = "out/adhesion.sqlite"
    connect: list[str] = field(default_factory=list)  # zenoh endpoints; empty: no bus
    host: str = "127.0.0.1"
    port: int = 8000
    flush_period: float = 0.1  # s between store commits
    token: str | None = None  # bearer token for the endpoints that change state; None: they refuse
    zenoh_config: str | None = None  # a zenoh JSON5 file (TLS, user and password: docker/secure)
    rerun_url: str | None = None  # the Rerun web viewer, linked from the overview's tiles


class Hub:
    """Latest state per axle, recent curve points, the store writer and the live subscribers."""

    def __init__(self, store: Store, flush_period: float = 0.1):
        self.store = store
        self.latest: dict[tuple[str, str], dict] = {}
        self.received_at: dict[tuple[str, str], float] = {}
        self.points: dict[tuple[str, str], deque] = {}
        self.listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = set()
        self.malformed = 0
        self._pending: list[dict] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._writer = threading.Thread(target=self._write_loop, args=(flush_period,), daemon=True)
        self._writer.start()

    def ingest(self, kind: str, msg: dict) -> None:
        """An estimate or alarm message (decoded); thread-safe."""
        axle = (msg["vehicle"], msg["axle"])
        now = time.time()
        if kind == "estimate":
            with self._lock:
                self.latest[axle] = msg
                self.received_at[axle] = now
                self._pending.append(msg)
                if msg.get("creepage") is not None and msg.get("creep_force") is not None:
                    self.points.setdefault(axle, deque(maxlen=CURVE_POINTS)).append(
                        (msg["creepage"], msg["creep_force"], msg.get("omega_roller"))
                    )
        elif kind == "alarm":
            self.store.add_alarm(msg, now)
        elif kind == "event":
            self.store.add_event(msg, now)
        for loop, q in list(self.listeners):
            try:
                loop.call_soon_threadsafe(q.put_nowait, (kind, msg))
            except (RuntimeError, asyncio.QueueFull):
                pass

    def on_bus(self, sample) -> None:
        try:
            _, _, kind = bus.parse_key(str(sample.key_expr))
            if kind not in ("estimate", "alarm", "event"):
                return
            self.ingest(kind, bus.decode_message(sample.payload.to_bytes(), kind))
        except bus.CodecError:
            self.malformed += 1

    def flush(self) -> None:
        with self._lock:
            rows, self._pending = self._pending, []
        self.store.add_estimates(rows, time.time())

    def _write_loop(self, period: float) -> None:
        while not self._stop.wait(period):
            self.flush()

    def close(self) -> None:
        self._stop.set()
        self._writer.join(timeout=5)
        self.flush()


class Friction(BaseModel):
    vehicle: str
    axle: str
    t: float | None
    mu0: float | None
    mu0_std: float | None
    condition: str
    age_s: float
    stale: bool
    degraded: bool  # a sensor fault or no roller speed: the condition is withheld
    faults: list[str]
    torque_limit: float | None  # N m, the re-adhesion limit in force (None: no limit or no control)


class AxleSummary(BaseModel):
    vehicle: str
    axle: str
    condition: str
    mu0: float | None
    age_s: float | None
    stale: bool


class EstimateRow(BaseModel):
    t: float | None
    mu0: float | None
    mu0_std: float | None
    mu: float | None
    creepage: float | None
    creep_force: float | None
    t_e: float | None
    t_load: float | None
    omega_roller: float | None
    condition: str | None


class Gap(BaseModel):
    after: float  # s, the last estimate before the gap
    before: float  # s, the first estimate after it
    seconds: float


class History(BaseModel):
    vehicle: str
    axle: str
    estimates: list[EstimateRow]
    truncated: bool  # more rows matched than the limit returned: page on from the last t
    gaps: list[Gap]  # stretches without estimates (a service down, a source lost), never filled in


class Curve(BaseModel):
    vehicle: str
    axle: str
    points: list[tuple[float, float]]  # (creepage, creep force [N])
    mu0: float | None  # fitted to the points
    mu0_low: float | None
    mu0_high: float | None
    fitted: list[tuple[float, float]]  # the Polach curve of the fit


class Alarm(BaseModel):
    id: int
    vehicle: str
    axle: str
    t: float | None
    event: str
    condition: str
    received: float
    acknowledged: float | None  # Unix time of the acknowledgement
    acknowledged_note: str | None


class Acknowledgement(BaseModel):
    note: str = ""


class Event(BaseModel):
    vehicle: str
    axle: str
    t: float | None
    event: str  # sensor fault onset/clearance, reinitialised, covariance_restart, source_restart
    detail: str | None
    received: float


class Session(BaseModel):
    id: int
    vehicle: str
    started: float  # Unix time of its first stored estimate
    last: float  # Unix time of its last
    estimates: int
    axles: list[str]


class Health(BaseModel):
    status: str
    axles: int
    stored_estimates: int
    malformed_messages: int
    bus: bool


def create_app(settings: ApiSettings | None = None, rig=None) -> FastAPI:
    settings = settings or ApiSettings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = Store(settings.db)
        hub = Hub(store, settings.flush_period)
        app.state.hub = hub
        app.state.session = None
        if settings.connect or settings.zenoh_config:
            import zenoh

            from services.zsession import session_config

            session = await asyncio.to_thread(
                zenoh.open,
                session_config("client", connect=settings.connect or None, config_file=settings.zenoh_config),
            )
            app.state.session = session
            # the kinds it keeps, not adhesion/**: sample batches (MB/s on a train) never reach it
            app.state.subs = [session.declare_subscriber(f"adhesion/*/*/{kind}", hub.on_bus)
                              for kind in ("estimate", "alarm", "event")]  # fmt: skip
        try:
            yield
        finally:
            if app.state.session is not None:
                for sub in app.state.subs:
                    sub.undeclare()
                await asyncio.to_thread(app.state.session.close)
            hub.close()
            store.close()

    app = FastAPI(title="adhesion", summary="Wheel-rail adhesion of every axle, live", lifespan=lifespan)
    token = settings.token if settings.token is not None else os.environ.get(TOKEN_ENV) or None

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.exception_handler(StarletteHTTPException)
    async def not_found_page(request, exc: StarletteHTTPException):
        # a person with a browser gets a page; programs get FastAPI's JSON
        if exc.status_code == 404 and "text/html" in request.headers.get("accept", ""):
            from html import escape

            body = (f"<!doctype html><meta charset='utf-8'><title>Not found</title><h1>Not found</h1>"
                    f"<p>{escape(str(exc.detail))}</p><p><a href='/'>Back to the overview</a></p>")  # fmt: skip
            return HTMLResponse(body, status_code=404)
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=exc.headers)

    @app.get("/", include_in_schema=False)
    def overview() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/overview/config", include_in_schema=False)
    def overview_config() -> dict:
        return {"rerun_url": settings.rerun_url, "stale_after": STALE_AFTER}

    def authorised(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> None:
        challenge = {"WWW-Authenticate": "Bearer"}
        if token is None:
            raise HTTPException(401, "this API has no token configured: nothing may be changed", headers=challenge)
        if credentials is None or not secrets.compare_digest(credentials.credentials.encode(), token.encode()):
            raise HTTPException(401, "a valid bearer token is needed to change state", headers=challenge)

    def find(axle: str, vehicle: str | None) -> tuple[str, str]:
        hub: Hub = app.state.hub
        known = set(hub.latest) | set(hub.store.axles())
        matches = sorted(k for k in known if k[1] == axle and (vehicle is None or k[0] == vehicle))
        if not matches:
            raise HTTPException(404, f"no axle {axle!r}" + (f" on vehicle {vehicle!r}" if vehicle else ""))
        return matches[0]

    @app.get("/health", response_model=Health)
    def health() -> Health:
        hub: Hub = app.state.hub
        return Health(status="ok", axles=len(hub.latest), stored_estimates=hub.store.count(),
                      malformed_messages=hub.malformed, bus=app.state.session is not None)  # fmt: skip

    @app.get("/axles", response_model=list[AxleSummary])
    def axles() -> list[AxleSummary]:
        hub: Hub = app.state.hub
        now = time.time()
        out = []
        for key in sorted(set(hub.latest) | set(hub.store.axles())):
            msg = hub.latest.get(key)
            age = now - hub.received_at[key] if key in hub.received_at else None
            out.append(AxleSummary(vehicle=key[0], axle=key[1], condition=msg["condition"] if msg else "unknown",
                                   mu0=msg["mu0"] if msg else None, age_s=age,
                                   stale=age is None or age > STALE_AFTER))  # fmt: skip
        return out

    @app.get("/axles/{axle}/friction", response_model=Friction)
    def friction(axle: str, vehicle: str | None = None) -> Friction:
        key = find(axle, vehicle)
        hub: Hub = app.state.hub
        msg = hub.latest.get(key)
        if msg is None:
            raise HTTPException(404, f"axle {axle!r} has no estimate since the API started; see its history")
        age = time.time() - hub.received_at[key]
        stale = age > STALE_AFTER
        return Friction(vehicle=key[0], axle=key[1], t=msg["t"], mu0=msg["mu0"], mu0_std=msg["mu0_std"],
                        condition="unknown" if stale else msg["condition"], age_s=age, stale=stale,
                        degraded=bool(msg.get("degraded", False)), faults=list(msg.get("faults") or []),
                        torque_limit=msg.get("torque_limit"))  # fmt: skip

    @app.get("/axles/{axle}/history", response_model=History)
    def history(
        axle: str,
        vehicle: str | None = None,
        start: Annotated[float | None, Query(description="from this estimate time [s]")] = None,
        end: Annotated[float | None, Query(description="to this estimate time [s]")] = None,
        limit: Annotated[int, Query(ge=1, le=10_000, description="rows at most (page with start)")] = 1000,
    ) -> History:
        start = -math.inf if start is None else start
        end = math.inf if end is None else end
        if not start <= end:
            # shaped as FastAPI's own validation errors, as the OpenAPI document promises
            raise HTTPException(422, [{"type": "value_error", "loc": ["query", "end"],
                                       "msg": "end must not be before start", "input": str(end)}])  # fmt: skip
        key = find(axle, vehicle)
        rows, truncated = app.state.hub.store.history(key[0], key[1], start, end, limit)
        times = np.array([r["t"] for r in rows if r["t"] is not None], float)
        jumps = np.flatnonzero(np.diff(times) > GAP_AFTER)
        gaps = [Gap(after=times[j], before=times[j + 1], seconds=times[j + 1] - times[j]) for j in jumps]
        return History(vehicle=key[0], axle=key[1], estimates=[EstimateRow(**r) for r in rows], truncated=truncated,
                       gaps=gaps)  # fmt: skip

    @app.get("/axles/{axle}/curve", response_model=Curve)
    def curve(axle: str, vehicle: str | None = None) -> Curve:
        from adhesion.identify import fit_polach
        from adhesion.params import ParameterError, load_rig

        key = find(axle, vehicle)
        pts = list(app.state.hub.points.get(key, ()))
        the_rig = rig or load_rig()
        fit = None
        fitted: list[tuple[float, float]] = []
        if len(pts) >= 20:
            a = np.array([(p[0], p[1], p[2] if p[2] is not None else np.nan) for p in pts], float)
            speed = the_rig.geometry.roller_radius * a[:, 2]
            try:
                fit = fit_polach(a[:, 0], a[:, 1], speed, the_rig)
            except ParameterError:
                fit = None
            if fit is not None:
                from adhesion.contact import CreepModel

                v = float(np.nanmedian(speed))
                span = float(np.nanmax(np.abs(a[:, 0])))
                gg = np.linspace(-span, span, 101)
                ff = CreepModel(the_rig).force(gg, v, fit.mu0, fit.residual_ratio)
                fitted = [(float(x), float(y)) for x, y in zip(gg, ff, strict=True)]
        ok = fit is not None and fit.identifiable
        return Curve(vehicle=key[0], axle=key[1], points=[(float(p[0]), float(p[1])) for p in pts],
                     mu0=fit.mu0 if fit else None, mu0_low=fit.mu0_low if ok else None,
                     mu0_high=fit.mu0_high if ok else None, fitted=fitted)  # fmt: skip

    @app.get("/alarms", response_model=list[Alarm])
    def alarms(limit: Annotated[int, Query(ge=1, le=10_000)] = 100) -> list[Alarm]:
        return [Alarm(**a) for a in app.state.hub.store.alarms(limit)]

    @app.post(
        "/alarms/{alarm_id}/acknowledge",
        response_model=Alarm,
        dependencies=[Depends(authorised)],
        responses={401: {"description": "no or a wrong bearer token"}, 404: {"description": "no such alarm"}},
    )
    def acknowledge(alarm_id: Annotated[int, Path(ge=1, le=2**62)], body: Acknowledgement | None = None) -> Alarm:
        """Acknowledge an alarm (the one change this API allows; needs the configured bearer token)."""
        done = app.state.hub.store.acknowledge_alarm(alarm_id, time.time(), (body or Acknowledgement()).note[:500])
        if done is None:
            raise HTTPException(404, f"no alarm {alarm_id}")
        return Alarm(**done)

    @app.get("/sessions", response_model=list[Session])
    def sessions(limit: Annotated[int, Query(ge=1, le=10_000)] = 100) -> list[Session]:
        """Sessions in the store, newest first (a vehicle's estimates until it has been silent a while)."""
        app.state.hub.flush()
        return [Session(**s) for s in app.state.hub.store.sessions(limit)]

    @app.get(
        "/sessions/{session_id}/report",
        response_class=HTMLResponse,
        responses={404: {"description": "no such session"}},
    )
    def session_report(session_id: Annotated[int, Path(ge=1, le=2**62)]) -> HTMLResponse:
        """The session's report as one HTML page with its plots inside (as `adhesion report ID`)."""
        from adhesion.params import load_rig
        from services import report

        app.state.hub.flush()
        data = report.session_from_store(app.state.hub.store, session_id, rig or load_rig())
        if data is None:
            raise HTTPException(404, f"no session {session_id}")
        return HTMLResponse(report.render(data))

    @app.get("/events", response_model=list[Event])
    def events_list(limit: Annotated[int, Query(ge=1, le=10_000)] = 100) -> list[Event]:
        """Sensor faults, filter restarts and source restarts, newest first."""
        return [Event(**e) for e in app.state.hub.store.events(limit)]

    async def events():
        loop = asyncio.get_running_loop()
        q: asyncio.Queue = asyncio.Queue(maxsize=10_000)
        hub: Hub = app.state.hub
        hub.listeners.add((loop, q))
        try:
            while True:
                yield await q.get()
        finally:
            hub.listeners.discard((loop, q))

    @app.get("/stream", response_class=EventSourceResponse)
    async def stream():
        """Estimates and alarms as they arrive (Server-Sent Events: event 'estimate' or 'alarm')."""
        async for kind, msg in events():
            yield ServerSentEvent(data=msg, event=kind)

    @app.websocket("/ws")
    async def websocket(ws: WebSocket):
        await ws.accept()
        try:
            async for kind, msg in events():
                await ws.send_json({"event": kind, "data": msg})
        except WebSocketDisconnect:
            pass

    return app


def main(argv: list[str] | None = None) -> int:
    import argparse

    import uvicorn

    ap = argparse.ArgumentParser(prog="adhesion api", description=__doc__)
    ap.add_argument("--db", default="out/adhesion.sqlite")
    ap.add_argument("--connect", action="append", default=None, help="zenoh endpoint(s), default tcp/127.0.0.1:7447")
    ap.add_argument("--no-bus", action="store_true")
    ap.add_argument("--host", default="127.0.0.1", help="bind address (127.0.0.1 unless told otherwise)")
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (e.g. docker/secure/client.json5)")
    ap.add_argument("--rerun-url", help="the Rerun web viewer's address, linked from the overview page")
    ap.add_argument("--token-file", help=f"file holding the bearer token for changes (else ${TOKEN_ENV})")
    args = ap.parse_args(argv)
    from services.zsession import DEFAULT_ENDPOINT

    token = None
    if args.token_file:
        with open(args.token_file) as fh:
            token = fh.read().strip() or None
        if token is None:
            ap.error(f"--token-file {args.token_file}: the file is empty")
    connect = [] if args.no_bus else (args.connect or [DEFAULT_ENDPOINT])
    app = create_app(
        ApiSettings(
            db=args.db,
            connect=connect,
            host=args.host,
            port=args.port,
            token=token,
            zenoh_config=args.zenoh_config,
            rerun_url=args.rerun_url,
        )
    )
    uvicorn.run(app, host=args.host, port=args.port, timeout_graceful_shutdown=2, log_level="info")
    return 0
