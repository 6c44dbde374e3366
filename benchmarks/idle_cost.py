"""What an estimator costs while it waits: a service connected to a router on loopback, its
kernels loaded and its samples subscribed, with no source, its CPU over some seconds in cores
(it sleeps on its queues, sessions.Inbox; an estimator that polled them every millisecond took
6 % of a core). Compare builds with benchmarks/builds_in_turn.py.

Run: python benchmarks/idle_cost.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

from soak import cpu_seconds  # this folder's

from services.bus.sessions import free_port, open_router


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    est = subprocess.Popen(
        [sys.executable, "-m", "services", "estimate", "--connect", endpoint, "--vehicle", "idle"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        for line in est.stdout:  # its readiness: the samples subscribed
            if "serving" in line:
                break
        else:
            raise RuntimeError("the estimator ended before it served")
        time.sleep(1.0)  # its session's own start-up
        c0, t0 = cpu_seconds(est.pid), time.monotonic()
        time.sleep(args.seconds)
        cores = (cpu_seconds(est.pid) - c0) / (time.monotonic() - t0)
        print(f"an idle estimator: {cores:.4f} cores ({100 * cores:.2f} % of a core) over {args.seconds:g} s")
    finally:
        est.terminate()
        est.wait(timeout=30)
        router.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
