"""What every source shares: the Source protocol, its books, and the gate that decides whether a
torque-limit command from the bus is applied.

A source publishes sample batches of one axle on ``adhesion/<vehicle>/<axle>/samples`` and,
where it drives a motor, applies the torque limits that come back on the axle's ``command``
key. Commands take one path on every source: :class:`CommandGate`.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

import zenoh

from services import bus
from services.bus.auth import KEY_ENV, BusKey, TagError
from services.refusals import Refusals

log = logging.getLogger("adhesion.sources")


@dataclass
class SourceStats:
    batches: int = 0
    samples: int = 0
    commands: int = 0
    commands_rejected: int = 0
    commands_stale: int = 0  # computed from samples older than max_command_age: refused
    last_limit: float = math.inf
    last_setpoint: float = math.nan  # creepage set point of the drive's slip loop in force (NaN: no loop)
    limits_applied: int = 0
    lapses: int = 0  # times the commands stopped and the safe limit took over
    unbounded: int = 0  # steps driven with no limit at all while a command path was configured (must stay 0)
    peak_creepage: float = math.nan  # -, the truth's largest |creepage| from 0.3 m/s up (simulated sources)
    # ms from sending samples to taking their command, the latest 100 000 commands (a bounded window)
    command_latency_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=100_000), repr=False)

    def latency_percentiles(self) -> dict[str, float]:
        """p50, p99 and max [ms] of the sample-to-command latency of the commands taken."""
        if not self.command_latency_ms:
            return {"p50": math.nan, "p99": math.nan, "max": math.nan}
        x = sorted(self.command_latency_ms)
        return {"p50": x[len(x) // 2], "p99": x[min(len(x) - 1, int(0.99 * len(x)))], "max": x[-1]}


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
    """Torque-limit commands of one axle: refused unless they come on its own key, carry the tag
    of the run's key over that key and the payload, name this axle and the configured issuer,
    were computed from recent samples (and not from samples this source has not sent yet),
    follow the last accepted one in time, and ask for a limit within the drive's own. Each
    refusal is counted by reason and logged at a bounded rate; a malformed command never raises.

    key : the run's BusKey; None refuses every command (commands are authenticated), and
        the drive then runs on its own limit: no command path is configured.
    commanded : False where the run has no re-adhesion control (`up --no-control`): every
        command is refused and the drive runs on its own limit, as without a key.
    max_limit : N m, the drive's own torque limit; a command for no limit (null) means this.
    safe_limit : N m, the limit while a command path is configured but no fresh command is in
        force (none yet, or lapsed): fail safe, never "no limit" because commands stopped.
    timeout : s of wall time without a fresh command after which the limit lapses to safe_limit.
    on_change : called with ("command_lapse" | "command_resumed", detail) as the gate falls back
        to the safe limit or leaves it (the source publishes them as events).
    fallback : what the drive does while no fresh command is in force, for the events; a source
        whose drive runs a slip loop passes its own limit as safe_limit and says so here.
    max_age : s of sample time; a command computed from samples older than the newest sent by
        more than this is refused as stale (an estimator running behind).
    """

    MAX_LEAD = 0.05  # s: a command may name a sample time this far past the newest sent (clock rounding)

    def __init__(self, vehicle: str, axle: str, issuer: str, stats: SourceStats, key: BusKey | None,
                 max_limit: float, safe_limit: float | None = None, timeout: float = 0.5, max_age: float = 0.1,
                 on_change=None, clock=time.monotonic, fallback: str | None = None,
                 commanded: bool = True):  # fmt: skip
        self.vehicle, self.axle = vehicle, axle
        self.key_expr = bus.key(vehicle, axle, "command")
        self.commanded = key is not None and commanded  # a command path is configured
        self.issuer, self.stats, self.bus_key = issuer, stats, key
        self.max_limit, self.timeout, self.max_age = float(max_limit), timeout, max_age
        self.safe_limit = min(float(max_limit), math.inf if safe_limit is None else float(safe_limit))
        self.on_change, self.clock = on_change, clock
        self._lapsed = True  # no command has been taken yet
        self.published_t = -math.inf  # s, the newest sample time sent
        self._sent: collections.deque = collections.deque(maxlen=1000)  # (sample time, clock) of batches sent
        self.refusals = Refusals(log, f"command on {self.key_expr}")
        self._accepted_t = -math.inf  # s, the sample time of the last accepted command
        self._limit = math.inf
        self._setpoint = None
        self._limit_at = -math.inf
        self.fallback = fallback or f"the safe limit {self.safe_limit:.3g} N m applies"
        self._lock = threading.Lock()
        if key is None and commanded:
            log.warning(
                "%s: no command key (--command-key-file or $%s): every command is refused", self.key_expr, KEY_ENV
            )

    def on_sample(self, sample) -> None:
        """A zenoh subscriber callback on the command key; never raises."""
        try:
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            self.accept(str(sample.key_expr), sample.payload.to_bytes(), attachment)
        except Exception as exc:  # a subscriber callback must not die of one message
            self._refuse("error", f"{type(exc).__name__}: {exc}")

    def _refuse(self, reason: str, detail: str) -> bool:
        with self._lock:
            self.stats.commands_rejected += 1
            if reason == "stale":
                self.stats.commands_stale += 1
        self.refusals(reason, detail)
        return False

    def accept(self, key: str, payload: bytes, tag: bytes | None = None) -> bool:
        """Apply a command if it passes every check; False (counted, logged) if it does not."""
        if key != self.key_expr:
            return self._refuse("key", f"on {key}, not on {self.key_expr}")
        if not self.commanded:
            return self._refuse("unauthenticated", "no command path: no key is configured, or no control")
        assert self.bus_key is not None  # commanded: a key is configured
        try:
            self.bus_key.verify(key, payload, tag)
            msg = bus.decode_message(payload, "command")
        except TagError as exc:
            return self._refuse("tag", str(exc))
        except bus.CodecError as exc:
            return self._refuse("codec", str(exc))
        if (msg["vehicle"], msg["axle"]) != (self.vehicle, self.axle):
            return self._refuse("axle", f"for {msg['vehicle']}/{msg['axle']}, not {self.vehicle}/{self.axle}")
        if msg["issuer"] != self.issuer:
            return self._refuse("issuer", f"from {msg['issuer']!r}, accepted only from {self.issuer!r}")
        t = msg["t"]
        if t is None or t > self.published_t + self.MAX_LEAD:
            return self._refuse("time", f"t = {t} is not a time of the samples sent (newest {self.published_t:.4f} s)")
        if t < self.published_t - self.max_age:
            # an estimator running behind: a limit for the contact as it was is not one to apply
            return self._refuse("stale", f"t = {t:.4f} s, {self.published_t - t:.3f} s behind the samples sent")
        if t < self._accepted_t:
            return self._refuse("order", f"t = {t:.4f} s is before the last command's {self._accepted_t:.4f} s")
        limit = self.max_limit if msg["torque_limit"] is None else msg["torque_limit"]
        if not 0.0 <= limit <= self.max_limit * (1 + 1e-9):
            return self._refuse("range", f"limit {limit:.6g} N m outside the drive's [0, {self.max_limit:g}]")
        with self._lock:
            self._accepted_t = t
            self._limit = limit
            self._setpoint = msg.get("creepage_setpoint")
            self._limit_at = self.clock()
            self.stats.commands += 1
            latency = self._latency(t, self._limit_at)
            if latency is not None:
                self.stats.command_latency_ms.append(latency)
        return True

    def sent(self, t: float) -> None:
        """A batch whose newest sample is at t [s] has gone out (now, by the gate's clock)."""
        self.published_t = t
        with self._lock:  # the subscriber's thread searches these
            self._sent.append((t, self.clock()))

    def _latency(self, t: float, now: float) -> float | None:
        """ms from sending the batch that held sample time t to now (called under the lock)."""
        i = bisect.bisect_left(self._sent, t - 1e-9, key=lambda sent: sent[0])
        return 1000.0 * (now - self._sent[i][1]) if i < len(self._sent) else None

    def limit(self) -> float:
        """The limit in force [N m]: the last fresh command's; the safe limit while a command path
        is configured and none is fresh; inf only with no command path at all."""
        return self.in_force()[0]

    def in_force(self) -> tuple[float, float | None]:
        """(limit [N m], creepage set point or None) in force: the last fresh command's; the safe
        limit and no set point (the slip loop's fallback) while none is fresh."""
        if not self.commanded:
            return math.inf, None
        with self._lock:
            fresh = self.clock() - self._limit_at <= self.timeout
            changed = fresh == self._lapsed
            self._lapsed = not fresh
            limit = self._limit if fresh else self.safe_limit
            setpoint = self._setpoint if fresh else None
        if changed and self._limit_at > -math.inf:
            if fresh:
                if self.stats.lapses:  # the first command is no resumption
                    self._announce("command_resumed", f"commands again: limit {limit:.3g} N m")
            else:
                self.stats.lapses += 1
                self._announce("command_lapse", f"no fresh command for {self.timeout:g} s: {self.fallback}")
        return limit, setpoint

    def _announce(self, event: str, detail: str) -> None:
        log.warning("%s: %s", self.key_expr, detail)
        if self.on_change is not None:
            try:
                self.on_change(event, detail)
            except Exception as exc:  # an event that cannot be sent must not stop the drive's loop
                log.warning("event %s not published: %s", event, exc)
