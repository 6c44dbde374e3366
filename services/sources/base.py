"""What every source shares: the Source protocol, its books, and the gate that decides whether a
torque-limit command from the bus is applied.

A source publishes sample batches of one axle on ``adhesion/<vehicle>/<axle>/samples`` and,
where it drives a motor, applies the torque limits that come back on the axle's ``command``
key. Commands take one path on every source: :class:`CommandGate`.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Protocol

import zenoh

from services import bus

log = logging.getLogger("adhesion.sources")


@dataclass
class SourceStats:
    batches: int = 0
    samples: int = 0
    commands: int = 0
    commands_rejected: int = 0
    commands_stale: int = 0  # computed from samples older than max_command_age: refused
    last_limit: float = math.inf
    limits_applied: int = 0


class Source(Protocol):
    """A publisher of one axle's samples (and, where it drives a motor, a taker of commands)."""

    stats: SourceStats

    def run(self, stop: threading.Event) -> SourceStats:
        """Publish until the programme, the recording or the gateway ends, or ``stop`` is set."""
        ...


class SourceKind(Protocol):
    """A module of this package that makes a source from the command line (`adhesion acquire`)."""

    NAME: str

    def add_arguments(self, ap: argparse.ArgumentParser) -> None: ...

    def selected(self, args: argparse.Namespace) -> bool: ...

    def from_args(self, args: argparse.Namespace, session: zenoh.Session) -> Source: ...


class CommandGate:
    """Torque-limit commands of one axle, accepted only on its own key, from the configured
    issuer, computed from recent samples; anything else is counted and dropped.

    timeout : s of wall time without a fresh command after which the limit lapses.
    max_age : s of sample time; a command computed from samples older than the newest sent by
        more than this is refused as stale (an estimator running behind).
    """

    def __init__(self, vehicle: str, axle: str, issuer: str, stats: SourceStats, timeout: float = 0.5,
                 max_age: float = 0.1):  # fmt: skip
        self.key = bus.key(vehicle, axle, "command")
        self.issuer, self.stats = issuer, stats
        self.timeout, self.max_age = timeout, max_age
        self.published_t = -math.inf  # s, the newest sample time sent
        self._limit = math.inf
        self._limit_at = -math.inf
        self._fresh = False  # a command arrived since the last take()
        self._lock = threading.Lock()

    def on_sample(self, sample) -> None:
        """A zenoh subscriber callback on the command key."""
        try:
            self.accept(str(sample.key_expr), sample.payload.to_bytes())
        except bus.CodecError as exc:
            with self._lock:
                self.stats.commands_rejected += 1
            log.warning("command dropped: %s", exc)

    def accept(self, key: str, payload: bytes) -> bool:
        """Apply a command if it passes; False if it was stale. CodecError if it is refused."""
        if key != self.key:
            raise bus.CodecError(f"command on {key}, not on {self.key}")
        msg = bus.decode_message(payload, "command")
        if msg["issuer"] != self.issuer:
            raise bus.CodecError(f"command from {msg['issuer']!r}, accepted only from {self.issuer!r}")
        if msg["t"] is None or msg["t"] < self.published_t - self.max_age:
            # an estimator running behind: a limit for the contact as it was is not one to apply
            with self._lock:
                self.stats.commands_stale += 1
            return False
        limit = msg["torque_limit"]
        with self._lock:
            self._limit = math.inf if limit is None else float(limit)
            self._limit_at = time.monotonic()
            self._fresh = True
            self.stats.commands += 1
        return True

    def limit(self) -> float:
        """The limit in force [N m] (inf: none)."""
        with self._lock:
            if time.monotonic() - self._limit_at > self.timeout:
                return math.inf
            return self._limit

    def take(self) -> float | None:
        """The limit, if a command arrived since the last call (for a gateway written on change)."""
        with self._lock:
            fresh, self._fresh = self._fresh, False
        return self.limit() if fresh else None
