"""The garbage collector's pauses in an estimator process: N axles' workers served in turn, as
the estimator service serves them, with the collector as Python leaves it and with what the
imports and the kernels made frozen first (gc.freeze, as the service does once its kernels are
ready). Each in its own process, side by side in one run. The collector's counts call a full
pass now and then (one in 9600 batches of one run, none in another); its pause, timed at the
end, is how late the commands of every axle of the process come then.

Run: python benchmarks/gc_pauses.py [--axles 16] [--seconds 6]
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import subprocess
import sys
import time


def serve(axles: int, seconds: float, freeze: bool) -> dict:
    import zenoh

    from adhesion.estimators import EstimatorSettings
    from adhesion.estimators.online import warm_up
    from adhesion.scenario import load_scenario
    from services import bus
    from services.bus.sessions import session_config
    from services.estimator.config import EstimatorServiceConfig
    from services.estimator.worker import AxleWorker

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from bench_worker import batches

    payloads = batches(seconds, scenario="ch5_water", load_case=3)
    sc = load_scenario("ch5_water")
    cfg = EstimatorServiceConfig(estimator=EstimatorSettings(measurements="z2", filter_rate=2000.0))
    warm_up(sc.rig, cfg.estimator)
    pauses = collections.defaultdict(list)
    began = [0.0]

    def timed(phase, info):
        if phase == "start":
            began[0] = time.perf_counter()
        else:
            pauses[info["generation"]].append(time.perf_counter() - began[0])

    with zenoh.open(session_config("peer")) as session:
        if freeze:
            gc.collect()
            gc.freeze()
        gc.callbacks.append(timed)
        t0 = time.thread_time()
        # the workers made as their axles' first batches come, as the service makes them
        workers = {}
        for p in payloads:
            for k in range(axles):
                if k not in workers:
                    workers[k] = AxleWorker("bench", f"axle{k + 1}", sc.rig, cfg, session)
                workers[k].handle(bus.decode_samples(p))
        spent = time.thread_time() - t0
        gc.callbacks.remove(timed)
        full = time.perf_counter()
        gc.collect()  # the pause of a full pass, whenever the collector's counts call one
        full = time.perf_counter() - full
    n = len(payloads) * axles
    return {
        "us_per_batch": 1e6 * spent / n,
        "batches": n,
        "collections": {g: len(v) for g, v in sorted(pauses.items())},
        "gc_ms": 1e3 * sum(sum(v) for v in pauses.values()),
        "longest_ms": 1e3 * max((max(v) for v in pauses.values()), default=0.0),
        "full_pass_ms": 1e3 * full,
        "tracked": len(gc.get_objects()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--axles", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=6.0, help="of programme per axle")
    ap.add_argument("--child", choices=("plain", "frozen"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(serve(args.axles, args.seconds, args.child == "frozen")))
        return 0
    print(
        f"{'collector':>10} {'us/batch':>9} {'batches':>8} {'collections (gen: n)':>24} {'in GC [ms]':>11} "
        f"{'longest pause [ms]':>19} {'a full pass [ms]':>17} {'objects scanned':>16}"
    )
    for mode in ("plain", "frozen"):
        out = subprocess.run(
            [sys.executable, __file__, "--axles", str(args.axles), "--seconds", str(args.seconds), "--child", mode],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        counts = ", ".join(f"{g}: {c}" for g, c in r["collections"].items()) or "none"
        print(
            f"{mode:>10} {r['us_per_batch']:9.1f} {r['batches']:8d} {counts:>24} {r['gc_ms']:11.1f} "
            f"{r['longest_ms']:19.2f} {r['full_pass_ms']:17.2f} {r['tracked']:16d}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
