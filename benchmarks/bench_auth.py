"""What signing the bus costs per message, beside what decoding it costs anyway.

    python benchmarks/bench_auth.py [--repeat 20000]

A 10 ms sample batch at 10 kHz (the default batch of a simulated rig, with its truth columns)
and a 100 Hz estimate: sign (the publisher), verify (each receiver) and decode (each receiver,
before authentication too), in microseconds per message, measured in turn in one run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def per_call_us(fn, repeat: int) -> float:
    fn()
    best = float("inf")
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - start) / repeat)
    return 1e6 * best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20000)
    args = ap.parse_args()
    from adhesion.scenario import load_scenario
    from adhesion.simulate import Simulator
    from services import bus
    from services.bus.auth import BusKey

    key = BusKey(bytes(range(32)))
    sim = Simulator(load_scenario("ch5_water", {"load": {"case": 3}, "duration": 0.1}))
    columns = {k: v for k, v in sim.step(100).items() if k in bus.COLUMN_ID}
    batch = bus.encode_samples(columns, 7)
    estimate = bus.encode_message("estimate", "rig", "axle1", 7, t=1.0, mu0=0.3, mu0_low=0.2, mu0_high=0.45,
                                  mu_used=0.12, mu_used_std=0.006, mu=0.29, creepage=0.01, creep_force=30.0,
                                  t_e=2.0, t_load=10.0, omega_roller=10.0, condition="wet")  # fmt: skip
    rows = []
    for name, key_expr, payload, decode in (
        ("sample batch", "adhesion/rig/axle1/samples", batch, lambda p: bus.decode_samples(p)),
        ("estimate", "adhesion/rig/axle1/estimate", estimate, lambda p: bus.decode_message(p, "estimate")),
    ):
        tag = key.sign(key_expr, payload)
        sign = per_call_us(lambda k=key_expr, p=payload: key.sign(k, p), args.repeat)
        verify = per_call_us(lambda k=key_expr, p=payload, g=tag: key.verify(k, p, g), args.repeat)
        dec = per_call_us(lambda d=decode, p=payload: d(p), args.repeat // 4)
        rows.append((name, len(payload), sign, verify, dec))
    print("| message | bytes | sign [us] | verify [us] | decode [us] | verify / decode |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, size, sign, verify, dec in rows:
        print(f"| {name} | {size} | {sign:.2f} | {verify:.2f} | {dec:.2f} | {verify / dec:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
