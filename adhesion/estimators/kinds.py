"""The registry of Kalman filter kinds (no numba here, so that a command line can list them cheaply).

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

