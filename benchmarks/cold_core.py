"""What the same work costs coming back to a core after a pause, against back to back: why an
estimator's fixed cost is per process, paid at every batch period, and not per axle.

An estimator serving one axle wakes every 10 ms for one batch; serving sixteen, it wakes as
often and runs sixteen back to back. Here the same work is timed (the thread's CPU time, so no
other process's time is in it) three ways, side by side in one run:

- back to back;
- after a sleep of --pause s, as an estimator of one axle between its batches;
- after the same sleep with every core kept awake: a spinner per core at SCHED_IDLE, which
  runs only where nothing else would. The cores then never halt, so what remains of the
  difference is the caches, not the halted core.

Two works: arithmetic alone (a compiled loop of sines: no memory to speak of, so only the
core's own state can make it dearer) and a batch of the estimator service at 2 kHz
(bench_worker.py's: decoding, the online filter, the worker's books and messages).

Run: python benchmarks/cold_core.py [--pause 0.01] [--batches 300]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time

import numba
import numpy as np
import zenoh
from bench_worker import batches, run  # this folder's

from services.bus.sessions import session_config

SPINNER = "import os\nos.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\nwhile True: pass"


@numba.njit(cache=True)
def _sines(n):
    s = 0.0
    for i in range(n):
        s += np.sin(i * 1e-3)
    return s


def arithmetic_us(pause: float, count: int) -> float:
    """Median thread CPU time [us] of a 0.3 ms compiled loop, ``pause`` s slept before each."""
    _sines(10)
    spent = []
    for _ in range(count):
        if pause:
            time.sleep(pause)
        t0 = time.thread_time_ns()
        _sines(30_000)
        spent.append(time.thread_time_ns() - t0)
    return float(np.median(spent[count // 10 :])) / 1e3


class AwakeCores:
    """A SCHED_IDLE spinner on each core for the block (none where SCHED_IDLE is not had)."""

    def __enter__(self):
        self.procs = [subprocess.Popen([sys.executable, "-c", SPINNER]) for _ in range(os.cpu_count() or 1)]
        time.sleep(0.2)  # their interpreters started: spinning, not loading
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
            p.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pause", type=float, default=0.01, metavar="S", help="s slept before each (default 0.01)")
    ap.add_argument("--batches", type=int, default=300, help="10 ms batches of the service's work (default 300)")
    args = ap.parse_args(argv)
    payloads = batches(args.batches * 0.01 + 0.01, scenario="ch5_water", load_case=3)
    rows = []
    with zenoh.open(session_config("peer")) as session:
        ms = f"{1e3 * args.pause:g} ms"
        for label, pause, awake in (
            ("back to back", 0.0, False),
            (f"after {ms} asleep", args.pause, False),
            (f"after {ms}, cores kept awake", args.pause, True),
        ):
            with AwakeCores() if awake else contextlib.nullcontext():
                sines, batch = arithmetic_us(pause, 300), run(payloads, 2000.0, session, pace=pause)
            rows.append((label, sines, 100 * batch["us_per_sample"]))
            print(f"  {label}: done", file=sys.stderr, flush=True)
    print(f"{'':34} {'arithmetic [us]':>16} {'a service batch [us]':>21}")
    for label, sines, batch in rows:
        print(f"{label:34} {sines:10.0f} x{sines / rows[0][1]:4.2f} {batch:14.0f} x{batch / rows[0][2]:4.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
