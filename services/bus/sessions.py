"""Zenoh sessions for the services: embedded defaults on loopback, or a configuration file.

Multicast and gossip scouting are off: a service connects to the endpoints it is given (a
router on this machine by default), so nothing is discovered or exposed by accident.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


def free_port() -> int:
    """An ephemeral TCP port on 127.0.0.1 that was free a moment ago (for tests and `up`)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session_config(
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | Path | None = None,
) -> zenoh.Config:
    """A session's configuration: from a Zenoh JSON5 file if given, else from the arguments."""
    if mode not in ("client", "peer", "router"):
        raise ValueError(f"zenoh mode {mode!r}: expected client, peer or router")
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        # no shared memory between the processes of a host: zenoh (1.10) puts every message over
        # 3 KB (a sample batch) in a shared pool by default, and takes a buffer back from a
        # receiver that stops confirming it (its watchdog), so an estimator stalled for a while
        # read a batch of zeros: refused by its codec, but a buffer reused for another axle's
        # batch would pass. Over loopback TCP a batch costs a copy, and is the bytes sent
        conf.insert_json5("transport/shared_memory/enabled", "false")
        if mode != "router" and not connect:
            connect = [DEFAULT_ENDPOINT]
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def open_router(endpoint: str = DEFAULT_ENDPOINT) -> zenoh.Session:
    """An in-process router listening on one endpoint (loopback by default)."""
    return zenoh.open(session_config("router", listen=[endpoint]))


def reliable_publisher(session: zenoh.Session, key: str):
    """A publisher that blocks under congestion rather than dropping (samples and commands)."""
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
    )


class Outbox:
    """Stands in for a session's publishers and holds what they put until `flush`, which puts it
    all back to back, in the order it was put.

    A put on an idle link costs its thread about 19 us (zenoh wakes its writer and the message
    goes out alone); puts back to back share the wake-up and the write, about 2 us each
    (`benchmarks/bench_puts.py`). An estimator serving many axles holds a pass's messages and
    puts them together; `due` says when the oldest has waited `hold` s, so none is held longer
    than that and one axle's filter call. The router and the subscribers then take them in
    bursts too: at 16 axles the API and the router took 0.1 core less.
    """

    def __init__(self, session: zenoh.Session, hold: float = 0.002):
        self.session = session
        self.hold = hold
        self._held: list[tuple[object, object, object]] = []
        self._since = 0.0  # monotonic time of the oldest held message

    def declare_publisher(self, key: str, **options) -> _HeldPublisher:
        return _HeldPublisher(self, self.session.declare_publisher(key, **options))

    def _hold(self, publisher, payload, attachment) -> None:
        if not self._held:
            self._since = time.monotonic()
        self._held.append((publisher, payload, attachment))

    def __len__(self) -> int:
        return len(self._held)

    def due(self) -> bool:
        return bool(self._held) and time.monotonic() - self._since >= self.hold

    def flush(self) -> None:
        held, self._held = self._held, []
        for publisher, payload, attachment in held:
            publisher.put(payload, attachment=attachment)


class _HeldPublisher:
    def __init__(self, outbox: Outbox, publisher):
        self._outbox, self._publisher = outbox, publisher

    def put(self, payload, attachment=None) -> None:
        self._outbox._hold(self._publisher, payload, attachment)

    def undeclare(self) -> None:
        self._outbox.flush()  # what it holds goes out first
        self._publisher.undeclare()
