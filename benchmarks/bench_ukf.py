"""UKF speed: the compiled filter against filterpy's UnscentedKalmanFilter on the same model,
measured side by side in one run, and the cost of many axles in one process.

Run: python benchmarks/bench_ukf.py [--samples 20000]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from adhesion.estimators import EstimatorSettings, KalmanEstimator, loops
from adhesion.estimators.filters import measurement_variances
from adhesion.estimators.replay import check_recording_fits, encoder_speed_variance, measurement_matrix
from adhesion.estimators.steps import N_OUT
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


def prepared(rec, rig, settings):
    counts = check_recording_fits(rec, settings)
    est = KalmanEstimator(rig, settings, sample_period=1e-4)
    z = measurement_matrix(rec, rig, counts)
    u = np.column_stack([rec["u_alpha"], rec["u_beta"]]).astype(float)
    r = measurement_variances(rig, settings, rec.columns, len(rec), encoder_speed_variance(rec["omega_roller"]))
    est.initialise(z[0], counts=counts)
    return est, z, r, u, np.asarray(rec["t"], float)


def time_batch(rec, rig, settings, repeats: int) -> float:
    """Median seconds per sample of the compiled batch loop."""
    per = []
    for _ in range(repeats):
        est, z, r, u, t = prepared(rec, rig, settings)
        out = np.empty((len(t), N_OUT))
        t0 = time.perf_counter()
        loops.run_batch(est.parts, z, r, u, t, out, est.period, est.clock, est.last_row, est.block)
        per.append((time.perf_counter() - t0) / len(t))
    return statistics.median(per)


def time_filterpy(rec, rig, settings, n: int) -> float:
    """Median seconds per predict + update of filterpy's UKF on the very same process model."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    from adhesion.estimators.model import frame_rate, process, stage_voltages, substeps

    est, z, r, u, t = prepared(rec, rig, settings)
    work = [np.empty(6) for _ in range(5)]
    us = np.empty((256, 2))
    rows = np.flatnonzero(est.soc >= 0)
    idx = est.soc[rows]
    current = {"n_sub": 1, "w_f": 0.0}

    def fx(x, dt):
        xp = np.empty_like(x)
        process(x, us, dt, current["n_sub"], current["w_f"], est.p, est.fp, xp, *work)
        return xp

    def hx(x):
        return x[idx]

    pts = MerweScaledSigmaPoints(est.n, alpha=settings.alpha, beta=settings.beta, kappa=settings.kappa)
    ukf = UnscentedKalmanFilter(dim_x=est.n, dim_z=len(idx), dt=1e-4, hx=hx, fx=fx, points=pts)
    ukf.x = est.x.copy()
    ukf.P = est.P.copy()
    ukf.Q = np.diag(est.noise.step + est.noise.rate * 1e-4 + est.noise.rate2 * 1e-8)
    per = []
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        t0 = time.perf_counter()
        uu = np.array([u[k - 1, 0], u[k - 1, 1], u[k, 0], u[k, 1]])
        current["w_f"] = frame_rate(ukf.x, est.p, est.fp)
        current["n_sub"] = substeps(ukf.x, uu, dt, current["w_f"], est.p, est.fp)
        stage_voltages(uu, dt, current["n_sub"], est.fp, us)
        ukf.predict(dt=dt)
        ukf.update(z[k, rows], R=np.diag(r[k, rows]))
        per.append(time.perf_counter() - t0)
    return statistics.median(per)


def time_many(rec, rig, settings, axles: int, repeats: int) -> float:
    """Samples per second per core with ``axles`` independent filters in one loop."""
    est, z, r, u, t = prepared(rec, rig, settings)
    Z = np.ascontiguousarray(np.broadcast_to(z, (axles, *z.shape)))
    R = np.ascontiguousarray(np.broadcast_to(r, (axles, *r.shape)))
    U = np.ascontiguousarray(np.broadcast_to(u, (axles, *u.shape)))
    rates = []
    for _ in range(repeats):
        X = np.tile(est.x, (axles, 1))
        PP = np.tile(est.P, (axles, 1, 1))
        MON = np.tile(est.mon, (axles, 1))
        out = np.empty((axles, len(t), N_OUT))
        t0 = time.perf_counter()
        loops.run_batch_many(est.parts, Z, R, U, t, X, PP, MON, out, est.block)
        rates.append(axles * len(t) / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--filterpy-samples", type=int, default=1500)
    args = ap.parse_args()
    sc = load_scenario("ch5_base", {"load": {"case": 3}, "duration": args.samples / 10_000})
    rec = simulate(sc)
    rig = sc.rig
    compact = EstimatorSettings(measurements="z1")
    thesis = EstimatorSettings(measurements="z1", formulation="thesis")
    for s in (compact, thesis):  # compile or load from cache before timing
        time_batch(rec.slice(0, 50), rig, s, 1)
    time_many(rec.slice(0, 50), rig, compact, 2, 1)
    print(f"{'filter':38s} {'us/sample':>10s} {'x real time @10kHz':>20s}")
    results = {}
    for label, s in (
        ("compact (11 states), z1, Heun", compact),
        ("compact (11 states), z1, RK4", EstimatorSettings(measurements="z1", integrator_order=4)),
        ("thesis (13 states), z1, Heun", thesis),
    ):
        sec = time_batch(rec, rig, s, args.repeats)
        results[label] = sec
        print(f"{label:38s} {1e6 * sec:10.2f} {1e-4 / sec:20.1f}")
    for label, s, ours in (
        ("compact, z1", compact, results["compact (11 states), z1, Heun"]),
        ("thesis, z1", thesis, results["thesis (13 states), z1, Heun"]),
    ):
        fp = time_filterpy(rec, rig, s, args.filterpy_samples)
        print(f"{'filterpy UKF, same model (' + label + ')':38s} {1e6 * fp:10.2f} {1e-4 / fp:20.1f}")
        print(f"  speed-up of the compiled UKF over filterpy ({label}): {fp / ours:.0f}x")
    print(f"{'axles':>6s} {'samples/s/core':>16s} {'per axle-sample us':>20s}")
    for axles in (1, 8, 32):
        rate = time_many(rec.slice(0, min(len(rec), 10_000)), rig, compact, axles, 3)
        print(f"{axles:6d} {rate:16.0f} {1e6 / rate:20.2f}")


if __name__ == "__main__":
    main()
