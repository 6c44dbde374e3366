"""How close one long filter step puts the stator currents to 64 Runge-Kutta sub-steps, with the
electrical states in the stator's frame (the sub-steps sized by the stator frequency, as before)
and in the rotor flux's frame (model.frame_rate, sized by the slip frequency and the voltage's
motion in that frame), at the 2 kHz filter's mean every 0.2 s of a programme. The voltage over
the step is the recording's, from the step's first sample to its last. The errors are in units of
the noise of the block's mean current.

Run: python benchmarks/frame_accuracy.py [--scenario oil_patch] [--seconds 10]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from adhesion.estimators.config import EstimatorSettings
from adhesion.estimators.model import ELECTRICAL_STEP, _slip_rate_change, frame_rate, propagate, substeps
from adhesion.estimators.online import OnlineEstimator
from adhesion.plant import P_LAMBDA_E, P_NP
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


def stator_frame_substeps(x, dt, f) -> int:
    """The exponential sub-steps as they were sized in the stator's frame (negative)."""
    bend = _slip_rate_change(x[4], x[5], x, f.fp, f.p)
    electrical = f.p[P_LAMBDA_E] + abs(f.p[P_NP] * x[4])
    return -max(1, math.ceil(dt * bend / 1.6), math.ceil(dt * electrical / ELECTRICAL_STEP))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="oil_patch")
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario, {"duration": args.seconds})
    rec = simulate(sc)
    cols = {c: np.asarray(v) for c, v in rec.columns.items() if not c.startswith("true_")}
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z2", filter_rate=2000.0))
    f = online.filter

    def currents_after(x, uu, dt, n_sub, w_f, order):
        return propagate(x, uu, dt, n_sub, w_f, f.p, f.fp, order)[:2]

    found = {dt: {"stator": [], "flux": [], "stator_n": [], "flux_n": []} for dt in (5e-4, 8e-4)}
    every = int(round(0.2 * rec.rate))
    for k0 in range(0, len(rec) - every, every):
        online.process({c: v[k0 : k0 + every] for c, v in cols.items()})
        x = f.x.copy()
        k = k0 + every - 1
        for dt, row in found.items():
            kn = min(k + int(round(dt * rec.rate)), len(rec) - 1)
            uu = np.array([rec["u_alpha"][k], rec["u_beta"][k], rec["u_alpha"][kn], rec["u_beta"][kn]])
            w_f = frame_rate(x, f.p, f.fp)
            n_flux = substeps(x, uu, dt, w_f, f.p, f.fp)
            if n_flux > 0:
                continue  # not a long step against the contact: no exponential sub-steps
            n_stator = stator_frame_substeps(x, dt, f)
            reference = currents_after(x, uu, dt, 64, 0.0, 4)
            noise = sc.rig.sensors.current_noise_std / math.sqrt(dt * rec.rate)
            row["stator"].append(np.abs(currents_after(x, uu, dt, n_stator, 0.0, 2) - reference).max() / noise)
            row["flux"].append(np.abs(currents_after(x, uu, dt, n_flux, w_f, 2) - reference).max() / noise)
            row["stator_n"].append(-n_stator)
            row["flux_n"].append(-n_flux)
    print(f"{args.scenario}: the currents after one step against 64 RK4 sub-steps [block mean's noise]")
    print(f"{'step':>8} {'frame':>7} {'sub-steps (mean)':>17} {'median':>8} {'max':>8}")
    for dt, row in found.items():
        for frame in ("stator", "flux"):
            e = np.array(row[frame])
            print(
                f"{dt * 1e3:6.1f} ms {frame:>7} {np.mean(row[frame + '_n']):17.2f} {np.median(e):8.4f} {e.max():8.4f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
