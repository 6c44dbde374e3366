"""The estimator service: sample batches in; estimates, torque-limit commands, alarms, events and
status out, per axle (worker), for every axle of a vehicle or of all (service).

The names below load on first use: a command that needs only the work's settings
(:mod:`services.estimator.work`, as ``adhesion up`` does) does not load the filters."""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "EstimatorServiceConfig": "config",
    "EstimatorService": "service",
    "build_parser": "service",
    "main": "service",
    "AxleStats": "worker",
    "AxleWorker": "worker",
}

__all__ = ["AxleStats", "AxleWorker", "EstimatorService", "EstimatorServiceConfig", "build_parser", "main"]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"services.estimator.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'services.estimator' has no attribute {name!r}")
