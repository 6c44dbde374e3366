"""One vehicle of the estimator service (docs/VEHICLE.md): its batches on the "car" axle in;
per axle an estimate, an alarm where it slips on low adhesion (with its place on the line)
and a signed torque limit out; the car's speed and position as the "car" axle's estimate.

The library does the work: the car's speed filter batch by batch
(adhesion.vehicle_control.OnlineVehicleSpeed), each axle's state on it
(adhesion.vehicle_adhesion.axle_states, the formulas a replay uses) and the per-axle limiter
(AxleLimiter: fail safe while the speed cannot tell a slip).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import zenoh

from adhesion.detect import CERTAINTY_OF_WORD
from adhesion.vehicle import N_AXLES, load_vehicle
from adhesion.vehicle_adhesion import (
    CAR_INPUTS,
    axle_states,
    drive_torque_column,
    lagged_loads,
    missing_vehicle_columns,
    rail_forces,
)
from adhesion.vehicle_control import AxleLimiter, OnlineVehicleSpeed
from adhesion.vehicle_sim import axle_column, load_vehicle_scenario
from services import bus
from services.bus.auth import signed_publisher
from services.bus.events import EventPublisher
from services.bus.sessions import Outbox, reliable_publisher
from services.estimator.backlog import LagClock, ShedRun, shed_detail
from services.estimator.config import STATUS_PERIOD, EstimatorServiceConfig
from services.estimator.worker import AxleStats

log = logging.getLogger("adhesion.estimator")
CLEAR_AFTER = 2.0  # s of sample time without low adhesion before an axle's alarm clears


def warm_up_vehicle() -> None:
    """Compile (or load from numba's cache) the vehicle's speed filter on a still, synthetic
    batch: the service does this before its first real batch, as for a rig's filter."""
    model = load_vehicle()
    n = 40
    cols = {"t": np.arange(n) / model.sampling.rate, "acceleration": np.zeros(n), "radar_speed": np.full(n, 10.0)}
    for k in range(1, N_AXLES + 1):
        cols[axle_column(k, "t_e_drive")] = np.zeros(n)
        cols[axle_column(k, "omega_motor")] = np.full(n, 10.0 / (model.axle.wheel_radius / model.axle.gear_ratio))
    speed = OnlineVehicleSpeed(model)
    speed.process({k: v[: n // 2] for k, v in cols.items()})
    speed.process({k: v[n // 2 :] for k, v in cols.items()})


class VehicleWorker:
    """A vehicle's estimates, alarms and commands from its "car" batches."""

    def __init__(self, vehicle: str, config: EstimatorServiceConfig, session: zenoh.Session | Outbox):
        self.name, self.config = vehicle, config
        route = load_vehicle_scenario(config.vehicle_route) if config.vehicle_route else None
        self.model = route.vehicle if route is not None else load_vehicle()
        self._route = (route.gradient_positions, route.gradients, route.start_position) if route else (None, None, None)
        self.stats = AxleStats()
        self.tracker = bus.SequenceTracker()
        self.last_batch_at = math.inf
        self.shed_run = ShedRun()
        self.lag = LagClock()  # how far its batches queue behind its source (the service reads it)
        self.parked = False  # a vehicle's filters are always served (Admission parks axles)
        self._reset()
        self.demand = 0.0
        signer = config.bus_key  # None: a bus without authentication (outside `adhesion up`)
        axles = range(1, N_AXLES + 1)
        self.pubs = {k: signed_publisher(session, bus.key(vehicle, f"axle{k}", "estimate"), signer) for k in axles}
        self.pub_car = signed_publisher(session, bus.key(vehicle, bus.CAR, "estimate"), signer)
        self.pub_command = {
            k: reliable_publisher(session, bus.key(vehicle, f"axle{k}", "command"), signer) for k in axles
        }
        self.pub_alarm = {k: reliable_publisher(session, bus.key(vehicle, f"axle{k}", "alarm"), signer) for k in axles}
        self.pub_status = signed_publisher(session, bus.key(vehicle, bus.CAR, "status"), signer)
        self.events = EventPublisher(session, vehicle, bus.CAR, signer)
        self._seq: dict[str, int] = {}
        self._next_status_t = -math.inf
        self._last_t, self._unreported = -math.inf, False

    def _reset(self, position: float | None = None) -> None:
        """The filters afresh; the car's position from ``position`` [m] where it is known (the
        same run resumed), else from the route's start (or GPS)."""
        g_pos, g_val, start = self._route
        self.speed = OnlineVehicleSpeed(self.model, None, g_pos, g_val, start if position is None else position)
        self.limiter = AxleLimiter(self.model)
        self.loads: np.ndarray | None = None
        self.prev: tuple[float, np.ndarray] | None = None  # (mean time, mean motor speeds) of the last batch
        self.low = [False] * N_AXLES  # an axle's low-adhesion alarm in force
        self.low_since_t = [-math.inf] * N_AXLES  # s, the last time it found low adhesion ...
        self.low_at = [math.nan] * N_AXLES  # ... and where [m]

    def _carried_position(self, t: float) -> float | None:
        """Where the car is at sample time t [s]: its last estimate run on at its last speed."""
        last = self.speed.last
        p, v = last.get("position", math.nan), last.get("speed", math.nan)
        if not (math.isfinite(p) and math.isfinite(v) and math.isfinite(self._last_t)):
            return None
        return p + v * max(0.0, t - self._last_t)

    def _next(self, what: str) -> int:
        self._seq[what] = self._seq.get(what, -1) + 1
        return self._seq[what]

    def _admit(self, batch: bus.SampleBatch) -> bool:
        """The batch's number in the books; False if it is dropped (a duplicate or late). Batch 0
        after others is a new run of the source: the filters start afresh."""
        if self.tracker.last is not None and batch.sequence == 0:
            self.events.put(float(batch.columns["t"][0]), "source_restart", "batch 0 again: the filters started afresh")
            self._reset()
            self.tracker = bus.SequenceTracker()
        return self.tracker.accept(batch.sequence)

    def handle(self, batch: bus.SampleBatch) -> None:
        cols = batch.columns
        if not self._admit(batch):
            return
        resumed = self.shed_run.end()
        if resumed:
            self.events.put(float(cols["t"][0]), "overload_resumed", resumed)
            # the same run goes on: the car has run on over the batches shed, at about its last
            # speed; from the route's start it would place what it finds next kilometres behind
            self._reset(self._carried_position(float(cols["t"][0])))
        missing = missing_vehicle_columns(cols)  # currents and voltages are optional, as on a train's logger
        if missing:
            raise bus.CodecError(f"a vehicle batch without {missing!r}")
        self.stats.batches += 1
        self.stats.samples += batch.rows
        self.last_batch_at = time.monotonic()
        last = self.speed.process(cols)
        # the torque the driver asks of each axle [N m]
        effort = abs(float(np.nanmean(cols["effort"]))) if "effort" in cols else 0.0
        self.demand = effort * self.model.motor.torque_limit
        t = np.asarray(cols["t"], float)
        t_mean = float(t.mean())
        w = np.array([[np.nanmean(cols[axle_column(k, "omega_motor")])] for k in range(1, N_AXLES + 1)])
        tq = np.array([[np.nanmean(cols[drive_torque_column(cols, k)])] for k in range(1, N_AXLES + 1)])
        wdot = np.zeros_like(w) if self.prev is None else (w - self.prev[1]) / max(t_mean - self.prev[0], 1e-6)
        self.prev = (t_mean, w)
        car = {
            name: np.array([float(np.mean(self.speed.columns[name]))])
            for name in CAR_INPUTS
            if name in self.speed.columns
        }
        g_pos, g_val, _ = self._route
        loads, self.loads = lagged_loads(
            rail_forces(self.model, tq, wdot),
            car["position"],
            self.model,
            g_pos,
            g_val,
            float(t[-1] - t[0]) + 1.0 / self.model.sampling.rate,
            self.loads,
        )
        axles = axle_states(self.model, w, tq, wdot, loads, car, conditions=self.model.condition_bands)
        now_t = float(t[-1])
        self._publish(now_t, last, car, axles, tq[:, 0])
        if self.config.control:
            self._command(now_t, cols, last)
        self._last_t, self._unreported = now_t, True
        if now_t >= self._next_status_t:
            self._next_status_t = now_t + STATUS_PERIOD
            self._status(now_t)

    def _status(self, t: float) -> None:
        """What this worker has taken in, up to the sample at t (accounting, soak tests)."""
        self._unreported = False
        self.pub_status.put(bus.encode_message(
            "status", self.name, bus.CAR, self._next("status"), t=t, state="estimating", role="estimator",
            batches=self.stats.batches, samples=self.stats.samples, lost=self.tracker.lost,
            duplicates=self.tracker.duplicates, out_of_order=self.tracker.out_of_order,
            malformed=self.stats.malformed, epochs=self.tracker.epochs, shed=self.stats.shed,
            estimates=self.stats.estimates))  # fmt: skip

    def _publish(self, t: float, last: dict, car: dict, axles: dict, torque: np.ndarray) -> None:
        speed, speed_std = car["speed"][0], car["speed_std"][0]
        self.pub_car.put(bus.encode_message(
            "estimate", self.name, bus.CAR, self._next("car"), t=t, mu0=None, mu=None, creepage=None,
            creep_force=None, t_e=None, t_load=None, omega_roller=speed, condition="unknown", certainty="unknown",
            speed=speed, speed_std=speed_std, position=car["position"][0], position_std=car["position_std"][0],
            all_axles_slip=bool(last["all_axles_slip"] > 0)))  # fmt: skip
        for k, a in axles.items():
            lo, hi = float(a["mu0_low"][0]), float(a["mu0_high"][0])
            log_std = 0.25 * math.log(hi / lo) if math.isfinite(hi) and lo > 0.0 else None
            word = str(a["condition"][0])
            slipping = bool(a["slipping"][0])
            mu = 0.5 * (a["mu_slip_low"][0] + a["mu_slip_high"][0]) if slipping else None
            self.pubs[k].put(bus.encode_message(
                "estimate", self.name, f"axle{k}", self._next(f"axle{k}"), t=t, mu0=a["mu0"][0], log_mu0_std=log_std,
                mu=mu,
                creepage=a["creepage"][0], creep_force=a["creep_force"][0], t_e=torque[k - 1], t_load=None,
                omega_roller=speed, condition=word, certainty=CERTAINTY_OF_WORD[word],
                mu0_low=lo, mu0_high=hi, mu_used=abs(a["mu_used"][0]), mu_used_std=a["mu_used_std"][0],
                low_adhesion=bool(a["low_adhesion"][0]),
                speed=speed, speed_std=speed_std, position=a["position"][0], position_std=a["position_std"][0],
                torque_limit=float(self.limiter.limits[k - 1]) if self.config.control else None))  # fmt: skip
            self.stats.estimates += 1
            self._alarm(k, t, a)

    def _alarm(self, k: int, t: float, a: dict) -> None:
        """Onset when axle k slips on low adhesion; clearance once it has not for CLEAR_AFTER, or
        carries more than a wet rail can: placed where it last found low adhesion (the stretch's
        end), not where the wait ended. A wheel held at its peak by the limiter flickers across
        the slip threshold; the wait keeps that one stretch."""
        i = k - 1
        # low adhesion: slipping on it, or (under control) held by the limiter below what the
        # driver asks, for the wheel's slip, while the axle carries less than a wet rail can (the
        # wheel kept at its peak); a limit at the safe fallback (the speed unknown) or climbing
        # back from it is no evidence of the rail
        mu_hi = abs(a["mu_used"][0]) + 2 * a["mu_used_std"][0]
        limited = self.config.control and bool(self.limiter.slip_cut[i]) and self.limiter.limits[i] < 0.9 * self.demand
        low = bool(a["low_adhesion"][0]) or (limited and mu_hi < self.model.condition_bands.wet_above)
        if low:
            self.low_since_t[i] = t
            self.low_at[i] = float(a["position"][0])
        if low and not self.low[i]:
            self.low[i] = True
            lo, hi = a["mu_slip_low"][0], a["mu_slip_high"][0]
            if not math.isfinite(hi):  # held at its peak: the adhesion used is what the rail gives
                lo, hi = max(abs(a["mu_used"][0]) - 2 * a["mu_used_std"][0], 0.0), mu_hi
            self._put_alarm(k, t, "onset", float(a["position"][0]), lo, hi)
            return
        carries = a["mu_used"][0] - 2 * a["mu_used_std"][0] > self.model.condition_bands.wet_above
        if self.low[i] and not low and (t - self.low_since_t[i] >= CLEAR_AFTER or carries):
            self.low[i] = False
            self._put_alarm(
                k, t, "clearance", self.low_at[i], a["mu0_low"][0], a["mu0_high"][0], str(a["condition"][0])
            )

    def _put_alarm(
        self, k: int, t: float, event: str, position: float, mu_low, mu_high, word: str = "low_or_very_low"
    ) -> None:
        """An alarm placed on the line; its word: what the slip found (onset), what the axle's
        interval shows at the clearance."""
        self.pub_alarm[k].put(bus.encode_message(
            "alarm", self.name, f"axle{k}", self._next(f"alarm{k}"), t=t, event=event,
            condition=word, certainty=CERTAINTY_OF_WORD[word], position=position,
            mu_low=mu_low, mu_high=mu_high))  # fmt: skip
        self.stats.alarms += 1

    def _command(self, t: float, cols: dict, last: dict) -> None:
        limits = self.limiter.step(cols, last, float(cols["t"][-1] - cols["t"][0]) + 1.0 / self.model.sampling.rate)
        unknown = self.limiter.held_safe and limits.max() <= self.limiter.safe
        status = "fallback: speed unknown" if unknown else "estimate"
        for k in range(1, N_AXLES + 1):
            payload = bus.encode_message(
                "command",
                self.name,
                f"axle{k}",
                self._next(f"command{k}"),
                t=t,
                torque_limit=float(limits[k - 1]),
                status=status,
                issuer=self.config.identity,
            )
            self.pub_command[k].put(payload)
            self.stats.commands += 1

    def shed(self, batches: list[bus.SampleBatch], lag: float) -> None:
        """Batches taken in but not estimated (AxleWorker.shed): the car's filters start afresh
        on the next batch estimated."""
        taken = [b for b in batches if self._admit(b)]
        if self.shed_run.add(taken):
            self.events.put(float(taken[0].columns["t"][0]), "overload_shed", shed_detail(lag, self.config.max_lag))
        self.stats.batches += len(taken)
        self.stats.samples += sum(b.rows for b in taken)
        self.stats.shed += len(taken)

    def flush_status(self) -> None:
        """The final books once the car has gone quiet (its last batch seldom ends a period)."""
        if self._unreported:
            self._status(self._last_t)

    def close(self) -> None:
        for p in (
            *self.pubs.values(),
            self.pub_car,
            *self.pub_command.values(),
            *self.pub_alarm.values(),
            self.pub_status,
            self.events,
        ):
            p.undeclare()
