"""Friction estimators: KF (thesis 4.3), EKF (4.4) and UKF (4.5, 5.1) behind one interface.

The kinds of Kalman filter are registered in :data:`ESTIMATOR_KINDS` (kinds.py); the KF of
4.3 is :func:`adhesion.estimators.kf.run_kf`, a linear filter with a Polach fit after it.
"""

from adhesion.estimators import loops, steps
from adhesion.estimators.filters import MEASUREMENT_SETS, EstimatorSettings, KalmanEstimator
from adhesion.estimators.kinds import ESTIMATOR_KINDS
from adhesion.estimators.replay import ReplayReport, estimate_recording

__all__ = [
    "ESTIMATOR_KINDS",
    "MEASUREMENT_SETS",
    "EstimatorSettings",
    "KalmanEstimator",
    "ReplayReport",
    "estimate_recording",
    "loops",
    "steps",
]
