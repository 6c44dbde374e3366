"""Estimator service: sample batches of one or many axles in; estimates (decimated), torque-limit
commands and low-adhesion alarms out. The library's OnlineEstimator and ReadhesionController
do the work; this module only moves bytes.

A malformed batch is counted and dropped; gaps, duplicates and reordering are counted by
sequence number; estimates carry no NaN (null on the wire).
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from adhesion.detect import ConditionSettings
from adhesion.estimators import EstimatorSettings
from adhesion.estimators.online import OnlineEstimator, warm_up
from adhesion.params import Rig, load_rig
from adhesion.readhesion import ReadhesionController, ReadhesionSettings
from services import bus
from services.zsession import reliable_publisher, session_config

log = logging.getLogger("adhesion.estimator")
STATUS_PERIOD = 0.5  # s of sample time between status messages of an axle
# batches held for the worker. Deep on purpose: once it stays full the bus holds the sources back
# only for a while and then drops (1 000 lost 616 batches in a 2-minute soak of 8 axles)
QUEUE_BATCHES = 10_000
IDLE_POLL = 0.0002  # s between looks at an empty queue


@dataclass
class EstimatorServiceConfig:
    vehicle: str = "*"  # a vehicle name, or * for all
    identity: str = "estimator"  # issuer written into commands
    estimate_rate: float = 100.0  # Hz of published estimates
    control: bool = True  # publish torque-limit commands
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    conditions: ConditionSettings = field(default_factory=ConditionSettings)
    readhesion: ReadhesionSettings = field(default_factory=ReadhesionSettings)


@dataclass
class AxleStats:
    batches: int = 0
    samples: int = 0
    malformed: int = 0
    estimates: int = 0
    commands: int = 0
    alarms: int = 0
    events: int = 0


class AxleWorker:
    def __init__(self, vehicle: str, axle: str, rig: Rig, config: EstimatorServiceConfig, session: zenoh.Session):
        self.vehicle, self.axle, self.config = vehicle, axle, config
        self.online = OnlineEstimator(rig, config.estimator, config.conditions)
        self.control = ReadhesionController(rig, config.readhesion)
        self.tracker = bus.SequenceTracker()
        self.stats = AxleStats()
        self.pub_estimate = session.declare_publisher(bus.key(vehicle, axle, "estimate"))
        self.pub_command = reliable_publisher(session, bus.key(vehicle, axle, "command"))
        self.pub_alarm = reliable_publisher(session, bus.key(vehicle, axle, "alarm"))
        self.pub_event = reliable_publisher(session, bus.key(vehicle, axle, "event"))
        self.pub_status = session.declare_publisher(bus.key(vehicle, axle, "status"))
        self._next_status_t = -math.inf
        self.rig = rig
        self._next_estimate_t = -math.inf
        self._last_t = -math.inf
        self._low = False
        self._limit = math.inf
        self._seq = {"estimate": 0, "command": 0, "alarm": 0, "event": 0, "status": 0}

    def _next(self, kind: str) -> int:
        self._seq[kind] += 1
        return self._seq[kind] - 1

    def publish_event(self, t: float, event: str, detail: str) -> None:
        self.pub_event.put(bus.encode_message("event", self.vehicle, self.axle, self._next("event"), t=t,
                                              event=event, detail=detail))  # fmt: skip
        self.stats.events += 1
        log.info("%s/%s at t=%.4f s: %s (%s)", self.vehicle, self.axle, t, event, detail)

    def publish_status(self, t: float) -> None:
        """What this worker has taken in, up to and including the sample at t (accounting, soak tests)."""
        tr = self.tracker
        self.pub_status.put(bus.encode_message(
            "status", self.vehicle, self.axle, self._next("status"), t=t, state="estimating", role="estimator",
            batches=self.stats.batches, samples=self.stats.samples, lost=tr.lost, duplicates=tr.duplicates,
            out_of_order=tr.out_of_order, malformed=self.stats.malformed, faults=list(self.online.latest.faults),
            reinitialisations=self.online.reinitialisations,
        ))  # fmt: skip

    def _source_restarted(self, batch: bus.SampleBatch) -> bool:
        # a source numbers its batches from 0 and its times increase; either going back is a new run
        t0 = float(batch.columns["t"][0])
        return self.tracker.last is not None and (batch.sequence == 0 or t0 < self._last_t)

    def handle(self, batch: bus.SampleBatch) -> None:
        if self._source_restarted(batch):
            self.publish_event(float(batch.columns["t"][0]), "source_restart",
                               f"batch {batch.sequence} after {self.tracker.last}: filter started afresh")  # fmt: skip
            self.tracker = bus.SequenceTracker()
            self.online = OnlineEstimator(self.rig, self.config.estimator, self.config.conditions)
            self.control = ReadhesionController(self.rig, self.config.readhesion)
            self._next_estimate_t = -math.inf
        if not self.tracker.accept(batch.sequence):
            return
        self.stats.batches += 1
        self.stats.samples += batch.rows
        out = self.online.process(batch.columns)
        t = np.asarray(batch.columns["t"], float)
        self._last_t = float(t[-1])
        for e in self.online.pop_events():
            self.publish_event(e.t, e.event, e.detail)
        period = 1.0 / self.config.estimate_rate
        words = self.online.conditions
        for k in range(len(t)):
            if t[k] >= self._next_estimate_t:
                self._next_estimate_t = t[k] + period
                row = out[k]
                self.pub_estimate.put(bus.encode_message(
                    "estimate", self.vehicle, self.axle, self._next("estimate"), t=t[k], mu0=row[0],
                    mu0_std=row[8], mu=row[1], creepage=row[2], creep_force=row[3], t_e=row[4], t_load=row[5],
                    omega_roller=row[6], condition=str(words[k]), degraded=self.online.latest.degraded,
                    faults=list(self.online.latest.faults), torque_limit=self._limit if self.config.control else None,
                ))  # fmt: skip
                self.stats.estimates += 1
        latest = self.online.latest
        low = latest.condition in self.config.conditions.low_adhesion
        if low != self._low and (low or latest.condition != "unknown"):
            self.pub_alarm.put(bus.encode_message(
                "alarm", self.vehicle, self.axle, self._next("alarm"), t=latest.t,
                event="onset" if low else "clearance", condition=latest.condition,
            ))  # fmt: skip
            self._low = low
            self.stats.alarms += 1
        if t[-1] >= self._next_status_t:
            self._next_status_t = t[-1] + STATUS_PERIOD
            self.publish_status(float(t[-1]))
        if self.config.control:
            limit = self._limit = self.control.update(latest.t, latest)
            self.pub_command.put(bus.encode_message(
                "command", self.vehicle, self.axle, self._next("command"), t=latest.t, torque_limit=limit,
                status=self.control.status, issuer=self.config.identity,
            ))  # fmt: skip
            self.stats.commands += 1

    def close(self) -> None:
        for p in (self.pub_estimate, self.pub_command, self.pub_alarm, self.pub_event, self.pub_status):
            p.undeclare()


class EstimatorService:
    """Subscribes to the samples of every axle of a vehicle (or of all) and serves each in turn."""

    def __init__(self, config: EstimatorServiceConfig, session: zenoh.Session, rig: Rig | None = None):
        self.config = config
        self.session = session
        self.rig = rig or load_rig()
        self.workers: dict[tuple[str, str], AxleWorker] = {}
        self.malformed = 0
        self._sub = None
        self.ready = threading.Event()  # set once the kernels are loaded and the samples subscribed

    def _decode(self, sample):
        try:
            vehicle, axle, _ = bus.parse_key(str(sample.key_expr))
            return vehicle, axle, bus.decode_samples(sample.payload.to_bytes())
        except bus.CodecError as exc:
            self.malformed += 1
            log.warning("sample batch dropped: %s", exc)
            return None

    def run(self, stop: threading.Event) -> None:
        started = time.monotonic()
        warm_up(self.rig, self.config.estimator)  # before the first batch waits on a compiler
        log.info("kernels ready in %.2f s", time.monotonic() - started)
        pattern = f"adhesion/{self.config.vehicle}/*/samples"
        # pulled from zenoh's own queue by this thread: no Python callback on zenoh's threads, so
        # the two do not contend for the interpreter at every batch (about a third less CPU)
        self._sub = self.session.declare_subscriber(pattern, zenoh.handlers.FifoChannel(QUEUE_BATCHES))
        self.ready.set()
        try:
            while True:
                sample = self._sub.try_recv()
                if sample is None:
                    if stop.is_set():
                        break
                    stop.wait(IDLE_POLL)
                    continue
                item = self._decode(sample)
                if item is None:
                    continue
                vehicle, axle, batch = item
                worker = self.workers.get((vehicle, axle))
                if worker is None:
                    worker = self.workers[(vehicle, axle)] = AxleWorker(vehicle, axle, self.rig, self.config,
                                                                        self.session)  # fmt: skip
                try:
                    worker.handle(batch)
                except Exception:  # one axle's bad batch must not stop the others
                    worker.stats.malformed += 1
                    log.exception("batch of %s/%s could not be processed", vehicle, axle)
        finally:
            self._sub.undeclare()
            for w in self.workers.values():
                w.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="adhesion estimate", description=__doc__)
    ap.add_argument("--vehicle", default="*")
    ap.add_argument("--measurements", default="z2", choices=("z1", "z2", "z3"))
    ap.add_argument("--no-control", action="store_true")
    ap.add_argument("--connect", action="append")
    ap.add_argument("--zenoh-config")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    cfg = EstimatorServiceConfig(vehicle=args.vehicle, control=not args.no_control,
                                 estimator=EstimatorSettings(measurements=args.measurements))  # fmt: skip
    stop = threading.Event()
    with zenoh.open(session_config("client", connect=args.connect, config_file=args.zenoh_config)) as session:
        try:
            EstimatorService(cfg, session).run(stop)
        except KeyboardInterrupt:
            stop.set()
    return 0
