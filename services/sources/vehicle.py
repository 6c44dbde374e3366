"""The vehicle source: a vehicle scenario (docs/VEHICLE.md) run in real time (or N times
faster) and published as one batch per 10 ms on ``adhesion/<vehicle>/car/samples``, every
axle's signals and the car's sensors together, applying the torque limits that come back on
each axle's ``command`` key (adhesion/<vehicle>/axle<k>/command).

Commands take the same path as a rig's (CommandGate): refused unless signed with the run's
key by the configured issuer, fresh and within the drive's limit. While a command path is
configured and an axle has no fresh command, that axle runs at the safe limit (the torque of
safe_mu adhesion on its load): fail safe, never "no limit".
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from adhesion.vehicle import N_AXLES
from adhesion.vehicle_control import safe_torque_limit
from adhesion.vehicle_sim import VehicleSimulator, load_vehicle_scenario
from services import bus
from services.bus.auth import BusKey, key_from, signed_publisher
from services.bus.events import EventPublisher
from services.bus.sessions import reliable_publisher
from services.sources.base import CommandGate, SourceStats


@dataclass
class VehicleSourceConfig:
    vehicle: str = "train1"
    scenario: str = "vehicle_autumn"
    overrides: dict = field(default_factory=dict)
    batch: float = 0.01  # s of samples per message
    speed: float = 1.0  # x real time; inf: as fast as the bus takes them
    accept_commands_from: str = "estimator"
    command_timeout: float = 0.5  # s without a fresh command after which an axle lapses to the safe limit
    max_command_age: float = 0.1  # s of sample time
    bus_key: BusKey | None = None  # the run's key: signs what it publishes; commands without its tag are refused
    commanded: bool = True  # False: no re-adhesion control in this run, commands refused
    start_delay: float = 0.0  # s of wall time before the car sets off (a later train on the same line)


class VehicleSource:
    def __init__(self, config: VehicleSourceConfig, session: zenoh.Session):
        self.config = config
        self.session = session
        self.scenario = load_vehicle_scenario(config.scenario, config.overrides)
        self.sim = VehicleSimulator(self.scenario)
        self.stats = SourceStats()
        veh = self.scenario.vehicle
        drive_max = veh.motor.torque_limit
        safe = safe_torque_limit(veh)
        self.gates = [CommandGate(config.vehicle, f"axle{k}", config.accept_commands_from, self.stats,
                                  config.bus_key, drive_max, safe, config.command_timeout,
                                  config.max_command_age, on_change=self._event, commanded=config.commanded)
                      for k in range(1, N_AXLES + 1)]  # fmt: skip
        self._events: EventPublisher | None = None
        self.samples_key = bus.key(config.vehicle, bus.CAR, "samples")
        self.status_key = bus.key(config.vehicle, bus.CAR, "status")

    def _event(self, event: str, detail: str) -> None:
        if self._events is not None:
            self._events.put(self.gates[0].published_t, event, detail)

    def limits(self) -> np.ndarray:
        """Each axle's limit in force [N m]: its command's, the safe limit, or (no command path) none."""
        out = np.array([g.in_force()[0] for g in self.gates])
        self.stats.limits_applied += int(np.isfinite(out).all())
        if self.gates[0].commanded and not np.isfinite(out).all():
            self.stats.unbounded += 1  # must stay 0: a gate always gives a limit while commands are on
        self.stats.last_limit = float(np.min(out))
        return out

    def run(self, stop: threading.Event | None = None) -> SourceStats:
        cfg = self.config
        stop = stop or threading.Event()
        n = max(1, int(round(cfg.batch * self.scenario.sample_rate)))
        pub = reliable_publisher(self.session, self.samples_key, cfg.bus_key)
        status = signed_publisher(self.session, self.status_key, cfg.bus_key)
        subs = [self.session.declare_subscriber(g.key_expr, g.on_sample) for g in self.gates]
        self._events = EventPublisher(self.session, cfg.vehicle, bus.CAR, cfg.bus_key)
        try:
            if cfg.start_delay > 0 and stop.wait(cfg.start_delay):
                return self.stats
            status.put(bus.encode_message("status", cfg.vehicle, bus.CAR, 0, t=0.0, state="running"))
            start = time.monotonic()
            seq = 0
            while not stop.is_set() and not self.sim.done:
                batch = self.sim.step(n, torque_limits=self.limits())
                pub.put(bus.encode_samples(batch, seq))
                for g in self.gates:
                    g.sent(float(batch["t"][-1]))
                seq += 1
                self.stats.batches += 1
                self.stats.samples += len(batch["t"])
                if math.isfinite(cfg.speed):
                    wait = start + self.sim.t / cfg.speed - time.monotonic()
                    if wait > 0:
                        stop.wait(wait)
            status.put(bus.encode_message("status", cfg.vehicle, bus.CAR, seq, t=self.sim.t, state="finished"))
        finally:
            for s in subs:
                s.undeclare()
            pub.undeclare()
            status.undeclare()
            self._events.undeclare()
            self._events = None
        return self.stats


NAME = "vehicle"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("simulated vehicle (docs/VEHICLE.md)")
    g.add_argument(
        "--vehicle-scenario",
        metavar="NAME",
        help="a vehicle programme (vehicle_autumn ...) instead of the rig; published under --vehicle",
    )
    g.add_argument("--start-delay", type=float, default=0.0, metavar="S", help="seconds before the car sets off")


def selected(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "vehicle_scenario", None))


def from_args(args: argparse.Namespace, session: zenoh.Session) -> VehicleSource:
    from adhesion.params import assignments_to_table

    cfg = VehicleSourceConfig(
        vehicle=args.vehicle,
        scenario=args.vehicle_scenario,
        batch=args.batch,
        speed=args.speed,
        overrides=assignments_to_table(args.set),
        bus_key=key_from(args.key_file, "source"),
        start_delay=args.start_delay,
        commanded=not args.no_commands,
    )
    if not (math.isfinite(cfg.start_delay) and cfg.start_delay >= 0):
        raise ValueError(f"--start-delay {args.start_delay}: seconds, finite and not negative")
    return VehicleSource(cfg, session)
