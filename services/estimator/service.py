"""The estimator service: sample batches of one or many axles in; estimates (decimated), torque-limit
commands and low-adhesion alarms out. The library's OnlineEstimator and ReadhesionController
do the work; this module only moves bytes.

A malformed batch is counted and dropped; gaps, duplicates and reordering are counted by
sequence number; estimates carry no NaN (null on the wire).
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from adhesion.estimators import EstimatorSettings
from adhesion.estimators.kinds import SERVICE_FILTER_RATE
from adhesion.estimators.online import Latest, warm_up
from adhesion.params import Rig, load_rig
from adhesion.readhesion import ReadhesionController
from services import bus
from services.bus.auth import KEY_ENV, TagError, key_from, payload_of
from services.bus.sessions import Inbox, Outbox
from services.estimator.backlog import Admission, Pass, WorkLadder, ladder_detail, parking_detail, work_rungs
from services.estimator.config import EstimatorServiceConfig
from services.estimator.vehicle import VehicleWorker, warm_up_vehicle
from services.estimator.work import EstimatorWork
from services.estimator.worker import AxleWorker
from services.options import (
    add_bus_key_option,
    add_bus_options,
    add_filter_rate_option,
    add_setting_options,
    open_session,
    settings_given,
)
from services.refusals import Refusals

log = logging.getLogger("adhesion.estimator")
# batches held for the worker. Deep on purpose: once it stays full the bus holds the sources back
# only for a while and then drops (1 000 lost 616 batches in a 2-minute soak of 8 axles)
QUEUE_BATCHES = 10_000
IDLE_POLL = 0.0002  # s between looks at an empty queue, at first ...
IDLE_POLL_MAX = 0.001  # ... doubling while it stays empty up to this: the rest of a burst of batches
# ... and then asleep until a batch comes (Inbox.wait), or this many s at most: how soon an idle
# estimator sees a stop and publishes the books of axles gone quiet
IDLE_WAIT = 0.05
# batches taken off the subscriptions at most before they are served: a bound on a round, so a
# backlog is served in rounds that each end with every axle's command
DRAIN_BATCHES = 256
# in a pass that did not empty the queue, no axle takes more than this times the bytes of the
# busiest other: a flood on one key is shed unread, the others served (an estimator that keeps
# up trims nothing, however uneven its axles)
FAIR_SHARE = 2.0
LOOK_WORTH, LOOK_DECAY, LOOK_PROBE = 0.2, 1.0 / 16.0, 16  # IdleLooks
QUIET_AFTER = 0.5  # s without a batch of an axle after which its books are published (flush_status)


def sample_patterns(config: EstimatorServiceConfig) -> list[str]:
    """The key expressions of the samples an estimator subscribes to: its axles' (each checked to
    be a Zenoh key expression under adhesion/), else every axle of its vehicle."""
    if not config.axles:
        return [f"adhesion/{config.vehicle}/*/samples"]
    patterns = []
    for expr in config.axles:
        expr = expr.rstrip("/")
        if not expr.startswith("adhesion/"):
            raise ValueError(f"axles {expr!r}: a key expression under adhesion/ (adhesion/<vehicle>/<axle>)")
        pattern = expr if expr.endswith("/samples") else f"{expr}/samples"
        try:
            zenoh.KeyExpr(pattern)
        except Exception as exc:  # zenoh raises its own ZError
            raise ValueError(f"axles {expr!r}: not a Zenoh key expression ({exc})") from None
        patterns.append(pattern)
    return patterns


def in_shard(vehicle: str, axle: str, shard: tuple[int, int] | None) -> bool:
    """Whether an axle falls to shard (i, n): by a stable hash of its name (the same in every
    process and on every host), so n estimators share a fleet without a scheduler."""
    if shard is None:
        return True
    i, n = shard
    return zlib.crc32(f"{vehicle}/{axle}".encode()) % n == i


def _seconds_of(batch: bus.SampleBatch) -> float:
    """The seconds of samples a batch holds (its span and one sample interval)."""
    t = batch.columns["t"]
    n = len(t)
    return float(t[-1] - t[0]) * n / (n - 1) if n > 1 else 0.0


class EstimatorService:
    """Subscribes to the samples of its axles (key expressions, a shard of them, or every axle of
    a vehicle) and serves each in turn."""

    def __init__(self, config: EstimatorServiceConfig, session: zenoh.Session, rig: Rig | None = None):
        self.config = config
        self.session = session
        # the workers' publishers: a pass's messages go out together (a put alone costs 10x)
        self.outbox = Outbox(session)
        self.rig = rig or load_rig()
        self.workers: dict[tuple[str, str], AxleWorker | VehicleWorker] = {}
        self.malformed = 0
        self.not_ours = 0  # batches of axles of another shard (received, not decoded)
        self.unauthenticated = 0  # batches without the run's tag (refused before decoding)
        self.over_share = 0  # batches shed unread: over their axle's share of a congested pass (_fair)
        self._next_flush = 0.0  # monotonic time of the next look for quiet axles
        self._subs: list = []
        self.ready = threading.Event()  # set once the kernels are loaded and the samples subscribed
        self.refusals = Refusals(log, "sample batch")
        self.ladder = work_ladder(config)
        # which axles it serves once its least work is not enough (None: all, always)
        self.admission = Admission() if config.park_axles and config.max_lag > 0 else None

    def _verified(self, sample):
        """(vehicle, axle, payload bytes) of a sample batch of this estimator's shard with the run's
        tag, or None (counted): the cheap checks, before any decoding."""
        try:
            vehicle, axle, _ = bus.parse_key(str(sample.key_expr))
            if not in_shard(vehicle, axle, self.config.shard):
                self.not_ours += 1
                return None
            return vehicle, axle, payload_of(sample, self.config.bus_key)
        except TagError as exc:  # not from a source of this run: no worker, no command for it
            self.unauthenticated += 1
            self.refusals("tag", str(exc))
            return None
        except bus.CodecError as exc:
            self.malformed += 1
            self.refusals("codec", f"on {sample.key_expr}: {exc}")
            return None

    def _decoded(self, vehicle: str, axle: str, payload: bytes):
        worker = self.workers.get((vehicle, axle))
        parked = worker is not None and worker.parked  # counted only: its times are enough
        try:
            return bus.decode_samples(payload, times_only=parked)
        except bus.CodecError as exc:
            self.malformed += 1
            self.refusals("codec", f"on adhesion/{vehicle}/{axle}/samples: {exc}")
            return None

    def _fair(self, payloads: dict[tuple[str, str], list[bytes]], drained: bool) -> None:
        """In a pass that did not empty the queue, trim each axle's oldest batches beyond its
        share (over_share: FAIR_SHARE times the bytes of the busiest other axle), so that a flood
        on one key, signed or not, cannot take the work of the others. In place."""
        if drained or len(payloads) < 2:
            return
        sizes = {k: sum(map(len, v)) for k, v in payloads.items()}
        for key, batches in payloads.items():
            share = FAIR_SHARE * max(b for k, b in sizes.items() if k != key)
            excess, cut = sizes[key] - share, 0
            while excess > 0 and cut < len(batches) - 1:
                excess -= len(batches[cut])
                cut += 1
            if cut:
                del batches[:cut]
                self.over_share += cut
                self.refusals(
                    "share", f"adhesion/{key[0]}/{key[1]}: {cut} batches over its share of a congested pass shed unread"
                )
                worker = self._worker(*key)  # signed: an axle of this run
                if isinstance(worker, AxleWorker):  # a vehicle's batches are one stream: only counted
                    worker.shed_unread(cut)

    def run(self, stop: threading.Event) -> None:
        started = time.monotonic()
        load_kernels(self.rig, self.config)  # before the first batch waits on a compiler
        log.info("kernels ready in %.2f s", time.monotonic() - started)
        # what the imports and the kernels left (about 150 000 objects) is kept for good: the
        # collector's full passes then scan only what serving makes, not all of it (one such
        # pass took 53 ms, a command that late; benchmarks/gc_pauses.py)
        gc.collect()
        gc.freeze()
        # pulled from zenoh's own queues by this thread: no Python callback on zenoh's threads, so
        # the two do not contend for the interpreter at every batch (about a third less CPU)
        patterns = sample_patterns(self.config)
        self._subs = [
            self.session.declare_subscriber(pattern, zenoh.handlers.FifoChannel(QUEUE_BATCHES)) for pattern in patterns
        ]
        log.info(
            "serving %s%s",
            ", ".join(patterns),
            f" (shard {self.config.shard[0]} of {self.config.shard[1]})" if self.config.shard else "",
        )
        self.ready.set()
        if self.config.ready_file:
            Path(self.config.ready_file).write_text(f"{os.getpid()}\n")  # `up` starts the sources on it
        inbox = Inbox(self._subs)
        idle, looks, looking = IDLE_POLL, IdleLooks(), False
        try:
            while True:
                # what has queued up, each subscription in turn, up to DRAIN_BATCHES: an
                # estimator that has fallen behind takes several batches of an axle in one
                # filter call (AxleWorker.handle_many)
                taken = inbox.take(DRAIN_BATCHES)
                if not taken:
                    if stop.is_set():
                        break
                    self._flush_quiet()
                    self.outbox.flush()
                    # the batches of a burst come one by one: a look soon after is cheaper than
                    # the waiter's hand-over, where looks find them (IdleLooks); a queue empty
                    # for longer is slept on
                    if idle == IDLE_POLL:  # the queues just emptied
                        looking = looks.begin()
                        idle = IDLE_POLL if looking else math.inf
                    if idle <= IDLE_POLL_MAX:
                        stop.wait(idle)
                        idle *= 2.0
                    else:
                        if looking:
                            looks.found(False)
                            looking = False
                        inbox.wait(IDLE_WAIT)
                    continue
                if looking:
                    looks.found(True)
                    looking = False
                idle = IDLE_POLL
                self._pass(taken, drained=len(taken) < DRAIN_BATCHES)
        finally:
            inbox.close()
            for sub in self._subs:
                sub.undeclare()
            for w in self.workers.values():
                w.close()

    def _pass(self, taken: list, drained: bool) -> None:
        """One pass over what was taken off the queue: each axle's batches, the stale ones shed
        (``drained``: the queue was emptied, so an axle's newest batch here is the newest there
        is, kept however late, and the lag's baseline is taken afresh)."""
        now = time.monotonic()
        behind = 0.0  # s: the lag of the axle furthest behind in this pass
        done = Pass()  # for the axles served
        payloads: dict[tuple[str, str], list[bytes]] = {}
        for sample in taken:
            item = self._verified(sample)
            if item is not None:
                payloads.setdefault(item[:2], []).append(item[2])
        self._fair(payloads, drained)
        by_axle: dict[tuple[str, str], list[bus.SampleBatch]] = {}
        for (vehicle, axle), items in payloads.items():
            decoded = [b for b in (self._decoded(vehicle, axle, p) for p in items) if b is not None]
            if decoded:
                by_axle[(vehicle, axle)] = decoded
        for (vehicle, axle), batches in by_axle.items():
            worker = self._worker(vehicle, axle)
            shed, lag = worker.lag.stale(
                [float(b.columns["t"][-1]) for b in batches], now, self.config.max_lag, more_queued=not drained
            )
            if worker.parked:  # in the books only (Admission)
                self._serve(vehicle, axle, batches, parked=True)
            else:
                behind = max(behind, lag)
                done.taken += len(batches)
                done.shed += shed
                done.estimated += sum(map(_seconds_of, batches[shed:]))
                if shed:
                    self._serve(vehicle, axle, batches[:shed], lag)
                if shed < len(batches):
                    self._serve(vehicle, axle, batches[shed:])
            if drained:
                worker.lag.caught_up(now)
            if self.outbox.due():
                self.outbox.flush()
        self.outbox.flush()
        done.busy = time.monotonic() - now
        self._step_work(now, behind, done)

    def _step_work(self, now: float, behind: float, done: Pass | None = None) -> None:
        """The axles' work, and which are served, after a pass ``behind`` s behind that did
        ``done`` for the axles served: the ladder first on the way down, axles parked only at
        its bottom rung, and all admitted again before it steps back up."""
        ladder = self.ladder
        if self.admission is not None:
            axles = sum(isinstance(w, AxleWorker) for w in self.workers.values())
            least = ladder is None or ladder.level == len(ladder.rungs) - 1
            if self.admission.observe(now, behind, axles, least, done):
                self._apply_admission(behind)
            if self.admission.limit is not None:
                return  # no step up while axles are parked
        if ladder is None:
            return
        level, previous = ladder.level, ladder.rung
        rung = ladder.observe(now, behind)
        if rung is None:
            return
        lowered = ladder.level > level
        detail = ladder_detail(rung, previous, behind if lowered else None)
        (log.warning if lowered else log.info)("%d axles: %s", len(self.workers), detail)
        event = "work_lowered" if lowered else "work_restored"
        for w in self.workers.values():
            if isinstance(w, AxleWorker):
                w.set_work(rung, event, detail)

    def _apply_admission(self, behind: float | None) -> None:
        """Axles parked or admitted again to match the admission's limit, ``behind`` s behind
        (None: an axle new to the estimator): the first it came to serve are served (a vehicle's
        filters always are)."""
        if self.admission is None:
            return
        axles = [w for w in self.workers.values() if isinstance(w, AxleWorker)]
        served = self.admission.served(len(axles))
        work = self.ladder.rung.describe() if self.ladder is not None else "the configured work"
        for k, w in enumerate(axles):
            park = k >= served
            if park != w.parked:
                detail = parking_detail(served, len(axles), park, behind, work)
                (log.warning if park else log.info)("%s/%s: %s", w.vehicle, w.axle, detail)
                w.set_parked(park, detail)

    def _worker(self, vehicle: str, axle: str) -> AxleWorker | VehicleWorker:
        worker = self.workers.get((vehicle, axle))
        if worker is None:
            if axle == bus.CAR:  # a vehicle's batches: its axles and its own sensors together
                worker = self.workers[(vehicle, axle)] = VehicleWorker(vehicle, self.config, self.outbox)
            else:
                worker = self.workers[(vehicle, axle)] = AxleWorker(vehicle, axle, self.rig, self.config, self.outbox)
                if self.ladder is not None and self.ladder.level > 0:  # it joins the others' rung
                    worker.set_work(self.ladder.rung)
                if self.admission is not None and self.admission.limit is not None:
                    self._apply_admission(None)  # past the limit: parked from its first batch
        return worker

    def _serve(
        self,
        vehicle: str,
        axle: str,
        batches: list[bus.SampleBatch],
        shed_lag: float | None = None,
        parked: bool = False,
    ) -> None:
        """An axle's batches to its worker; with shed_lag, to be shed (they are that far behind);
        parked, to its books only."""
        worker = self._worker(vehicle, axle)
        calls: list[tuple[Callable[[Any], None], Any]]
        if parked and isinstance(worker, AxleWorker):  # a vehicle's worker is never parked
            calls = [(worker.park, batches)]
        elif shed_lag is not None:
            calls = [(lambda bs: worker.shed(bs, shed_lag), batches)]
        elif isinstance(worker, AxleWorker):
            calls = [(worker.handle_many, batches)]
        else:  # a vehicle's filters take their batches one by one (their books are per batch)
            calls = [(worker.handle, b) for b in batches]
        for call, arg in calls:
            try:
                call(arg)
            except Exception as exc:  # one axle's bad batch must not stop the others
                worker.stats.malformed += 1
                self.refusals("error", f"{vehicle}/{axle}: {type(exc).__name__}: {exc}")

    def _flush_quiet(self) -> None:
        """The final books of axles that went quiet (no batch for QUIET_AFTER s)."""
        now = time.monotonic()
        if now < self._next_flush:
            return
        self._next_flush = now + 0.1 * QUIET_AFTER
        for w in self.workers.values():
            if now - w.last_batch_at > QUIET_AFTER:
                w.flush_status()


def load_kernels(rig, config: EstimatorServiceConfig) -> None:
    """The kernels a service calls, compiled or loaded from the cache before its first batch:
    the filter's, the controller's optimum, the codec's check and a vehicle's speed filter."""
    warm_up(rig, config.estimator)
    ReadhesionController(rig, config.readhesion).command(0.0, Latest())
    bus.decode_samples(bus.encode_samples({"t": [0.0, 1e-4], "i_alpha": [0.0, 0.0]}, 0))
    warm_up_vehicle()


@dataclass
class IdleLooks:
    """Whether an estimator whose queues just emptied looks again soon (IDLE_POLL ..
    IDLE_POLL_MAX) or sleeps on them at once. Looks pay where batches come in bursts (many axles
    published one after another: the next is caught without the inbox's hand-over) and cost a
    wake-up each where they do not (an axle or two: 10-15 % of a lone axle's CPU, benchmarks/
    soak.py --axles 1). So they are taken while they found a batch in at least LOOK_WORTH of the
    idle spells lately (a share decaying by LOOK_DECAY a spell), and in one spell of LOOK_PROBE
    regardless, to find out again."""

    share: float = 1.0  # of the idle spells lately whose looks found a batch
    spells: int = 0

    def begin(self) -> bool:
        """An idle spell begins: True to look in it."""
        self.spells += 1
        return self.share >= LOOK_WORTH or self.spells % LOOK_PROBE == 0

    def found(self, hit: bool) -> None:
        """What the looks of the spell found."""
        self.share += LOOK_DECAY * (float(hit) - self.share)


def work_ladder(config: EstimatorServiceConfig) -> WorkLadder | None:
    """The ladder of the axles' work, if the config lets it step down (a least estimate rate or
    filter rate below the configured one); it steps down before the estimator sheds (a quarter
    of max_lag at most)."""
    rungs = work_rungs(
        config.estimate_rate, config.estimator.filter_rate, config.min_estimate_rate, config.min_filter_rate
    )
    if len(rungs) == 1 or config.max_lag <= 0:  # max_lag 0: every batch at the configured work, however late
        return None
    return WorkLadder(rungs, min(config.step_down_lag, 0.25 * config.max_lag))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="adhesion estimate", description=__doc__)
    ap.add_argument("--vehicle", default="*", help="a vehicle's axles, or * for all")
    ap.add_argument(
        "--axles",
        action="append",
        metavar="KEYEXPR",
        help="the axles to serve, as Zenoh key expressions (repeatable): adhesion/train7/*, "
        "adhesion/*/axle1, adhesion/train7/**; instead of --vehicle",
    )
    ap.add_argument("--shard", metavar="I/N", help="serve only the axles whose name hashes to I of N (0 <= I < N)")
    ap.add_argument("--measurements", default="z2", choices=("z1", "z2", "z3"))
    add_filter_rate_option(
        ap,
        SERVICE_FILTER_RATE,
        f"filter steps per second at most, the samples between taken "
        f"as blocks (default {SERVICE_FILTER_RATE:g}; 0: every sample)",
    )
    add_setting_options(ap, EstimatorWork)
    add_bus_options(ap)
    add_bus_key_option(ap)
    ap.add_argument("--ready-file", metavar="FILE", help="written once the kernels are loaded and samples subscribed")
    ap.add_argument(
        "--vehicle-route",
        metavar="SCENARIO",
        help="a vehicle scenario whose line and start are the vehicles' route knowledge (docs/VEHICLE.md)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    try:
        key = key_from(args.key_file)
    except ValueError as exc:
        ap.error(str(exc))
    if key is None:
        log.warning(
            "no bus key (--key-file or $%s): sample batches are taken unchecked, and the sources "
            "refuse the torque limits this estimator publishes",
            KEY_ENV,
        )
    settings = EstimatorSettings(measurements=args.measurements, filter_rate=args.filter_rate or None)
    shard = None
    if args.shard:
        try:
            i, n = (int(v) for v in args.shard.split("/"))
        except ValueError:
            ap.error(f"--shard: I/N with integers, got {args.shard!r}")
        if not 0 <= i < n:
            ap.error(f"--shard: need 0 <= I < N, got {args.shard!r}")
        shard = (i, n)
    cfg = EstimatorServiceConfig(
        vehicle=args.vehicle,
        axles=tuple(args.axles or ()),
        shard=shard,
        bus_key=key,
        ready_file=args.ready_file,
        estimator=settings,
        vehicle_route=args.vehicle_route,
        **settings_given(args, EstimatorWork),
    )
    try:
        sample_patterns(cfg)
    except ValueError as exc:
        ap.error(str(exc))
    stop = threading.Event()
    with open_session(args) as session:
        try:
            EstimatorService(cfg, session).run(stop)
        except KeyboardInterrupt:
            stop.set()
    return 0
