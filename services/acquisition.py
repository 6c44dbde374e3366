"""Acquisition service, simulator source: a scenario published as sample batches, paced in real
time or N times faster, applying the torque limits that come back on the axle's command key
(the closed loop of thesis Figure 4-15 across processes).

Commands are accepted only on this axle's own key and only from the configured estimator
identity; anything else, and anything malformed, is counted and dropped.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import zenoh

from adhesion.faults import FaultInjector
from adhesion.params import ParameterError
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services import bus
from services.zsession import reliable_publisher, session_config

log = logging.getLogger("adhesion.acquisition")


@dataclass
class SimSourceConfig:
    vehicle: str = "rig"
    axle: str = "axle1"
    scenario: str = "ch5_base"
    overrides: dict = field(default_factory=dict)
    batch: float = 0.01  # s of samples per message
    speed: float = 1.0  # x real time; inf: as fast as the bus takes them
    accept_commands_from: str = "estimator"  # issuer identity whose commands are applied
    command_timeout: float = 0.5  # s: without a fresh command the limit lapses to none
    max_command_age: float = 0.1  # s of sample time: a command computed from older samples is refused
    repeat: bool = False  # run the programme again and again, its times continuing
    faults: tuple = ()  # adhesion.faults.FaultInjector: sensor faults on the published samples (rehearsals)


@dataclass
class SourceStats:
    batches: int = 0
    samples: int = 0
    commands: int = 0
    commands_rejected: int = 0
    commands_stale: int = 0  # computed from samples older than max_command_age: refused
    last_limit: float = math.inf
    limits_applied: int = 0


class SimSource:
    def __init__(self, config: SimSourceConfig, session: zenoh.Session):
        self.config = config
        self.session = session
        self.scenario = load_scenario(config.scenario, config.overrides)
        self.sim = Simulator(self.scenario)
        self.stats = SourceStats()
        self._limit = math.inf
        self._limit_at = -math.inf
        self._published_t = -math.inf  # s, the newest sample time sent
        self._lock = threading.Lock()
        self.samples_key = bus.key(config.vehicle, config.axle, "samples")
        self.command_key = bus.key(config.vehicle, config.axle, "command")
        self.status_key = bus.key(config.vehicle, config.axle, "status")

    def _on_command(self, sample) -> None:
        try:
            if str(sample.key_expr) != self.command_key:
                raise bus.CodecError(f"command on {sample.key_expr}, not on {self.command_key}")
            msg = bus.decode_message(sample.payload.to_bytes(), "command")
            if msg["issuer"] != self.config.accept_commands_from:
                raise bus.CodecError(f"command from {msg['issuer']!r}, accepted only from "
                                     f"{self.config.accept_commands_from!r}")  # fmt: skip
            limit = msg["torque_limit"]
            if msg["t"] is None or msg["t"] < self._published_t - self.config.max_command_age:
                # an estimator running behind: a limit for the contact as it was is not one to apply
                with self._lock:
                    self.stats.commands_stale += 1
                return
            with self._lock:
                self._limit = math.inf if limit is None else float(limit)
                self._limit_at = time.monotonic()
                self.stats.commands += 1
        except bus.CodecError as exc:
            self.stats.commands_rejected += 1
            log.warning("command dropped: %s", exc)

    def _current_limit(self) -> float:
        with self._lock:
            if time.monotonic() - self._limit_at > self.config.command_timeout:
                return math.inf
            return self._limit

    def run(self, stop: threading.Event | None = None) -> SourceStats:
        cfg = self.config
        stop = stop or threading.Event()
        n = max(1, int(round(cfg.batch * self.scenario.sample_rate)))
        pub = reliable_publisher(self.session, self.samples_key)
        status = self.session.declare_publisher(self.status_key)
        sub = self.session.declare_subscriber(self.command_key, self._on_command)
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
                limit = self._current_limit()
                if math.isfinite(limit):
                    self.stats.limits_applied += 1
                self.stats.last_limit = limit
                batch = self.sim.step(n, torque_limit=limit)
                if offset:
                    batch["t"] = batch["t"] + offset
                for inject in cfg.faults:  # the plant stays sound; only what the sensors report fails
                    batch = inject(batch)
                pub.put(bus.encode_samples(batch, seq))
                self._published_t = float(batch["t"][-1])
                seq += 1
                self.stats.batches += 1
                self.stats.samples += len(batch["t"])
                if math.isfinite(cfg.speed):
                    wait = start + (offset + self.sim.t) / cfg.speed - time.monotonic()
                    if wait > 0:
                        stop.wait(wait)
            status.put(bus.encode_message("status", cfg.vehicle, cfg.axle, seq, t=offset + self.sim.t,
                                          state="finished"))  # fmt: skip
        finally:
            sub.undeclare()
            pub.undeclare()
            status.undeclare()
        return self.stats


class ReplaySource:
    """A recording file (RECORDING.md) published as sample batches at its own pace or faster.

    A recording cannot take torque limits; commands are not listened to."""

    def __init__(self, path: str, vehicle: str, axle: str, session: zenoh.Session, batch: float = 0.01,
                 speed: float = 1.0):  # fmt: skip
        from adhesion.recording import read_recording

        self.rec = read_recording(path)
        self.vehicle, self.axle, self.session = vehicle, axle, session
        self.batch, self.speed = batch, speed
        self.stats = SourceStats()

    def run(self, stop: threading.Event | None = None) -> SourceStats:
        stop = stop or threading.Event()
        t = self.rec["t"]
        n = max(1, int(round(self.batch * self.rec.rate)))
        pub = reliable_publisher(self.session, bus.key(self.vehicle, self.axle, "samples"))
        status = self.session.declare_publisher(bus.key(self.vehicle, self.axle, "status"))
        try:
            start = time.monotonic()
            for seq, lo in enumerate(range(0, len(t), n)):
                if stop.is_set():
                    break
                batch = {k: v[lo : lo + n] for k, v in self.rec.columns.items() if k in bus.COLUMN_ID}
                pub.put(bus.encode_samples(batch, seq))
                self.stats.batches += 1
                self.stats.samples += len(batch["t"])
                if math.isfinite(self.speed):
                    wait = start + (t[min(lo + n, len(t) - 1)] - t[0]) / self.speed - time.monotonic()
                    if wait > 0:
                        stop.wait(wait)
            status.put(bus.encode_message("status", self.vehicle, self.axle, 0, t=float(t[-1]), state="finished"))
        finally:
            pub.undeclare()
            status.undeclare()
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
    extra = {"column": column} if column else {}
    return FaultInjector(kind, times[0], times[1] if len(times) == 2 else math.inf, **extra)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="adhesion acquire", description=__doc__)
    ap.add_argument("--scenario", default="ch5_base")
    ap.add_argument("--vehicle", default="rig")
    ap.add_argument("--axle", default="axle1")
    ap.add_argument("--speed", type=float, default=1.0, help="x real time (inf: as fast as possible)")
    ap.add_argument("--batch", type=float, default=0.01, help="seconds of samples per message")
    ap.add_argument("--connect", action="append", help="zenoh endpoint(s), default tcp/127.0.0.1:7447")
    ap.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    ap.add_argument("--repeat", action="store_true", help="run the programme again and again")
    ap.add_argument("--inject", action="append", default=[], metavar="KIND[:COLUMN]@START[:END]",
                    help="a sensor fault on the simulated samples, e.g. encoder_loss@4:5, frozen:u_beta@3:3.5, "
                         "gain:i_alpha@6 (kinds: encoder_loss, frozen, nan, gain)")  # fmt: skip
    ap.add_argument("--replay", metavar="RECORDING", help="publish a recording file instead of simulating")
    ap.add_argument("--opcua", metavar="URL", help="read the rig's OPC UA gateway instead of simulating")
    ap.add_argument("--mapping", metavar="NODES.toml", help="node ids of the gateway's signals ([nodes] table)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    if args.opcua:
        import asyncio

        from services.opcua_rig import OpcUaSource, default_mapping, load_mapping

        mapping = load_mapping(args.mapping) if args.mapping else default_mapping()
        with zenoh.open(session_config("client", connect=args.connect, config_file=args.zenoh_config)) as session:
            source = OpcUaSource(args.opcua, mapping, args.vehicle, args.axle, session)
            try:
                asyncio.run(source.run(threading.Event(), idle_timeout=math.inf))
            except KeyboardInterrupt:
                pass
        return 0
    if args.replay:
        with zenoh.open(session_config("client", connect=args.connect, config_file=args.zenoh_config)) as session:
            stats = ReplaySource(args.replay, args.vehicle, args.axle, session, args.batch, args.speed).run()
        print(stats)
        return 0
    from adhesion.params import assignments_to_table

    try:
        faults = tuple(parse_injection(text) for text in args.inject)
    except ParameterError as exc:
        ap.error(str(exc))
    cfg = SimSourceConfig(vehicle=args.vehicle, axle=args.axle, scenario=args.scenario, batch=args.batch,
                          speed=args.speed, overrides=assignments_to_table(args.set), repeat=args.repeat,
                          faults=faults)  # fmt: skip
    stop = threading.Event()
    with zenoh.open(session_config("client", connect=args.connect, config_file=args.zenoh_config)) as session:
        try:
            stats = SimSource(cfg, session).run(stop)
        except KeyboardInterrupt:
            stop.set()
            return 0
    print(stats)
    return 0
