"""The API's live state: the latest estimate per axle, recent curve points, the store writer and
the live subscribers (SSE, WebSocket)."""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections import deque

from adhesion.vehicle_adhesion import LineStretch, stretches_ahead, stretches_from_alarms
from services import bus
from services.bus.auth import BusKey, TagError, payload_of
from services.refusals import Refusals
from services.store import Store
from services.store.spool import Spool

log = logging.getLogger("adhesion.api")

CURVE_POINTS = 3000  # creepage-force points kept per axle for /curve
MAX_PENDING = 500_000  # estimates held for the store while it fails (about 80 min of one axle at 100 Hz)
BUS_SILENT_AFTER = 10.0  # s without a message from the bus after which /health says so
RESTART_RECENT = 60.0  # s during which /health reports a service that `up` restarted
WARN_HORIZON = 30.0  # s of running ahead within which a vehicle is warned of a known low-adhesion stretch
# the bus reader's pause after a pass that took messages, and at most after passes that found none:
# messages are taken in bursts from zenoh's queues by one thread, not each on a thread of its own
READ_PERIOD = 0.005
READ_IDLE_MAX = 0.05
COUNT_EVERY = 10.0  # s between the writer's counts of the stored estimates
STREAM_QUEUE = 2000  # messages a live stream may fall behind before it is ended (10 s of 2 axles)


class Listener:
    """One live stream's queue on its event loop. A client that stops reading fills it; it is
    then evicted (its stream ended, counted) rather than left to hold memory or to raise in the
    loop: the hub's thread only schedules ``offer``, which runs on the stream's own loop."""

    def __init__(self, hub: Hub, loop: asyncio.AbstractEventLoop, size: int, task: asyncio.Task | None):
        self.hub, self.loop, self.task = hub, loop, task
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=size)
        self.evicted = False

    def offer(self, item) -> None:
        """On the stream's loop: queue the message, or evict a stream that fell a queue behind."""
        if self.evicted:
            return
        try:
            self.queue.put_nowait(item)
        except asyncio.QueueFull:
            self.evicted = True
            self.hub.listeners.discard(self)
            self.hub.evicted_streams += 1
            self.hub.refusals("slow stream", f"a client {self.queue.maxsize} messages behind: its stream ended")
            if self.task is not None:
                self.task.cancel()  # a client that does not read is stuck in its send: end it


class Hub:
    """Latest state per axle, recent curve points, the store writer and the live subscribers."""

    def __init__(
        self, store: Store, flush_period: float = 0.1, stream_queue: int = STREAM_QUEUE, spool: str | None = None
    ):
        self.store = store
        # what the store could not take: on disk (``spool``) until it can, else held in memory
        self.spool = Spool(spool)
        self._held: list[tuple[str, object, float]] = []
        self.stream_queue = stream_queue
        self.latest: dict[tuple[str, str], dict] = {}
        self.received_at: dict[tuple[str, str], float] = {}
        self.points: dict[tuple[str, str], deque] = {}
        self.listeners: set[Listener] = set()
        self.evicted_streams = 0  # live streams ended because their client fell STREAM_QUEUE behind
        self.malformed = 0
        self.unauthenticated = 0  # bus messages without the run's tag (refused)
        self.bus_key: BusKey | None = None  # the run's key; None: the bus is taken unchecked
        self.refusals = Refusals(log, "bus message")
        self.store_errors = 0
        self.dropped = 0  # estimates given up after MAX_PENDING waited for a failing store
        self.reopened = 0  # times the store was opened again (made read-only, replaced or deleted under it)
        self.started = time.time()
        self.last_received = -math.inf  # Unix time of the last message taken in
        self.last_stored = time.time()
        self.last_store_error = -math.inf
        self.last_restart: tuple[float, str] | None = None  # Unix time and detail of `up`'s last restart
        self._pending: list[dict] = []
        # the rows in the store, for /health: counted by the writer every COUNT_EVERY s and kept up
        # by what this hub writes meanwhile, so that a probe never waits on a count of millions
        self._stored: int | None = None
        self.count_error: str | None = None
        self._counted_at = -math.inf
        # the line's low-adhesion map from the vehicles' placed alarms, and the warnings sent ahead
        self.line: list[LineStretch] = self._map()
        self.warned: set[tuple[str, int]] = set()  # (vehicle, stretch start [m]) already warned
        self.warn = None  # warn(vehicle, t, detail): publishes a "low_adhesion_ahead" event (the bus's)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._writer = threading.Thread(target=self._write_loop, args=(flush_period,), daemon=True)
        self._writer.start()
        self._reader: threading.Thread | None = None
        self._stop_reading = threading.Event()

    def ingest(self, kind: str, msg: dict) -> None:
        """An estimate or alarm message (decoded); thread-safe."""
        axle = (msg["vehicle"], msg["axle"])
        now = self.last_received = time.time()
        if kind == "estimate":
            with self._lock:
                self.latest[axle] = msg
                self.received_at[axle] = now
                self._pending.append(msg)
                if msg.get("creepage") is not None and msg.get("creep_force") is not None:
                    self.points.setdefault(axle, deque(maxlen=CURVE_POINTS)).append(
                        (msg["creepage"], msg["creep_force"], msg.get("omega_roller"))
                    )
            if msg["axle"] == bus.CAR and msg.get("position") is not None and msg.get("speed") is not None:
                self._warn_ahead(msg)
        elif kind in ("alarm", "event"):
            self._store_event(kind, msg, now)
            if kind == "alarm" and msg.get("position") is not None:
                self.line = self._map()
            if kind == "event" and msg["event"] in ("service_restart", "service_failed"):
                self.last_restart = (now, msg["detail"])
        for listener in list(self.listeners):
            try:
                listener.loop.call_soon_threadsafe(listener.offer, (kind, msg))
            except RuntimeError:  # its loop has closed
                self.listeners.discard(listener)

    def _map(self) -> list[LineStretch]:
        try:
            return stretches_from_alarms(self.store.placed_alarms())
        except Exception as exc:  # a store that fails keeps the map it had
            self.refusals("store", f"the line's map not read: {type(exc).__name__}: {exc}")
            return getattr(self, "line", [])

    def _warn_ahead(self, car: dict) -> None:
        """A vehicle running toward a stretch others found is warned once, before it gets there."""
        if self.warn is None:
            return
        for s, distance in stretches_ahead(car["position"], car["speed"], self.line, WARN_HORIZON):
            key = (car["vehicle"], int(round(s.start)))
            if key in self.warned:
                continue
            self.warned.add(key)
            found = ", ".join(s.reporters)
            detail = (
                f"low adhesion {distance:.0f} m ahead: km {s.start / 1000:.3f} - {s.end / 1000:.3f}, friction "
                f"{s.mu:.3f} [{s.mu_low:.3f}, {s.mu_high:.3f}] found by {found}"
            )
            try:
                self.warn(car["vehicle"], float(car["t"]), detail)
            except Exception as exc:
                self.refusals("warn", f"{type(exc).__name__}: {exc}")

    def on_bus(self, sample) -> None:
        """A zenoh subscriber callback; never raises."""
        try:
            vehicle, axle, kind = bus.parse_key(str(sample.key_expr))
            if kind not in ("estimate", "alarm", "event"):
                return
            msg = bus.decode_message(payload_of(sample, self.bus_key), kind)
            if (msg["vehicle"], msg["axle"]) != (vehicle, axle):
                raise bus.CodecError(f"on {sample.key_expr}: a message of {msg['vehicle']}/{msg['axle']}")
        except TagError as exc:  # not from a service of this run: neither stored nor shown
            self.unauthenticated += 1
            self.refusals("tag", str(exc))
            return
        except bus.CodecError as exc:
            self.malformed += 1
            self.refusals("codec", f"on {sample.key_expr}: {exc}")
            return
        try:
            self.ingest(kind, msg)
        except Exception as exc:
            self.refusals("error", f"{type(exc).__name__}: {exc}")

    def open_stream(self) -> Listener:
        """A live stream's listener, on the running loop and task (called by /stream and /ws)."""
        listener = Listener(self, asyncio.get_running_loop(), self.stream_queue, asyncio.current_task())
        self.listeners.add(listener)
        return listener

    def listen(self, subscriptions: list) -> None:
        """Take the bus's messages from these subscriptions' queues (zenoh FifoChannel handlers)
        on one thread, all that has queued at each pass. A Python callback per subscription
        woke a thread of its own for every message and handed the interpreter over each time:
        at 16 axles (1 600 estimates a second) the API took a tenth more CPU so."""
        self._reader = threading.Thread(target=self._read_loop, args=(subscriptions,), daemon=True)
        self._reader.start()

    def _read_loop(self, subscriptions: list) -> None:
        wait = READ_PERIOD
        while not self._stop_reading.wait(wait):
            took = 0
            for sub in subscriptions:
                while (sample := sub.try_recv()) is not None:
                    self.on_bus(sample)
                    took += 1
            wait = READ_PERIOD if took else min(2.0 * wait, READ_IDLE_MAX)

    def stop_listening(self) -> None:
        """Stop taking messages (before the subscriptions are undeclared)."""
        self._stop_reading.set()
        if self._reader is not None:
            self._reader.join(timeout=5)

    def flush(self) -> bool:
        """Write what waits, oldest first: the spool, the alarms and events held, then the pending
        estimates. On a store error what was not written waits on (in the spool, else in memory:
        MAX_PENDING estimates, the oldest dropped and counted past it), the store is opened again
        where that may help, the error counted, and False said. Never raises."""
        with self._lock:
            rows, self._pending = self._pending, []
            held, self._held = self._held, []
        spooled = self.spool.take()
        if self.spool and self.spool.error is not None:
            self._keep(held + ([("estimates", rows, time.time())] if rows else []), spool=False)
            return False  # the spool cannot be read now: it stays as it is, and so does the rest
        items = spooled + held + ([("estimates", rows, time.time())] if rows else [])
        if not items:
            return True
        done = 0
        if getattr(self.store, "open_error", None) is not None:
            self._reopen("it could not be opened read-write before")
        try:
            if self.store.replaced():
                self._reopen("its file was replaced or deleted")
            for kind, body, received in items:
                self._write(kind, body, received)
                done += 1
        except Exception as exc:  # locked, read-only, full disk, gone: the writer lives on
            self._keep(items[done:])
            self.refusals("store", f"{type(exc).__name__}: {exc}; {self.pending} estimates kept to retry")
            if "locked" not in str(exc):
                self._reopen(f"{type(exc).__name__}: {exc}")
            return False
        if self.spool:
            self.spool.clear()
        self.last_stored = time.time()
        return True

    def _write(self, kind: str, body, received: float) -> None:
        if kind == "estimates":
            self.store.add_estimates(body, received)
            with self._lock:
                if self._stored is not None:
                    self._stored += len(body)
        else:
            (self.store.add_alarm if kind == "alarm" else self.store.add_event)(body, received)

    def _keep(self, items: list, spool: bool = True) -> None:
        """The items not written wait: the spool rewritten to them, else held in memory."""
        with self._lock:
            self.store_errors += 1
            self.last_store_error = time.time()
        if spool and self.spool.path is not None and self.spool.replace(items):
            return
        held = [it for it in items if it[0] != "estimates"]
        rows = [r for it in items if it[0] == "estimates" for r in it[1]]
        with self._lock:
            rows += self._pending
            self.dropped += max(0, len(rows) - MAX_PENDING)  # the oldest go first
            self._pending = rows[-MAX_PENDING:]
            self._held = held[-MAX_PENDING:] + self._held
        if spool and self.spool.path is not None:
            self.spool.clear()  # what it held is in memory now

    def _reopen(self, why: str) -> None:
        if self.store.reopen():
            self.reopened += 1
            log.warning("the store was opened again (%s)", why)

    def stored_count(self) -> int | None:
        """Estimates in the store as last counted plus those written since (None: not counted yet)."""
        with self._lock:
            return self._stored

    def _recount(self) -> None:
        """The writer's count of the stored estimates, every COUNT_EVERY s; never raises."""
        if time.monotonic() - self._counted_at < COUNT_EVERY:
            return
        self._counted_at = time.monotonic()
        try:
            n = self.store.count()
        except Exception as exc:  # locked or broken: /health says so
            self.count_error = f"{type(exc).__name__}: {exc}"
            return
        with self._lock:
            self._stored, self.count_error = n, None

    @property
    def pending(self) -> int:
        """Estimates received and not yet stored (in memory, and, roughly, in the spool)."""
        with self._lock:
            waiting = len(self._pending)
        return waiting + self.spool.rows

    def _write_loop(self, period: float) -> None:
        wait = period
        self._recount()
        while not self._stop.wait(wait):
            if getattr(self.store, "open_error", None) is not None:
                self._reopen("it could not be opened read-write before")
            # back off while the store fails (a lock held elsewhere, a read-only file), up to 5 s
            wait = period if self.flush() else min(5.0, 2 * wait)
            self._recount()

    def _store_event(self, kind: str, msg: dict, now: float) -> None:
        """Store an alarm or event now (the map reads it back), or, behind others waiting or on a
        store error, hold it for the writer, which retries it as it does estimates."""
        with self._lock:
            behind = bool(self._held) or bool(self.spool)
            if behind:
                self._held.append((kind, msg, now))
        if behind:
            return
        try:
            (self.store.add_alarm if kind == "alarm" else self.store.add_event)(msg, now)
        except Exception as exc:
            with self._lock:
                self.store_errors += 1
                self.last_store_error = now
                self._held.append((kind, msg, now))
            self.refusals("store", f"{kind} held to retry: {type(exc).__name__}: {exc}")

    def problems(self, now: float, bus: bool) -> list[str]:
        """What is wrong, for /health: the store failing, estimates waiting, the bus silent."""
        out = []
        if getattr(self.store, "open_error", None) is not None:
            out.append(f"the store is not open read-write: {self.store.open_error}")
        if self.last_store_error > self.last_stored:
            out.append(f"the store fails ({self.store_errors} errors); {self.pending} estimates wait")
        if self.last_restart is not None and now - self.last_restart[0] < RESTART_RECENT:
            out.append(f"{now - self.last_restart[0]:.0f} s ago: {self.last_restart[1]}")
        if bus and now - max(self.last_received, self.started) > BUS_SILENT_AFTER:
            out.append(f"nothing from the bus for {now - max(self.last_received, self.started):.0f} s")
        return out

    def close(self) -> None:
        self._stop.set()
        self._writer.join(timeout=5)
        self.flush()
