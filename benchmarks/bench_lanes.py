"""The UKF's propagation of its sigma points, side by side (model.process_lanes, what the predict
takes) against one by one (model.process), on the same points in one run; and the plant's
right-hand side alone, as a chain of dependent calls against independent ones.

Run: python benchmarks/bench_lanes.py [--repeats 20000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

from adhesion import plant
from adhesion.estimators import EstimatorSettings, KalmanEstimator
from adhesion.estimators.model import (
    frame_rate,
    make_lane_work,
    process,
    process_lanes,
    rotor_resistance_into,
    stage_voltages,
)
from adhesion.estimators.replay import measurement_matrix
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


@njit(cache=True)
def _one_by_one(sig, us, dt, n_sub, w_f, params, fp, out, xp, w0, w1, w2, w3, w4, repeats):
    for _ in range(repeats):
        for s in range(sig.shape[0]):
            process(sig[s], us, dt, n_sub, w_f, params[s], fp, xp, w0, w1, w2, w3, w4)
            for j in range(xp.shape[0]):
                out[j, s] = xp[j]
    return out[0, 0]


@njit(cache=True)
def _side_by_side(sig, us, dt, n_sub, w_f, fp, out, lw, repeats):
    for _ in range(repeats):
        process_lanes(sig, sig.shape[0], us, dt, n_sub, w_f, fp, out, lw)
    return out[0, 0]


@njit(cache=True)
def _rhs_chain(y, p, dx, repeats):
    for _ in range(repeats):
        plant.plant_rhs(y, 100.0, 50.0, 0.3, 0.3, 0.0, 1.0, 1.0, p, dx)
        for i in range(6):
            y[i] += 1e-9 * dx[i]
    return y[0]


@njit(cache=True)
def _rhs_independent(Y, p, DX, repeats):
    for _ in range(repeats):
        for q in range(Y.shape[0]):
            plant.plant_rhs(Y[q], 100.0, 50.0, 0.3, 0.3, 0.0, 1.0, 1.0, p, DX[q])
        for q in range(Y.shape[0]):
            for i in range(6):
                Y[q, i] += 1e-9 * DX[q, i]
    return Y[0, 0]


def best_of(fn, *args, tries: int = 5) -> float:
    fn(*args[:-1], 1)
    best = float("inf")
    for _ in range(tries):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20000)
    args = ap.parse_args(argv)
    sc = load_scenario("ch4_5_ukf", {"duration": 4.6})
    rec = simulate(sc)
    est = KalmanEstimator(sc.rig, EstimatorSettings(), sample_period=1e-4)
    k = int(4.5 * rec.rate)  # in the low-adhesion slip
    est.initialise(measurement_matrix(rec.slice(k, k + 1), sc.rig, True)[0], counts=True)
    m = 2 * est.n + 1
    sig = est.x + np.random.default_rng(1).standard_normal((m, est.n)) * np.sqrt(np.diag(est.P))
    u = (rec["u_alpha"][k], rec["u_beta"][k])
    uu = np.array([u[0], u[1], 0.99 * u[0], 1.01 * u[1]])
    print(f"{'sub-steps':>22} {'one by one [us]':>16} {'side by side [us]':>18} {'ratio':>6}   ({m} points, 0.8 ms)")
    w_flux = frame_rate(est.x, est.p, est.fp)
    for n_sub, w_f in ((-1, 0.0), (-1, w_flux), (-2, 0.0), (2, 0.0)):
        us = np.empty((256, 2))
        stage_voltages(uu, 8e-4, n_sub, est.fp, us)
        lw = make_lane_work(m)
        lw.points[:] = np.arange(m)
        for s in range(m):
            rotor_resistance_into(sig[s], est.p, est.fp, lw.params[s])
        out = np.empty((est.n, m))
        work = [np.empty(6) for _ in range(5)]
        alone = best_of(
            _one_by_one, sig, us, 8e-4, n_sub, w_f, lw.params, est.fp, out, np.empty(est.n), *work, args.repeats
        )
        lanes = best_of(_side_by_side, sig, us, 8e-4, n_sub, w_f, est.fp, out, lw, args.repeats)
        label = f"{abs(n_sub)} {'exp.' if n_sub < 0 else 'Heun'}{', flux frame' if w_f else ''}"
        print(f"{label:>22} {1e6 * alone / args.repeats:16.2f} {1e6 * lanes / args.repeats:18.2f} {alone / lanes:6.2f}")
    y = np.array(est.x[:6], float)
    Y = np.tile(y, (m, 1))
    Y[:, 4] += np.linspace(0.0, 0.01, m)
    n = args.repeats * m
    chain = best_of(_rhs_chain, y.copy(), est.p, np.empty(6), n)
    apart = best_of(_rhs_independent, Y, est.p, np.empty_like(Y), args.repeats)
    print(
        f"plant right-hand side: {1e9 * chain / n:.1f} ns a call in a chain, {1e9 * apart / n:.1f} ns side by side "
        f"({chain / apart:.2f}x)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
