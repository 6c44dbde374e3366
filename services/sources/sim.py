"""The simulator source: a scenario published as sample batches, paced in real time or N times
faster, applying the torque limits that come back on the axle's command key (the closed loop
of thesis Figure 4-15 across processes), with sensor faults injected for rehearsals.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from adhesion.faults import FaultInjector
from adhesion.params import ParameterError
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services import bus
from services.bus.auth import BusKey, key_from, signed_publisher
from services.bus.events import EventPublisher
from services.bus.sessions import reliable_publisher
from services.sources.base import CommandGate, SourceStats


@dataclass
class SimSourceConfig:
    vehicle: str = "rig"
    axle: str = "axle1"
    scenario: str = "ch5_base"
    overrides: dict = field(default_factory=dict)
    batch: float = 0.01  # s of samples per message
    speed: float = 1.0  # x real time; inf: as fast as the bus takes them
    accept_commands_from: str = "estimator"  # issuer identity whose commands are applied
    command_timeout: float = 0.5  # s: without a fresh command the limit lapses to the safe limit
    max_command_age: float = 0.1  # s of sample time: a command computed from older samples is refused
    repeat: bool = False  # run the programme again and again, its times continuing
    faults: tuple = ()  # adhesion.faults.FaultInjector: sensor faults on the published samples (rehearsals)
    bus_key: BusKey | None = None  # the run's key: signs what it publishes; commands without its tag are refused
    commanded: bool = True  # False: no re-adhesion control in this run (`up --no-control`), commands refused


class SimSource:
    def __init__(self, config: SimSourceConfig, session: zenoh.Session):
        self.config = config
        self.session = session
        self.scenario = load_scenario(config.scenario, config.overrides)
        self.sim = Simulator(self.scenario)
        self.stats = SourceStats()
        drive_max = self.scenario.rig.motor.torque_limit
        loop = self.sim.slip_settings
        # the drive runs its slip loop: without a fresh command it holds the loop's fallback
        # creepage within its own torque limit (a conventional slip controller), never "no limit"
        self.commands = CommandGate(
            config.vehicle,
            config.axle,
            config.accept_commands_from,
            self.stats,
            config.bus_key,
            drive_max,
            drive_max,
            config.command_timeout,
            config.max_command_age,
            on_change=self._event,
            fallback=f"the slip loop holds its fallback creepage {100 * loop.fallback_creepage:g} %",
            commanded=config.commanded,
        )
        self._events: EventPublisher | None = None
        self._next_contact = 0  # index of the next friction change of the programme to announce
        self.samples_key = bus.key(config.vehicle, config.axle, "samples")
        self.status_key = bus.key(config.vehicle, config.axle, "status")

    def _announce_contact(self, offset: float) -> None:
        """The programme's contact changes as events, with the truth (page, Rerun and report show
        them against the estimate); the one in force at the start too."""
        fr = self.scenario.friction
        while self._next_contact < len(fr.times) and fr.times[self._next_contact] <= self.sim.t + 1e-9:
            k = self._next_contact
            mu0, d = (float(x) for x in np.ravel(fr.values[k])[:2])
            label = fr.labels[k] if k < len(fr.labels) and fr.labels[k] else "contact"
            self._event(
                "programme",
                f"{label}: mu0 {mu0:.3f}, D {d:.2f} from {offset + fr.times[k]:.2f} s",
                t=offset + float(fr.times[k]),
            )
            self._next_contact += 1

    def _event(self, event: str, detail: str, t: float | None = None) -> None:
        if self._events is not None:
            self._events.put(self.commands.published_t if t is None else t, event, detail)

    def _step(self, n: int) -> dict:
        """n samples, the drive taking the command in force each millisecond (a command that
        arrives mid-batch acts at once, not at the next batch). With no command path (no key, or
        `up --no-control`) the drive runs as without re-adhesion control, slip loop off."""
        loop = self.sim.slip_settings
        n_sub = max(1, min(n, int(round(0.001 * self.scenario.sample_rate))))
        parts = []
        for i in range(0, n, n_sub):
            limit, setpoint = self.commands.in_force()
            if self.commands.commanded:  # re-adhesion on: the slip loop always runs
                setpoint = loop.clip_setpoint(setpoint)  # None: the fallback creepage
            if math.isfinite(limit):
                self.stats.limits_applied += 1
            elif self.commands.commanded:
                self.stats.unbounded += 1
            self.stats.last_limit = limit
            self.stats.last_setpoint = math.nan if setpoint is None else setpoint
            parts.append(self.sim.step(min(n_sub, n - i), torque_limit=limit, creepage_setpoint=setpoint))
            if self.sim.done:
                break
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def _books(self, batch: dict) -> None:
        """The truth's peak creepage, kept for the closed-loop measurements (benchmarks)."""
        moving = np.abs(batch["true_speed"]) >= 0.3
        if moving.any():
            peak = float(np.max(np.abs(batch["true_creepage"][moving])))
            if not peak <= self.stats.peak_creepage:  # NaN at first
                self.stats.peak_creepage = peak

    def run(self, stop: threading.Event | None = None) -> SourceStats:
        cfg = self.config
        stop = stop or threading.Event()
        n = max(1, int(round(cfg.batch * self.scenario.sample_rate)))
        pub = reliable_publisher(self.session, self.samples_key, cfg.bus_key)
        status = signed_publisher(self.session, self.status_key, cfg.bus_key)
        sub = self.session.declare_subscriber(self.commands.key_expr, self.commands.on_sample)
        self._events = EventPublisher(self.session, cfg.vehicle, cfg.axle, cfg.bus_key)
        offset = 0.0  # s added to the times of a repeated programme
        try:
            status.put(bus.encode_message("status", cfg.vehicle, cfg.axle, 0, t=0.0, state="running"))
            start = time.monotonic()
            seq = 0
            while not stop.is_set():
                if self.sim.done:
                    if not cfg.repeat:
                        break
                    offset += self.sim.t
                    self.sim = Simulator(self.scenario)
                    self._next_contact = 0
                self._announce_contact(offset)
                batch = self._step(n)
                if offset:
                    batch["t"] = batch["t"] + offset
                for inject in cfg.faults:  # the plant stays sound; only what the sensors report fails
                    batch = inject(batch)
                pub.put(bus.encode_samples(batch, seq))
                self.commands.sent(float(batch["t"][-1]))
                self._books(batch)
                seq += 1
                self.stats.batches += 1
                self.stats.samples += len(batch["t"])
                if math.isfinite(cfg.speed):
                    wait = start + (offset + self.sim.t) / cfg.speed - time.monotonic()
                    if wait > 0:
                        stop.wait(wait)
            status.put(
                bus.encode_message("status", cfg.vehicle, cfg.axle, seq, t=offset + self.sim.t, state="finished")
            )
        finally:
            sub.undeclare()
            pub.undeclare()
            status.undeclare()
            self._events.undeclare()
            self._events = None
        return self.stats


def parse_injection(text: str) -> FaultInjector:
    """``KIND[:COLUMN]@START[:END]`` (times in s of the programme) as a FaultInjector."""
    what, at, when = text.partition("@")
    if not at:
        raise ParameterError(f"--inject {text!r}: expected KIND[:COLUMN]@START[:END], e.g. encoder_loss@4:5")
    kind, _, column = what.partition(":")
    try:
        times = [float(x) for x in when.split(":")]
    except ValueError:
        raise ParameterError(f"--inject {text!r}: the times after @ must be numbers of seconds") from None
    if len(times) not in (1, 2):
        raise ParameterError(f"--inject {text!r}: give START or START:END after @")
    end = times[1] if len(times) == 2 else math.inf
    return FaultInjector(kind, times[0], end, column=column) if column else FaultInjector(kind, times[0], end)


NAME = "sim"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("simulated rig (the default source)")
    g.add_argument("--scenario", default="ch5_base")
    g.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    g.add_argument("--repeat", action="store_true", help="run the programme again and again")
    g.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="KIND[:COLUMN]@START[:END]",
        help="a sensor fault on the simulated samples, e.g. encoder_loss@4:5, frozen:u_beta@3:3.5, "
        "gain:i_alpha@6 (kinds: encoder_loss, frozen, nan, gain)",
    )


def selected(args: argparse.Namespace) -> bool:
    return True  # the default, when no other source is asked for


def from_args(args: argparse.Namespace, session: zenoh.Session) -> SimSource:
    from adhesion.params import assignments_to_table

    faults = tuple(parse_injection(text) for text in args.inject)
    cfg = SimSourceConfig(
        vehicle=args.vehicle,
        axle=args.axle,
        scenario=args.scenario,
        batch=args.batch,
        speed=args.speed,
        overrides=assignments_to_table(args.set),
        repeat=args.repeat,
        faults=faults,
        bus_key=key_from(args.key_file, "source"),
        commanded=not args.no_commands,
    )
    return SimSource(cfg, session)
