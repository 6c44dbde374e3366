"""The API's settings, with their defaults written once (services.options)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from services.options import DEFAULT_API_PORT, DEFAULT_DB, LOOPBACK

if TYPE_CHECKING:
    from services.bus.auth import BusKey

STALE_AFTER = 1.0  # s without a new estimate: the axle is stale
GAP_AFTER = 0.25  # s between consecutive stored estimates that is reported as a gap
TOKEN_ENV = "ADHESION_API_TOKEN"


@dataclass
class ApiSettings:
    db: str = DEFAULT_DB
    connect: list[str] = field(default_factory=list)  # zenoh endpoints; empty: no bus
    host: str = LOOPBACK
    port: int = DEFAULT_API_PORT
    flush_period: float = 0.1  # s between store commits
    token: str | None = None  # bearer token for the endpoints that change state; None: they refuse
    zenoh_config: str | None = None  # a zenoh JSON5 file (TLS, user and password: docker/secure)
    rerun_url: str | None = None  # the Rerun web viewer, linked from the overview's tiles
    allowed_hosts: list[str] = field(default_factory=list)  # Host names beside loopback's this API answers to
    allowed_origins: list[str] = field(default_factory=list)  # page origins (or "null") served a live stream
    max_streams: int = 64  # concurrent SSE and WebSocket streams; past them 503
    stream_queue: int = 2000  # messages a stream's client may fall behind before its stream is ended
    # the run's key (services.bus.auth.BusKey): a bus message without its tag is neither stored nor
    # shown, and the API's own events are signed with it; None: the bus is taken unchecked
    bus_key: BusKey | None = None
