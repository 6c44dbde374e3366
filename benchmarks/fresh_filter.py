"""What a filter made afresh costs the estimator service: the first and the second 10 ms batch of
a new OnlineEstimator, as the service makes one for a source that restarts, an axle admitted
again after parking or one resumed after shedding (every axle of an estimator, at once, when it
sheds). Side by side with the filter of the same settings that took every batch before, in one
run; the medians of --filters new filters.

Run: python benchmarks/fresh_filter.py [--filters 30] [--filter-rate 1000]
     python benchmarks/builds_in_turn.py --base REV -- fresh_filter.py   (against another build)
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--filters", type=int, default=30)
    ap.add_argument("--filter-rate", type=float, default=1000.0, help="Hz (0: every sample)")
    args = ap.parse_args()

    from adhesion.estimators import EstimatorSettings
    from adhesion.estimators.online import OnlineEstimator, warm_up
    from adhesion.params import load_rig
    from adhesion.scenario import load_scenario
    from adhesion.simulate import simulate

    rig = load_rig()
    settings = EstimatorSettings(filter_rate=args.filter_rate or None, measurements="z2")
    warm_up(rig, settings)
    rec = simulate(load_scenario("ch5_water", {"duration": 0.01 * (args.filters + 3)}))
    n = len(rec.columns["t"]) // 100
    batches = [{c: v[k * 100 : (k + 1) * 100] for c, v in rec.columns.items()} for k in range(n)]
    running = OnlineEstimator(rig, settings)  # the filter that took every batch: one more each time
    running.process(batches[0])
    running.process(batches[1])
    first, second, steady = [], [], []
    for k in range(args.filters):
        est = OnlineEstimator(rig, settings)
        t0 = time.perf_counter()
        est.process(batches[0])
        t1 = time.perf_counter()
        est.process(batches[1])
        t2 = time.perf_counter()
        running.process(batches[2 + k])
        t3 = time.perf_counter()
        first.append(t1 - t0)
        second.append(t2 - t1)
        steady.append(t3 - t2)
    print(f"a fresh filter's first batch   {1e6 * np.median(first):8.0f} us")
    print(f"its second batch               {1e6 * np.median(second):8.0f} us")
    print(f"a running filter's batch       {1e6 * np.median(steady):8.0f} us")


if __name__ == "__main__":
    main()
