"""How much faster than real time the simulator runs: the 35 s chapter-5 programme at 10 kHz.

Prints compile time, then the median of several runs (after compilation) and the ratio to
real time, side by side for the sample rates of interest, without and with the drive's slip
loop (adhesion.slip) running in the kernel. Run: python benchmarks/bench_simulate.py
"""

from __future__ import annotations

import statistics
import time

from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator


def timed_run(scenario, setpoint=None) -> float:
    t0 = time.perf_counter()
    sim = Simulator(scenario)
    while not sim.done:
        sim.step(2500, creepage_setpoint=setpoint)
    return time.perf_counter() - t0


def main(repeats: int = 5) -> None:
    t0 = time.perf_counter()
    Simulator(load_scenario("ch5_base", {"duration": 0.01})).run()
    print(f"first call (compilation or cache load): {time.perf_counter() - t0:.2f} s")
    print(f"{'programme':28s} {'rate':>8s} {'loop':>5s} {'median':>9s} {'min':>9s} {'x real time':>12s}")
    for label, name, overrides in (
        ("ch5_base case 3", "ch5_base", {"load": {"case": 3}}),
        ("ch5_water case 4 (slip)", "ch5_water", {"load": {"case": 4}}),
        ("ch5_base case 3", "ch5_base", {"load": {"case": 3}, "sample_rate": 1000.0}),
    ):
        sc = load_scenario(name, overrides)
        for setpoint in (None, 0.02):
            times = [timed_run(sc, setpoint) for _ in range(repeats)]
            med = statistics.median(times)
            loop = "off" if setpoint is None else "on"
            print(
                f"{label:28s} {sc.sample_rate:8.0f} {loop:>5s} {med:8.3f}s {min(times):8.3f}s "
                f"{sc.duration / med:11.1f}x"
            )


if __name__ == "__main__":
    main()
