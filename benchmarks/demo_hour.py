"""An hour (or more) of the demo drive through the estimator and the re-adhesion controller in one
process, at the rig's 10 kHz: the filter's restarts, and the low-adhesion alarms against the
programme's true low-adhesion stretches. Run: python benchmarks/demo_hour.py [--minutes 60]"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter

from adhesion.demo import demo_tables, low_adhesion_stretches
from adhesion.detect import CERTAINTY_OF_WORD, is_clear_of_low_adhesion, is_low_adhesion, word_excludes
from adhesion.estimators import EstimatorSettings
from adhesion.estimators.online import OnlineEstimator
from adhesion.readhesion import ReadhesionController
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator


def drive(minutes: float, rate: float = 10_000.0, progress=print) -> dict:
    sc = load_scenario("demo_drive", {"duration": 60.0 * minutes, "sample_rate": rate})
    sim = Simulator(sc)
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z2"), sample_period=1.0 / rate)
    ctrl = ReadhesionController(sc.rig)
    n, low, onsets, restarts = max(1, int(round(0.01 * rate))), False, [], []
    limit, setpoint = math.inf, sim.slip_settings.fallback_creepage  # the drive's slip loop, on the commands
    started, next_report = time.monotonic(), 300.0
    said, wrong = Counter(), 0  # the certainty of the latest word after each batch, and wrong words
    while not sim.done:
        batch = sim.step(n, torque_limit=limit, creepage_setpoint=setpoint)
        online.process(batch)
        restarts += [e for e in online.pop_events() if e.event in ("reinitialised", "covariance_restart")]
        e = online.latest
        if e.t > 1.0:
            said[CERTAINTY_OF_WORD[e.condition]] += 1
            wrong += bool(word_excludes([e.condition], [batch["true_mu0"][-1]])[0])
        # an onset where every band the word admits is low adhesion, a clearance where none is
        now_low = is_low_adhesion(e.condition) if not low else not is_clear_of_low_adhesion(e.condition)
        if now_low != low:
            if now_low:
                onsets.append(e.t)
            low = now_low
        cmd = ctrl.command(e.t, e)
        limit, setpoint = cmd.torque_limit, sim.slip_settings.clip_setpoint(cmd.creepage_setpoint)
        if sim.t >= next_report:
            next_report += 300.0
            progress(f"  {sim.t / 60:4.0f} / {minutes:.0f} min of drive, {time.monotonic() - started:.0f} s")
    true = [(a, b) for a, b in low_adhesion_stretches(demo_tables()) if a < 60.0 * minutes]
    outside = [t for t in onsets if not any(a <= t <= b + 1.0 for a, b in true)]
    missed = [(a, b) for a, b in true if not any(a <= t <= b + 1.0 for t in onsets)]
    return {
        "minutes": minutes,
        "true low stretches": len(true),
        "alarm onsets": len(onsets),
        "onsets outside a true stretch": outside,
        "stretches without an alarm": missed,
        "filter restarts": [(round(e.t, 3), e.detail) for e in restarts],
        "word shares": {k: round(v / max(1, sum(said.values())), 4) for k, v in sorted(said.items())},
        "wrong word share": round(wrong / max(1, sum(said.values())), 4),
        "wall time [s]": round(time.monotonic() - started, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=10_000.0)
    args = ap.parse_args()
    for k, v in drive(args.minutes, args.rate).items():
        print(f"{k:32s} {v}")


if __name__ == "__main__":
    main()
