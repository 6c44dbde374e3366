"""Latency and throughput through the bus: simulated sources in this process (paced at real
time), the estimator service in its own process, an in-process router on loopback.

Latency of a sample = wall time from publishing the batch that holds it to (a) its estimate
arriving at a subscriber, (b) the torque command computed from it arriving back at its
source. Run: python benchmarks/bench_bus.py [--axles 1 8] [--seconds 5] [--batch 0.001]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services import bus
from services.bus.auth import BusKey, write_key_file
from services.bus.sessions import free_port, open_router, reliable_publisher, session_config

WARMUP = 1.0  # s of programme left out of the statistics: the estimator process loads its kernels


def run(axles: int, seconds: float, batch: float, speed: float = 1.0, processes: int = 1) -> dict:
    """processes : estimator processes; the axles are split between them (vehicles bench0, bench1 ...)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    folder = Path(tempfile.mkdtemp(prefix="adhesion-bench-"))
    log_path = folder / "estimators.log"
    log = open(log_path, "w", buffering=1)
    key_path = write_key_file(folder / "bus.key")
    key = ["--key-file", str(key_path)]  # every message signed and checked, as under `up`
    ests = [
        subprocess.Popen(
            [sys.executable, "-m", "services", "estimate", "--connect", endpoint, *key, "--vehicle", f"bench{p}"],
            stdout=log,
            stderr=log,
        )
        for p in range(processes)
    ]
    session = zenoh.open(session_config("client", connect=[endpoint]))
    sent: dict[tuple[str, float], float] = {}
    est_lat, cmd_lat = [], []
    lock = threading.Lock()

    def latency_to(kind: str, into: list):
        """A callback that records, for each message of ``kind``, the time since its sample went out."""

        def record(sample):
            now = time.perf_counter()
            msg = bus.decode_message(sample.payload.to_bytes(), kind)
            with lock:
                t0 = sent.get((msg["axle"], round(msg["t"], 6)))
            if t0 is not None and msg["t"] > WARMUP:
                into.append(now - t0)

        return record

    subs = [
        session.declare_subscriber("adhesion/*/*/estimate", latency_to("estimate", est_lat)),
        session.declare_subscriber("adhesion/*/*/command", latency_to("command", cmd_lat)),
    ]
    deadline = time.monotonic() + 300  # the estimators load their kernels, then subscribe
    while log_path.read_text().count("kernels ready") < processes:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the estimator did not start; see {log_path}")
        time.sleep(0.1)
    time.sleep(0.5)
    sc = load_scenario("ch5_water", {"load": {"case": 3}, "duration": seconds})
    sims = [Simulator(sc) for _ in range(axles)]
    signer = BusKey.from_file(key_path)
    pubs = [
        reliable_publisher(session, bus.key(f"bench{k % processes}", f"a{k}", "samples"), signer) for k in range(axles)
    ]
    n = max(1, int(round(batch * sc.sample_rate)))
    start = time.perf_counter()
    seq = 0
    published = 0
    while not sims[0].done:
        for k, (sim, pub) in enumerate(zip(sims, pubs, strict=True)):
            b = sim.step(n)
            t_pub = time.perf_counter()
            with lock:
                for tk in b["t"]:
                    sent[(f"a{k}", round(float(tk), 6))] = t_pub
            pub.put(bus.encode_samples(b, seq))
            published += len(b["t"])
        seq += 1
        wait = start + sims[0].t / speed - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
    elapsed = time.perf_counter() - start
    time.sleep(1.0)
    for s in subs:
        s.undeclare()
    for p in pubs:
        p.undeclare()
    session.close()
    for est in ests:
        est.terminate()
        est.wait(timeout=5)
    log.close()
    router.close()

    def pct(x, q):
        return 1e3 * float(np.percentile(x, q)) if x else float("nan")

    return {
        "axles": axles,
        "processes": processes,
        "published samples/s": published / elapsed,
        "lag behind real time [s]": elapsed - seconds,
        "estimate p50 [ms]": pct(est_lat, 50),
        "estimate p99 [ms]": pct(est_lat, 99),
        "command p50 [ms]": pct(cmd_lat, 50),
        "command p99 [ms]": pct(cmd_lat, 99),
        "estimates": len(est_lat),
        "commands": len(cmd_lat),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--axles", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--batch", type=float, default=0.001, help="seconds of samples per batch")
    ap.add_argument("--processes", type=int, nargs="+", default=[1], help="estimator processes to compare")
    args = ap.parse_args()
    rows = [run(a, args.seconds, args.batch, processes=p) for p in args.processes for a in args.axles]
    keys = list(rows[0])
    print(" | ".join(f"{k:>22s}" for k in keys))
    for r in rows:
        print(" | ".join(f"{r[k]:22.3f}" if isinstance(r[k], float) else f"{r[k]:>22}" for k in keys))


if __name__ == "__main__":
    main()
