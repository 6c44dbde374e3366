"""The estimator service's cost per batch, split: decoding, the library's online filter, and the
worker around it (books, estimates, alarm, command), on 10 ms batches of a simulated 10 kHz
axle through a real (unconnected) Zenoh session; every sample or at a filter rate, side by side.
Times are the thread's CPU time (time.thread_time): on a shared machine, wall time also holds
what other processes and the hypervisor took.

Run: python benchmarks/bench_worker.py [--seconds 5] [--profile] [--scenario ch5_water --load-case 3]
(the soak's programme: its second half runs at 94 rad/s, where the filter's sub-steps are set by
the electrical part) [--pace 0.01] (the thread sleeps that long before each batch, as a service
whose batch comes every 10 ms does: the same code then costs what it costs coming back to a
core that has done something else meanwhile)
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import numpy as np
import zenoh

from adhesion.estimators import EstimatorSettings
from adhesion.estimators.online import warm_up
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate
from services import bus
from services.bus.sessions import session_config
from services.estimator.config import EstimatorServiceConfig
from services.estimator.service import SERVICE_FILTER_RATE
from services.estimator.worker import AxleWorker

COLUMNS = ("t", "i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor", "omega_roller", "t_load", "roller_count")


def batches(seconds: float, rows: int = 100, scenario: str = "ch5_base", load_case: int | None = None) -> list[bytes]:
    overrides = {"duration": seconds} | ({"load": {"case": load_case}} if load_case is not None else {})
    sc = load_scenario(scenario, overrides)
    rec = simulate(sc)
    cols = {c: np.asarray(rec[c]) for c in COLUMNS}
    # whole batches only: a short last one is another signature for some kernels (a compile
    # that the service's warm-up does, not this run)
    return [
        bus.encode_samples({c: v[a : a + rows] for c, v in cols.items()}, i)
        for i, a in enumerate(range(0, len(rec) - rows + 1, rows))
    ]


def run(payloads: list[bytes], rate: float | None, session, profile: bool = False, pace: float = 0.0) -> dict:
    sc = load_scenario("ch5_base")
    cfg = EstimatorServiceConfig(estimator=EstimatorSettings(measurements="z2", filter_rate=rate))
    warm_up(sc.rig, cfg.estimator)
    worker = AxleWorker("bench", f"a{int(rate or 0)}", sc.rig, cfg, session)
    decoded = [bus.decode_samples(p) for p in payloads[:1]]
    worker.handle(decoded[0])
    t_decode = t_online = t_total = 0.0
    online_process = worker.online.process
    spent = {"online": 0.0}

    def timed_process(columns):
        t0 = time.thread_time()
        out = online_process(columns)
        spent["online"] += time.thread_time() - t0
        return out

    prof = cProfile.Profile() if profile else None
    for p in payloads[1:]:
        if pace:
            time.sleep(pace)
        t0 = time.thread_time()
        b = bus.decode_samples(p)
        t1 = time.thread_time()
        worker.online.process = timed_process
        if prof:
            prof.enable()
        worker.handle(b)
        if prof:
            prof.disable()
        t2 = time.thread_time()
        t_decode += t1 - t0
        t_total += t2 - t0
    t_online = spent["online"]
    n = sum(bus.decode_samples(p).rows for p in payloads[1:])
    worker.close()
    if prof:
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
    return {
        "filter_rate": rate or "every sample",
        "us_per_sample": 1e6 * t_total / n,
        "decode_us": 1e6 * t_decode / n,
        "online_us": 1e6 * t_online / n,
        "worker_us": 1e6 * (t_total - t_decode - t_online) / n,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--pace", type=float, default=0.0, metavar="S", help="s slept before each batch (default none)")
    ap.add_argument("--scenario", default="ch5_base", help="the programme simulated (its first --seconds)")
    ap.add_argument("--load-case", type=int, help="the programme's load case (the soak's: ch5_water, 3)")
    args = ap.parse_args(argv)
    payloads = batches(args.seconds, scenario=args.scenario, load_case=args.load_case)
    with zenoh.open(session_config("peer")) as session:
        rows = [run(payloads, rate, session, args.profile, args.pace) for rate in (None, 2000.0, SERVICE_FILTER_RATE)]
    print(f"{'filter rate':>14} {'us/sample':>10} {'decode':>8} {'online':>8} {'worker':>8}")
    for r in rows:
        print(
            f"{r['filter_rate']!s:>14} {r['us_per_sample']:10.2f} {r['decode_us']:8.2f} {r['online_us']:8.2f} "
            f"{r['worker_us']:8.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
