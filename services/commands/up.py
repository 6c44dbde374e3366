"""`adhesion up`: the whole stack on one machine with embedded defaults.

An in-process Zenoh router on loopback, then the estimator, the API, the Rerun dashboard
(saving the session as an .rrd) and the simulated acquisition (the 8-hour demo drive by
default, or --scenario, in real time, re-adhesion on), each its own process. The sources start
once the estimator says it is ready. Every message on the bus is signed with a key made for
this run (a file only this user can read, removed at the end), handed to the services it
starts: no other process can set a torque limit or make the API show anything.

It supervises: a service that exits is started again after a back-off (1, 2, 4 ... s), with an
event on the bus (``adhesion/<vehicle>/stack/event``); the stack stops when one fails
MAX_FAILURES times within FAILURE_WINDOW s, on Ctrl-C or SIGTERM (within 3 s, leaving no
process behind), or, with ``--fail-fast``, at the first exit.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request

from services.bus.auth import SERVICE_ROLES, BusKey, write_key_file, write_role_key_file
from services.bus.events import EventPublisher
from services.bus.sessions import open_router
from services.estimator.work import EstimatorWork
from services.options import (
    DEFAULT_API_PORT,
    DEFAULT_DB,
    DEFAULT_PORT,
    DEFAULT_RERUN_GRPC_PORT,
    DEFAULT_RERUN_WEB_PORT,
    LOOPBACK,
    add_filter_rate_option,
    add_setting_options,
    passed_on,
    rerun_web_url,
)

STOP_GRACE = 2.0  # s for the children to stop on SIGINT before they are killed (the whole stop: < 3 s)
READY_TIMEOUT = 300.0  # s for the estimator to load its kernels (a cold numba cache compiles them)
MAX_FAILURES = 5  # exits of one service within FAILURE_WINDOW that stop the stack
FAILURE_WINDOW = 60.0  # s
BACKOFF_MAX = 16.0  # s
# a service with a health URL (the API) is asked every PROBE_EVERY s; one that answered and then
# answered nothing (not even a 503) for --hang-after s, or never answered in HANG_GRACE s, is hung:
# killed and restarted (a slow answer under load is an answer: PROBE_TIMEOUT is generous)
PROBE_EVERY = 2.0
PROBE_TIMEOUT = 5.0
HANG_GRACE = 120.0
HANG_AFTER = 30.0


def web_url(args) -> str:
    """The Rerun web viewer's address (with its data proxy) as `up` starts it."""
    return rerun_web_url(args.rerun_web_port, args.rerun_grpc_port)


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when `up` dies, however it dies (Linux prctl)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services", *args], start_new_session=True, preexec_fn=_die_with_parent
    )


def stop_all(procs: list[subprocess.Popen], grace: float = STOP_GRACE) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5)


class Service:
    """One child process of the stack, started again after a back-off when it exits."""

    def __init__(self, name: str, args: list[str], health_url: str | None = None, hang_after: float = HANG_AFTER):
        self.name, self.args = name, args
        self.proc: subprocess.Popen | None = None
        self.failures: list[float] = []  # monotonic times of its exits
        self.restart_at = 0.0
        self.health_url = health_url if hang_after > 0 else None
        self.hang_after = hang_after
        self.started_at = self.answered_at = -math.inf  # monotonic: started, and last answered its probe

    def start(self) -> None:
        self.proc = _spawn(self.args)
        self.started_at, self.answered_at = time.monotonic(), -math.inf

    def probe(self) -> None:
        """Ask its health URL once; any HTTP answer (a 503 too: degraded, but answering) counts."""
        if self.health_url is None or self.proc is None:
            return
        try:
            with urllib.request.urlopen(self.health_url, timeout=PROBE_TIMEOUT):
                pass
        except urllib.error.HTTPError:
            pass  # it answered
        except (OSError, ValueError):
            return
        self.answered_at = time.monotonic()

    def hung(self) -> bool:
        """Running and silent on its health URL: for hang_after s since it last answered, or for
        HANG_GRACE s since its start if it never has."""
        if self.health_url is None or self.proc is None or self.proc.poll() is not None:
            return False
        now = time.monotonic()
        if self.answered_at > self.started_at:
            return now - self.answered_at > self.hang_after
        return now - self.started_at > HANG_GRACE

    def exited(self) -> int | None:
        """Its exit code if it has just been found exited (and not yet restarted), else None."""
        if self.proc is None or self.proc.poll() is None:
            return None
        code, self.proc = self.proc.returncode, None
        now = time.monotonic()
        self.failures = [t for t in self.failures if now - t < FAILURE_WINDOW] + [now]
        self.restart_at = now + min(BACKOFF_MAX, 2.0 ** (len(self.failures) - 1))
        return code


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="adhesion up", description=__doc__)
    ap.add_argument(
        "--scenario",
        default="demo_drive",
        help="the programme the simulated rig runs (default: 8 h of varied drive, adhesion.demo)",
    )
    ap.add_argument(
        "--set", action="append", default=None, help="scenario overrides (default for ch5_water: load.case=3)"
    )
    ap.add_argument("--speed", type=float, default=1.0, help="x real time")
    ap.add_argument("--batch", type=float, default=0.01, help="seconds of samples per message of a source")
    ap.add_argument("--zenoh-port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--api-port", type=int, default=DEFAULT_API_PORT)
    ap.add_argument("--db", default=DEFAULT_DB)
    ap.add_argument("--vehicle", default="rig")
    ap.add_argument("--axles", type=int, default=1, help="simulated axles, each its own source")
    ap.add_argument(
        "--estimators",
        type=int,
        default=1,
        help="estimator processes, the axles shared between them by key expression (one core each)",
    )
    ap.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    ap.add_argument("--web", action="store_true", help="also serve the Rerun web viewer on 127.0.0.1")
    ap.add_argument("--rerun-web-port", type=int, default=DEFAULT_RERUN_WEB_PORT, help="the web viewer's page")
    ap.add_argument("--rerun-grpc-port", type=int, default=DEFAULT_RERUN_GRPC_PORT, help="the viewer's data proxy")
    ap.add_argument("--rrd", default=f"out/session-{time.strftime('%Y%m%d-%H%M%S')}.rrd", help="Rerun recording")
    ap.add_argument("--rotate-minutes", type=float, default=10.0, help="a new part of the .rrd every so often")
    ap.add_argument("--fail-fast", action="store_true", help="stop the stack when any service exits")
    ap.add_argument(
        "--hang-after",
        type=float,
        default=HANG_AFTER,
        metavar="SECONDS",
        help="restart the API once it has answered nothing on /health for this long (0: never)",
    )
    ap.add_argument(
        "--vehicle-scenario",
        metavar="NAME",
        help="run vehicles on a line instead of the rig: a vehicle programme (vehicle_autumn ...; "
        "docs/VEHICLE.md), its cars named train1, train2 ...",
    )
    ap.add_argument(
        "--trains", type=int, default=1, help="with --vehicle-scenario: cars on the line, one after another"
    )
    ap.add_argument(
        "--train-gap",
        type=float,
        default=30.0,
        help="with --vehicle-scenario: seconds between one car's start and the next's",
    )
    ap.add_argument(
        "--no-control",
        action="store_true",
        help="estimate only: no torque limits, the drive on its own limits (no command path)",
    )
    # the estimators' work, passed on where given (else `adhesion estimate`'s defaults): the settings
    # of EstimatorWork that say so (services.options.setting), declared there once
    work = ap.add_argument_group("the estimators' work (default: adhesion estimate's)")
    add_filter_rate_option(work, None, "the estimators' filter steps a second at most (0: every sample)")
    add_setting_options(work, EstimatorWork, only_up=True, unset=True)
    return ap


def _port_problem(args) -> str | None:
    """Why the ports `up` would listen on cannot be used (out of range, given twice, taken on
    127.0.0.1), or None."""
    import socket

    ports = {"--zenoh-port": args.zenoh_port, "--api-port": args.api_port}
    if args.web:
        ports.update({"--rerun-web-port": args.rerun_web_port, "--rerun-grpc-port": args.rerun_grpc_port})
    seen: dict[int, str] = {}
    for option, port in ports.items():  # what the command line says, before what the machine says
        if not 1 <= port <= 65535:
            return f"{option} {port}: a TCP port is 1 to 65535"
        if port in seen:
            return f"{option} {port}: also given as {seen[port]}"
        seen[port] = option
    for option, port in ports.items():
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the servers do: TIME_WAIT is no obstacle
            try:
                s.bind((LOOPBACK, port))
            except OSError as exc:
                return f"{option} {port}: cannot listen on {LOOPBACK} ({exc.strerror}; another adhesion up?)"
    return None


def _estimator_work(args) -> list[str]:
    """The options of the estimators' work that were given to `up` (checked by its own parser),
    for `adhesion estimate`."""
    rate = [] if args.filter_rate is None else ["--filter-rate", f"{args.filter_rate:g}"]
    return rate + passed_on(args, EstimatorWork)


def _services(args, endpoint: str, keys: dict[str, str], ready_files: list[str]) -> tuple[list[Service], list[Service]]:
    """(the estimators, API and dashboard; the sources), as the commands that start them. With
    several estimators, estimator i serves axles i, i + n, ... by their key expressions. keys:
    each service's file of the keys of its roles (auth.SERVICE_ROLES), by service."""
    common = ["--connect", endpoint]

    def signed(service: str) -> list[str]:  # every message of the run is signed and checked
        return ["--key-file", keys[service]]

    control = ["--no-control"] if args.no_control else []
    uncommanded = ["--no-commands"] if args.no_control else []  # the sources then refuse every command
    n = len(ready_files)
    estimators = []
    for i, ready_file in enumerate(ready_files):
        if args.vehicle_scenario:  # every car of the line, its route known
            serve = ["--vehicle", "*", "--vehicle-route", args.vehicle_scenario] if i == 0 else []
        elif n == 1:
            serve = ["--vehicle", args.vehicle]
        else:
            serve = [a for k in range(i, args.axles, n) for a in ("--axles", f"adhesion/{args.vehicle}/axle{k + 1}")]
        command = ["estimate", *common, *signed("estimator"), *control, *serve, *_estimator_work(args)]
        estimators.append(Service("estimator" if n == 1 else f"estimator {i + 1}",
                                  [*command, "--ready-file", ready_file]))  # fmt: skip
    first = [
        *estimators,
        Service("api", ["api", *common, *signed("api"), "--log-level", "warning", "--port", str(args.api_port),
                        "--db", args.db] + (["--rerun-url", web_url(args)] if args.web else []),
                health_url=f"http://{LOOPBACK}:{args.api_port}/health", hang_after=args.hang_after),
        Service("dashboard", ["dashboard", *common, *signed("dashboard"), "--rrd", args.rrd,
                              "--rotate-minutes", str(args.rotate_minutes)]
                + (["--web", "--web-port", str(args.rerun_web_port), "--grpc-port", str(args.rerun_grpc_port)]
                   if args.web else [])),
    ]  # fmt: skip
    if args.vehicle_scenario:
        return _vehicle_services(args, first, common, signed("source") + uncommanded)
    overrides = args.set if args.set is not None else (["load.case=3"] if args.scenario == "ch5_water" else [])
    sources = []
    for k in range(args.axles):
        acq = ["acquire", *common, *signed("source"), *uncommanded, "--vehicle", args.vehicle, "--axle", f"axle{k + 1}",
               "--scenario", args.scenario, "--speed", str(args.speed), "--batch", str(args.batch),
               "--repeat"]  # fmt: skip
        for s in overrides:
            acq += ["--set", s]
        sources.append(Service(f"acquire axle{k + 1}", acq))
    return first, sources


def _vehicle_services(args, first: list[Service], common: list[str], signed: list[str]):
    """A vehicle line: a source per car (the estimator serves every car, told the route), each
    car started train_gap s after the one before (the later ones warned of what the first found)."""
    sources = []
    for k in range(args.trains):
        acq = [
            "acquire",
            *common,
            *signed,
            "--vehicle",
            f"train{k + 1}",
            "--vehicle-scenario",
            args.vehicle_scenario,
            "--speed",
            str(args.speed),
            "--batch",
            str(args.batch),
            "--start-delay",
            str(k * args.train_gap),
        ]
        for s in args.set or []:
            acq += ["--set", s]
        sources.append(Service(f"acquire train{k + 1}", acq))
    return first, sources


def _wait_ready(paths: list[str], estimators: list[Service], stop: threading.Event) -> bool:
    """Until every estimator has loaded its kernels and subscribed (its ready file), bounded."""
    started = time.monotonic()
    said = started
    print(
        "waiting for the estimator to load its kernels (the first run after an install or an update compiles "
        "them: a few minutes)",
        flush=True,
    )
    while not stop.is_set() and time.monotonic() - started < READY_TIMEOUT:
        if all(os.path.exists(path) for path in paths):
            print(f"estimator ready      after {time.monotonic() - started:.1f} s; starting the sources", flush=True)
            return True
        if any(e.proc is not None and e.proc.poll() is not None for e in estimators):
            return False
        if time.monotonic() - said >= 30.0:  # a line every half minute, not a screenful
            said = time.monotonic()
            print(f"  still compiling ({said - started:.0f} s)", flush=True)
        stop.wait(0.05)
    return False


def _probe_loop(services: list[Service], stop: threading.Event) -> None:
    """Ask every service with a health URL, each on this thread (a hung one costs its timeout)."""
    while not stop.is_set():
        for svc in services:
            svc.probe()
        stop.wait(PROBE_EVERY)


def _supervise(services: list[Service], stop: threading.Event, args, announce) -> str:
    """Restart what exits or hangs, until a stop, the duration, or a service failing too often."""
    started = time.monotonic()
    threading.Thread(target=_probe_loop, args=([s for s in services if s.health_url], stop), daemon=True).start()
    while not stop.is_set():
        for svc in services:
            if svc.hung() and svc.proc is not None:
                announce("service_restart", f"{svc.name} stopped answering {svc.health_url}: killing it")
                svc.proc.kill()
                svc.proc.wait(timeout=5)
        if args.duration is not None and time.monotonic() - started > args.duration:
            return "duration reached"
        for svc in services:
            code = svc.exited()
            if code is not None:
                if args.fail_fast or len(svc.failures) >= MAX_FAILURES:
                    why = "--fail-fast" if args.fail_fast else f"{len(svc.failures)} exits in {FAILURE_WINDOW:.0f} s"
                    announce("service_failed", f"{svc.name} exited with {code} ({why}): stopping the stack")
                    return f"{svc.name} failed"
                announce(
                    "service_restart",
                    f"{svc.name} exited with {code}; restarting it in {svc.restart_at - time.monotonic():.0f} s",
                )
            elif svc.proc is None and time.monotonic() >= svc.restart_at:
                svc.start()
        stop.wait(0.2)
    return "stopped"


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.vehicle_scenario:
        from adhesion.vehicle_sim import list_vehicle_scenarios

        if args.vehicle_scenario not in list_vehicle_scenarios():
            ap.error(f"--vehicle-scenario {args.vehicle_scenario!r}: one of {', '.join(list_vehicle_scenarios())}")
        if args.estimators != 1 or not 1 <= args.trains <= 16 or not 0 <= args.train_gap < 3600:
            ap.error("--vehicle-scenario: one estimator, 1 to 16 --trains, a --train-gap of 0 to 3600 s")
    if not 1 <= args.estimators <= max(1, args.axles):
        ap.error(f"--estimators: 1 to the number of axles ({args.axles}), got {args.estimators}")
    problem = _port_problem(args)
    if problem:  # before anything starts: one line and exit 2, not restarts of a service that cannot bind
        ap.error(problem)
    from services.estimator.service import build_parser as estimate_parser  # its checks, before anything starts

    estimate_parser().parse_args(_estimator_work(args))
    if args.web:
        from dashboard.webviewer import ViewerMissing, find_rerun

        try:
            find_rerun()
        except ViewerMissing as exc:  # before anything starts, not a dead URL later
            print(f"adhesion up: error: {exc}", file=sys.stderr)
            return 2
    endpoint = f"tcp/{LOOPBACK}:{args.zenoh_port}"
    router = open_router(endpoint)
    stop = threading.Event()
    secrets_dir = tempfile.mkdtemp(prefix="adhesion-run-")  # 0700: this user's alone
    key_file = str(write_key_file(os.path.join(secrets_dir, "command.key")))
    # each service holds the keys of its roles alone, derived from the run's (up keeps that)
    keys = {service: str(write_role_key_file(os.path.join(secrets_dir, f"{service}.key"), key_file, roles))
            for service, roles in SERVICE_ROLES.items()}  # fmt: skip
    ready_files = [os.path.join(secrets_dir, f"estimator{i}.ready") for i in range(args.estimators)]
    events = EventPublisher(router, args.vehicle, "stack", BusKey.from_file(key_file, "stack"))

    def announce(event: str, detail: str) -> None:
        print(f"up: {detail}", file=sys.stderr, flush=True)
        events.put(None, event, detail)

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    first, sources = _services(args, endpoint, keys, ready_files)
    try:
        for svc in first:
            svc.start()
        if not _wait_ready(ready_files, first[: args.estimators], stop) and not stop.is_set():
            print("up: the estimator did not get ready; stopping", file=sys.stderr)
            return 1
        for svc in sources:
            svc.start()
        _print_addresses(args, endpoint)
        reason = _supervise(first + sources, stop, args, announce)
        return 1 if reason.endswith("failed") else 0
    finally:
        stop_all([svc.proc for svc in first + sources if svc.proc is not None])
        shutil.rmtree(secrets_dir, ignore_errors=True)

        # the router's close can wait on its links under load: it is the last thing, and bounded
        def close_bus() -> None:
            events.undeclare()
            router.close()

        closing = threading.Thread(target=close_bus, daemon=True)
        closing.start()
        closing.join(timeout=0.5)


def _print_addresses(args, endpoint: str) -> None:
    print(f"zenoh router        {endpoint}")
    print(f"overview            http://{LOOPBACK}:{args.api_port}/   (OpenAPI: /docs, live: /stream)")
    print(f"store               {args.db}")
    print(f"rerun recording     {args.rrd}   (open with: rerun {args.rrd})")
    if args.web:
        print(f"rerun web viewer    {web_url(args)}")
    print("bus                 every message signed with this run's key; Ctrl-C stops everything", flush=True)
