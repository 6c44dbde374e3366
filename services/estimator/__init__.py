"""The estimator service: sample batches in; estimates, torque-limit commands, alarms, events and
status out, per axle (worker), for every axle of a vehicle or of all (service)."""

from services.estimator.config import EstimatorServiceConfig
from services.estimator.service import EstimatorService, build_parser, main
from services.estimator.worker import AxleStats, AxleWorker

__all__ = ["AxleStats", "AxleWorker", "EstimatorService", "EstimatorServiceConfig", "build_parser", "main"]
