"""`adhesion up`: the whole stack on one machine with embedded defaults.

An in-process Zenoh router on loopback, then the estimator, the API, the Rerun dashboard
(saving the session as an .rrd) and the simulated acquisition (a chapter-5 programme in real
time, looping, re-adhesion on), each its own process. Prints the URLs; Ctrl-C (or SIGTERM)
stops everything within 3 s and leaves no process behind.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time

from services.bus.sessions import open_router
from services.options import DEFAULT_API_PORT, DEFAULT_DB, DEFAULT_PORT, LOOPBACK, rerun_web_url

STOP_GRACE = 2.5  # s for the children to stop on SIGINT before they are killed


RERUN_WEB_URL = rerun_web_url()


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when `up` dies, however it dies (Linux prctl)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services", *args], start_new_session=True,
                            preexec_fn=_die_with_parent)  # fmt: skip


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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="adhesion up", description=__doc__)
    ap.add_argument("--scenario", default="ch5_water", help="the programme the simulated rig runs")
    ap.add_argument(
        "--set", action="append", default=None, help="scenario overrides (default for ch5_water: load.case=3)"
    )
    ap.add_argument("--speed", type=float, default=1.0, help="x real time")
    ap.add_argument("--zenoh-port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--api-port", type=int, default=DEFAULT_API_PORT)
    ap.add_argument("--db", default=DEFAULT_DB)
    ap.add_argument("--vehicle", default="rig")
    ap.add_argument("--axles", type=int, default=1, help="simulated axles, each its own source")
    ap.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    ap.add_argument("--web", action="store_true", help="also serve the Rerun web viewer on 127.0.0.1")
    ap.add_argument("--rrd", default=f"out/session-{time.strftime('%Y%m%d-%H%M%S')}.rrd", help="Rerun recording")
    ap.add_argument("--rotate-minutes", type=float, default=10.0, help="a new part of the .rrd every so often")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    endpoint = f"tcp/{LOOPBACK}:{args.zenoh_port}"
    router = open_router(endpoint)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    procs = [
        _spawn(["estimate", "--connect", endpoint, "--vehicle", args.vehicle]),
        _spawn(
            ["api", "--connect", endpoint, "--port", str(args.api_port), "--db", args.db]
            + (["--rerun-url", RERUN_WEB_URL] if args.web else [])
        ),
        _spawn(
            ["dashboard", "--connect", endpoint, "--rrd", args.rrd, "--rotate-minutes", str(args.rotate_minutes)]
            + (["--web"] if args.web else [])
        ),  # fmt: skip
    ]
    time.sleep(1.0)  # let the estimator subscribe before the first batch
    for k in range(args.axles):
        acq = ["acquire", "--connect", endpoint, "--vehicle", args.vehicle, "--axle", f"axle{k + 1}",
               "--scenario", args.scenario, "--speed", str(args.speed), "--repeat"]  # fmt: skip
        for s in args.set if args.set is not None else (["load.case=3"] if args.scenario == "ch5_water" else []):
            acq += ["--set", s]
        procs.append(_spawn(acq))
    print(f"zenoh router        {endpoint}")
    print(f"overview            http://{LOOPBACK}:{args.api_port}/   (OpenAPI: /docs, live: /stream)")
    print(f"store               {args.db}")
    print(f"rerun recording     {args.rrd}   (open with: rerun {args.rrd})")
    if args.web:
        print(f"rerun web viewer    {RERUN_WEB_URL}")
    print("Ctrl-C stops everything", flush=True)
    started = time.monotonic()
    try:
        while not stop.is_set():
            if args.duration is not None and time.monotonic() - started > args.duration:
                break
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                print(f"a service exited with {dead[0].returncode}; stopping the stack", file=sys.stderr)
                break
            stop.wait(0.2)
    finally:
        stop_all(procs)
        router.close()
    return 0
