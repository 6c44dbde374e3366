"""The registry of Kalman filter kinds, and the work the estimator service does by default (no
numba here, so that a command line can list them cheaply).

To add a kind: write its predict kernel in steps.py with the common signature
``(x, P, uu, dt, noise, weights, p, fp, ws) -> ok``, give it a code here, and add its branch to
``steps.predict``. Settings, the command line and the estimator read this table.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EstimatorKind:
    name: str
    code: int  # the branch of steps.predict
    description: str


UKF, EKF = 0, 1


ESTIMATOR_KINDS = {
    k.name: k
    for k in (
        EstimatorKind("ukf", UKF, "unscented Kalman filter (thesis 4.5, 5.1): sigma points through the plant"),
        EstimatorKind("ekf", EKF, "extended Kalman filter (thesis 4.4): the plant's Jacobian by central differences"),
    )
}


# filter steps per second of the service, and of a replay by default (so that a replay gives the
# service's estimates): within 0.002 of the full-rate mu0 RMS on every programme and mismatch
# case whose condition the filter states, onsets within 8 ms, at a third of the cost
# (benchmarks/filter_rate.py, docs/benchmarks/filter_rate.json). Not lower: 1.25 kHz states every onset
# within 6.4 ms of the every-sample filter's, in the re-adhesion loop too, but on the ch4_5
# programme its mu0 RMS is 0.0026 above the full rate's
SERVICE_FILTER_RATE = 2000.0
