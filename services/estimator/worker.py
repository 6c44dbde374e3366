"""One axle of the estimator service: its filter, its controller, its books and publishers."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from adhesion.detect import is_clear_of_low_adhesion, is_low_adhesion
from adhesion.estimators.online import OnlineEstimator
from adhesion.estimators.steps import (
    O_DETUNED,
    O_INCONSISTENT,
    O_LOG_MU0_STD,
    O_MU0_HIGH,
    O_MU0_LOW,
    O_MU_STD,
    O_MU_USED,
    O_MU_USED_STD,
    OUTPUT_INDEX,
)
from adhesion.params import Rig
from adhesion.readhesion import ReadhesionController
from services import bus
from services.bus.auth import signed_publisher
from services.bus.events import EventPublisher
from services.bus.sessions import Outbox, reliable_publisher
from services.estimator.backlog import LagClock, Rung, ShedRun, shed_detail
from services.estimator.config import STATUS_PERIOD, EstimatorServiceConfig

log = logging.getLogger("adhesion.estimator")
# the filter outputs an estimate message carries: (its field, the output's column) for its fields
# that are outputs
ESTIMATE_OUTPUTS = tuple(
    (name, OUTPUT_INDEX[name]) for name in bus.MESSAGE_FIELDS["estimate"] if name in OUTPUT_INDEX and name != "mu0"
)
# s of samples that one filter call takes at most when batches have queued up (handle_many): a
# command at least this often while the estimator catches up
MERGE_SECONDS = 0.05
JUMP_EVENTS = 20  # sequence jumps evented per worker; the rest are counted in its status only


def _seconds(first: bus.SampleBatch, last: bus.SampleBatch) -> float:
    """The span [s] from the first sample of one batch to the last of another."""
    return float(last.columns["t"][-1]) - float(first.columns["t"][0])


@dataclass
class AxleStats:
    batches: int = 0
    samples: int = 0
    malformed: int = 0
    estimates: int = 0
    commands: int = 0
    alarms: int = 0
    events: int = 0
    blanked: int = 0  # sample values that were infinite or out of range, taken as missing
    shed: int = 0  # batches taken in but not estimated: the estimator was behind by over max_lag


class AxleWorker:
    def __init__(
        self, vehicle: str, axle: str, rig: Rig, config: EstimatorServiceConfig, session: zenoh.Session | Outbox
    ):
        self.vehicle, self.axle, self.config = vehicle, axle, config
        self.online = OnlineEstimator(rig, config.estimator, config.conditions)
        self.control = ReadhesionController(rig, config.readhesion)
        self.tracker = bus.SequenceTracker()
        self.stats = AxleStats()
        signer = config.bus_key  # None: a bus without authentication (outside `adhesion up`)
        self.pub_estimate = signed_publisher(session, bus.key(vehicle, axle, "estimate"), signer)
        self.pub_command = reliable_publisher(session, bus.key(vehicle, axle, "command"), signer)
        self.pub_alarm = reliable_publisher(session, bus.key(vehicle, axle, "alarm"), signer)
        self.events = EventPublisher(session, vehicle, axle, signer)
        self.pub_status = signed_publisher(session, bus.key(vehicle, axle, "status"), signer)
        self._next_status_t = -math.inf
        self._unreported = False  # batches taken in since the last status
        self.last_batch_at = math.inf  # monotonic clock of the last batch taken in
        self.rig = rig
        self._next_estimate_t = -math.inf
        self._last_t = -math.inf
        self._low = False
        self._limit = math.inf
        self._seq = {"estimate": 0, "command": 0, "alarm": 0, "status": 0}
        self.shed_run = ShedRun()
        self._unread_run = False  # batches shed unread (shed_unread) since the last estimated
        self.lag = LagClock()  # how far its batches queue behind its source (the service reads it)
        # what it does now: the configured rates, unless the service's WorkLadder lowers them
        self.work = Rung(config.estimate_rate, config.estimator.filter_rate)
        self.parked = False  # not served now: its batches go to the books only (backlog.Admission)

    def _next(self, kind: str) -> int:
        self._seq[kind] += 1
        return self._seq[kind] - 1

    def publish_event(self, t: float, event: str, detail: str) -> None:
        self.events.put(t, event, detail)
        self.stats.events += 1
        log.info("%s/%s at t=%.4f s: %s (%s)", self.vehicle, self.axle, t, event, detail)

    def flush_status(self) -> None:
        """A status for what came in since the last one (the service calls this once an axle has
        gone quiet, so its final books are known: a source's last batch seldom ends a period)."""
        if self._unreported and math.isfinite(self._last_t):
            self.publish_status(self._last_t)

    def publish_status(self, t: float) -> None:
        """What this worker has taken in, up to and including the sample at t (accounting, soak tests)."""
        self._unreported = False
        tr = self.tracker
        self.pub_status.put(bus.encode_message(
            "status", self.vehicle, self.axle, self._next("status"), t=t, role="estimator",
            state="parked" if self.parked else "estimating",
            batches=self.stats.batches, samples=self.stats.samples, lost=tr.lost, duplicates=tr.duplicates,
            out_of_order=tr.out_of_order, malformed=self.stats.malformed, epochs=tr.epochs,
            faults=list(self.online.latest.faults),
            reinitialisations=self.online.reinitialisations, shed=self.stats.shed, estimates=self.stats.estimates,
            filter_rate=self.work.filter_rate, estimate_rate=self.work.estimate_rate,
        ))  # fmt: skip

    def _start_afresh(self, t: float, why: str) -> None:
        self.publish_event(t, "source_restart", f"{why}: filter started afresh")
        self._fresh_filter()

    def _fresh_filter(self) -> None:
        self.online = OnlineEstimator(self.rig, self.config.estimator, self.config.conditions)
        self.control = ReadhesionController(self.rig, self.config.readhesion)
        self._next_estimate_t = -math.inf
        self._step_filter_at_work_rate()

    def _step_filter_at_work_rate(self) -> None:
        rate = self.work.filter_rate
        self.online.filter.period = 0.0 if rate is None else 1.0 / rate

    def set_work(self, rung: Rung, event: str | None = None, detail: str = "") -> None:
        """Estimates at the rung's rate and filter steps at its rate from the next sample on (a
        step takes the samples since the last as a block: none is lost); with ``event``, said so."""
        self.work = rung
        self._step_filter_at_work_rate()
        if event is not None:
            self.publish_event(self._event_t(), event, detail)

    def set_parked(self, parked: bool, detail: str) -> None:
        """Parked (its batches counted, not estimated, and no command: its source's gate lapses to
        the drive's safe limit) or served again, with a fresh filter since the samples between
        are gone; said by an event either way."""
        self.parked = parked
        self.publish_event(self._event_t(), "axle_parked" if parked else "axle_admitted", detail)
        if not parked:
            self.shed_run.end()  # the event above says what was missed
            self._fresh_filter()

    def park(self, batches: list[bus.SampleBatch]) -> None:
        """Batches of a parked axle: in the books (as shed) and its status, nothing more."""
        taken = [b for b in batches if self._admit(b)]
        self.stats.shed += len(taken)
        self._unreported = self._unreported or bool(taken)  # its final books once it goes quiet
        self.last_batch_at = time.monotonic()
        if taken:
            self._status_if_due(self._last_t)

    def _event_t(self) -> float:
        """The time of an event of the service's (its newest sample's; 0 before any)."""
        return self._last_t if math.isfinite(self._last_t) else 0.0

    def _status_if_due(self, t: float) -> None:
        """A status at t, if STATUS_PERIOD of sample time has passed since the last."""
        if t >= self._next_status_t:
            self._next_status_t = t + STATUS_PERIOD
            self.publish_status(t)

    def shed(self, batches: list[bus.SampleBatch], lag: float) -> None:
        """Batches taken in but not estimated, the first lag s behind its source (over max_lag):
        in the books, and said at the start of a run of them; the filter starts afresh on the
        next batch estimated, since the samples between are gone."""
        taken = [b for b in batches if self._admit(b)]
        if self.shed_run.add(taken):
            self.publish_event(float(taken[0].columns["t"][0]), "overload_shed", shed_detail(lag, self.config.max_lag))
        self.stats.shed += len(taken)

    def shed_unread(self, n: int) -> None:
        """n batches of this axle shed unread (over its share of a congested pass): in the books,
        said once at the start of a run of them; the filter starts afresh on the next estimated,
        since the samples between are gone."""
        self.stats.shed += n
        if not self._unread_run:
            self._unread_run = True
            self.publish_event(
                self._event_t(),
                "overload_shed",
                f"{n} batches over this axle's share of a congested estimator, shed unread",
            )

    def handle(self, batch: bus.SampleBatch) -> None:
        """One batch of this axle: the filter, then estimates, alarm, status and command out."""
        self.handle_many([batch])

    def handle_many(self, batches: list[bus.SampleBatch]) -> None:
        """This axle's batches in the order they came, each counted and checked as one, run
        through the filter together where they follow one another (one call, one command for the
        latest), since the filter's result does not depend on how its samples are batched: an
        estimator that has fallen behind pays its fixed cost per batch once for all it catches
        up on. A restart, a new epoch, time going back or other columns split the run; so does
        MERGE_SECONDS of samples, which bounds the time between commands."""
        run: list[bus.SampleBatch] = []
        for batch in batches:
            if run and (
                self._starts_afresh(batch)
                or batch.columns.keys() != run[0].columns.keys()
                or _seconds(run[0], batch) > MERGE_SECONDS
            ):
                self._run(run)
                run = []
            if self._admit(batch):
                run.append(batch)
        if run:
            self._run(run)

    def _starts_afresh(self, batch: bus.SampleBatch) -> bool:
        """Whether _admit will start the filter afresh on this batch (so the run before it is
        served by the filter it belongs to)."""
        if self.tracker.last is None:
            return False
        return (
            batch.sequence == 0
            or self.tracker.starts_epoch(batch.sequence)
            or float(batch.columns["t"][0]) < self._last_t
        )

    def _admit(self, batch: bus.SampleBatch) -> bool:
        """The books of one batch; False if it is dropped (a duplicate or late). A batch that
        begins a new run of its source (numbered 0 again, a new epoch, time back) starts the
        filter afresh."""
        t0 = float(batch.columns["t"][0])
        restarted = self.tracker.last is not None and batch.sequence == 0
        if restarted:
            # a source numbers its batches from 0: a 0 after others is a new run
            self._start_afresh(t0, f"batch 0 after {self.tracker.last}")
            self.tracker = bus.SequenceTracker()
        if not self.tracker.accept(batch.sequence):
            if self.tracker.jumped and self.tracker.jumps <= JUMP_EVENTS:
                self.publish_event(
                    t0,
                    "sequence_jump",
                    f"batch {batch.sequence} after {self.tracker.last}: held "
                    f"out until {bus.EPOCH_EVIDENCE} in a row prove a new epoch",
                )
            return False
        if self.tracker.new_epoch:
            self.publish_event(t0, "source_epoch", f"batch {batch.sequence}: its numbers jumped, a new epoch")
            self._start_afresh(t0, "new epoch")
        elif t0 < self._last_t and not restarted:
            self._start_afresh(t0, f"time went back from {self._last_t:.4f} s to {t0:.4f} s")
        self.stats.batches += 1
        self.stats.samples += batch.rows
        self.stats.blanked += batch.blanked
        self._last_t = float(batch.columns["t"][-1])
        return True

    def _run(self, run: list[bus.SampleBatch]) -> None:
        resumed = self.shed_run.end()
        if resumed:
            self.publish_event(float(run[0].columns["t"][0]), "overload_resumed", resumed)
            self._fresh_filter()
        if self._unread_run:
            self._unread_run = False
            self._fresh_filter()
        columns = run[0].columns if len(run) == 1 else bus.joined_columns(run)
        out = self.online.process(columns)
        t = np.asarray(columns["t"], float)
        for e in self.online.pop_events():
            self.publish_event(e.t, e.event, e.detail)
        self._publish_estimates(t, out)
        self._publish_alarm()
        self._unreported = True
        self.last_batch_at = time.monotonic()
        self._status_if_due(float(t[-1]))
        if self.config.control:
            self._publish_command()

    def _publish_estimates(self, t: np.ndarray, out: np.ndarray) -> None:
        """Estimates at estimate_rate from a batch's outputs (no NaN on the wire: null)."""
        period = 1.0 / self.work.estimate_rate
        latest = self.online.latest
        # the first sample due (most batches: their first, and then no other)
        k = 0 if t[0] >= self._next_estimate_t else int(np.searchsorted(t, self._next_estimate_t))
        while k < len(t):
            self._next_estimate_t = t[k] + period
            row = out[k].tolist()  # Python floats: quicker to pick and to encode than numpy's scalars
            condition, certainty = self.online.condition_at(k)
            low, high = row[O_MU0_LOW], row[O_MU0_HIGH]
            tested_low, tested_high, tested_t = self.online.tested_at(k)
            self.pub_estimate.put(bus.encode_message(
                "estimate", self.vehicle, self.axle, self._next("estimate"), t=t[k],
                **{name: row[i] for name, i in ESTIMATE_OUTPUTS},
                mu0=math.sqrt(low * high) if low > 0.0 and high > 0.0 else None,  # NaN compares false
                mu0_low=low, mu0_high=high, log_mu0_std=row[O_LOG_MU0_STD], mu_used=row[O_MU_USED],
                mu_used_std=row[O_MU_USED_STD], tested_low=tested_low, tested_high=tested_high,
                tested_age=max(0.0, t[k] - tested_t) if tested_t == tested_t else None,
                condition=condition, certainty=certainty, mu_std=row[O_MU_STD],
                inconsistent=row[O_INCONSISTENT] == 1.0, detuned=row[O_DETUNED] == 1.0, degraded=latest.degraded,
                faults=list(latest.faults), torque_limit=self._limit if self.config.control else None,
            ))  # fmt: skip
            self.stats.estimates += 1
            if t[-1] < self._next_estimate_t:
                break
            k += int(np.searchsorted(t[k:], self._next_estimate_t))

    def _publish_alarm(self) -> None:
        """Low adhesion begins where every band the interval admits is low adhesion and ends where
        none is; the alarm carries the word and the interval it was raised or cleared on."""
        latest = self.online.latest
        word, conditions = latest.condition, self.config.conditions
        low = is_low_adhesion(word, conditions) if not self._low else not is_clear_of_low_adhesion(word, conditions)
        if low != self._low:
            self.pub_alarm.put(bus.encode_message(
                "alarm", self.vehicle, self.axle, self._next("alarm"), t=latest.t,
                event="onset" if low else "clearance", condition=word, certainty=latest.certainty,
                mu_low=latest.mu0_low, mu_high=latest.mu0_high,
            ))  # fmt: skip
            self._low = low
            self.stats.alarms += 1

    def _publish_command(self) -> None:
        """The slip loop's set point and torque ceiling from the latest estimate, signed with the
        run's key."""
        latest = self.online.latest
        # a limit above the motor's own is none: the drive's limit, which a source accepts
        # with no set point (fallback) the drive's loop holds its own conservative creepage
        cmd = self.control.command(latest.t, latest)
        limit = self._limit = min(cmd.torque_limit, self.rig.motor.torque_limit)
        setpoint = cmd.creepage_setpoint if math.isfinite(cmd.creepage_setpoint) else None
        payload = bus.encode_message(
            "command",
            self.vehicle,
            self.axle,
            self._next("command"),
            t=latest.t,
            torque_limit=limit,
            creepage_setpoint=setpoint,
            status=cmd.status,
            issuer=self.config.identity,
        )
        self.pub_command.put(payload)
        self.stats.commands += 1

    def close(self) -> None:
        for p in (self.pub_estimate, self.pub_command, self.pub_alarm, self.events, self.pub_status):
            p.undeclare()
