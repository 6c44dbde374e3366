"""Estimator and condition settings from a TOML file, checked key by key.

[estimator]            # adhesion.estimators.EstimatorSettings fields
kind = "ukf"
measurements = "z2"
residual_ratio = 0.35
[condition]            # adhesion.detect.ConditionSettings fields
unknown_std = 0.05
"""

from __future__ import annotations

from pathlib import Path

from adhesion.detect import ConditionSettings
from adhesion.estimators.filters import EstimatorSettings
from adhesion.params import ParameterError, read_toml
from adhesion.tables import from_table


def load_estimator_config(path: str | Path) -> tuple[EstimatorSettings, ConditionSettings]:
    data = read_toml(path)
    unknown = sorted(set(data) - {"estimator", "condition"})
    if unknown:
        raise ParameterError(f"{path}: [{unknown[0]}]: unknown section (known: estimator, condition)")
    est = from_table(EstimatorSettings, data.get("estimator", {}), f"{path}: [estimator]")
    cond = from_table(ConditionSettings, data.get("condition", {}), f"{path}: [condition]")
    return est, cond
