"""Friction estimators: KF (thesis 4.3), EKF (4.4) and UKF (4.5, 5.1) behind one interface.

The kinds of Kalman filter are registered in :data:`ESTIMATOR_KINDS` (kinds.py); the KF of
4.3 is :func:`adhesion.estimators.kf.run_kf`, a linear filter with a Polach fit after it.

The names below load on first use (PEP 562), so that a command that only lists the kinds, or
prints its help, does not import numba and compile-cache the kernels.
"""

from importlib import import_module

from adhesion.estimators.kinds import ESTIMATOR_KINDS

_LAZY = {
    "loops": ("adhesion.estimators.loops", None),
    "steps": ("adhesion.estimators.steps", None),
    "MEASUREMENT_SETS": ("adhesion.estimators.filters", "MEASUREMENT_SETS"),
    "EstimatorSettings": ("adhesion.estimators.filters", "EstimatorSettings"),
    "KalmanEstimator": ("adhesion.estimators.filters", "KalmanEstimator"),
    "ReplayReport": ("adhesion.estimators.replay", "ReplayReport"),
    "estimate_recording": ("adhesion.estimators.replay", "estimate_recording"),
}

__all__ = ["ESTIMATOR_KINDS", *_LAZY]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'adhesion.estimators' has no attribute {name!r}")
    module, attr = _LAZY[name]
    value = import_module(module) if attr is None else getattr(import_module(module), attr)
    globals()[name] = value
    return value
