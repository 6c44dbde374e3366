"""Zenoh sessions for the services: embedded defaults on loopback, or a configuration file.

Multicast and gossip scouting are off: a service connects to the endpoints it is given (a
router on this machine by default), so nothing is discovered or exposed by accident.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

log = logging.getLogger("adhesion.bus")
DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
# bytes of a message at most, above the largest batch the sample codec admits (every column of
# the wire format at its most rows: 12.8 MB; tests/test_services_bus.py holds it) and far below zenoh's
# own 1 GiB: a larger message is dropped by zenoh as it arrives, before it is buffered or queued
# (a subscription's queue is bounded by count, so this bounds each of its entries)
MAX_MESSAGE_BYTES = 16 * 1024 * 1024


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
        conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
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


def reliable_publisher(session: zenoh.Session | Outbox, key: str, bus_key=None):
    """A publisher that blocks under congestion rather than dropping (samples and commands),
    signing with ``bus_key`` (services.bus.auth.BusKey) where one is given."""
    from services.bus.auth import signed_publisher

    return signed_publisher(
        session, key, bus_key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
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
        self._held: list[tuple[Any, bytes, bytes | None]] = []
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


class Inbox:
    """The samples of several subscriptions (zenoh FifoChannel handlers) for one thread, taken
    in the order each queue holds them, with a wait that sleeps until one comes.

    Polling empty queues costs the thread a wake-up at every look: an idle estimator looking
    every millisecond took 6 % of a core, and one that looked less often answered its next batch
    later. Here a thread per subscription blocks in its queue's own ``recv`` (which lets go of
    the interpreter), but only while the taker waits: it hands the one sample it got over and
    rings. While the taker is busy it takes with ``try_recv`` and the queue is its alone, so
    there is one hand-over per idle spell, not one per sample (a Python callback per sample on
    zenoh's threads cost a third more CPU), and the order of a queue is kept.
    """

    def __init__(self, subscriptions: list):
        self._subs = list(subscriptions)
        n = len(self._subs)
        self._bell = threading.Event()
        self._armed = [threading.Event() for _ in range(n)]  # the taker waits: look at the queue
        self._locks = [threading.Lock() for _ in range(n)]  # held by a waiter while in recv
        self._held: list = [None] * n  # the sample a waiter took: before the rest of its queue
        self._closed = False
        self._turn = 0
        self._waiters = [
            threading.Thread(target=self._wait_on, args=(i,), daemon=True, name=f"inbox-{i}") for i in range(n)
        ]
        for w in self._waiters:
            w.start()

    def _wait_on(self, i: int) -> None:
        handler, armed, lock = self._subs[i].handler, self._armed[i], self._locks[i]
        while True:
            armed.wait()
            armed.clear()
            if self._closed:
                return
            with lock:
                if self._held[i] is not None:
                    continue  # not taken yet: the taker comes for it first
                try:
                    sample = handler.recv()
                except Exception as exc:  # zenoh.ZError: the subscription was undeclared
                    if not self._closed:  # the taker still finds it at its looks (IDLE_WAIT)
                        log.warning("inbox: the waiter of %s ended: %s", self._subs[i].key_expr, exc)
                    return
                self._held[i] = sample
            self._bell.set()

    def _next(self, i: int):
        lock = self._locks[i]
        if not lock.acquire(blocking=False):
            return None  # its waiter is in recv: the queue was empty then, and what comes is rung
        try:
            sample = self._held[i]
            if sample is None:
                return self._subs[i].try_recv()
            self._held[i] = None
            return sample
        finally:
            lock.release()

    def take(self, limit: int) -> list:
        """What has queued, up to ``limit`` samples, the subscriptions in turn so that none
        starves the others."""
        taken: list = []
        empty = 0
        n = len(self._subs)
        while len(taken) < limit and empty < n:
            sample = self._next(self._turn)
            self._turn = (self._turn + 1) % n
            if sample is None:
                empty += 1
            else:
                empty = 0
                taken.append(sample)
        return taken

    def wait(self, timeout: float) -> None:
        """Sleep until a sample comes to one of the queues, or ``timeout`` s."""
        self._bell.clear()
        if any(s is not None for s in self._held):
            return  # rung before the clear
        for armed in self._armed:
            armed.set()
        self._bell.wait(timeout)

    def close(self) -> None:
        """Let the waiters go (before the subscriptions are undeclared, which ends a recv)."""
        self._closed = True
        for armed in self._armed:
            armed.set()
