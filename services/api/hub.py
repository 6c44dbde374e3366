"""The API's live state: the latest estimate per axle, recent curve points, the store writer and
the live subscribers (SSE, WebSocket)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque

from services import bus
from services.store import Store

CURVE_POINTS = 3000  # creepage-force points kept per axle for /curve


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
