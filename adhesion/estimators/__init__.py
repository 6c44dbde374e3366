"""Friction estimators: KF (thesis 4.3), EKF (4.4) and UKF (4.5, 5.1) behind one interface."""

from adhesion.estimators.filters import MEASUREMENT_SETS, EstimatorSettings, KalmanEstimator
from adhesion.estimators.replay import ReplayReport, estimate_recording

__all__ = ["MEASUREMENT_SETS", "EstimatorSettings", "KalmanEstimator", "ReplayReport", "estimate_recording"]
