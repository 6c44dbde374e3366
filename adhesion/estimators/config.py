"""Estimator and condition settings from a TOML file, checked key by key.

[estimator]            # adhesion.estimators.EstimatorSettings fields
kind = "ukf"
measurements = "z2"
residual_ratio = 0.35
[condition]            # adhesion.detect.ConditionSettings fields
unknown_std = 0.05
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

from adhesion.detect import ConditionSettings
from adhesion.estimators.filters import EstimatorSettings
from adhesion.params import ParameterError, read_toml


def _build(cls, table, where: str):
    if not isinstance(table, dict):
        raise ParameterError(f"{where}: expected a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(fields)})")
    values = {}
    for k, v in table.items():
        hint = hints[k]
        origin = typing.get_origin(hint)
        if hint is bool and not isinstance(v, bool):
            raise ParameterError(f"{where}.{k}: expected true or false, got {v!r}")
        if hint is str and not isinstance(v, str):
            raise ParameterError(f"{where}.{k}: expected text, got {v!r}")
        if hint is float or (origin is typing.Union and float in typing.get_args(hint)):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParameterError(f"{where}.{k}: expected a number, got {v!r}")
            v = float(v)
        if hint is int and (isinstance(v, bool) or not isinstance(v, int)):
            raise ParameterError(f"{where}.{k}: expected an integer, got {v!r}")
        if origin is tuple:
            v = tuple(v)
        values[k] = v
    try:
        return cls(**values)
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None


def load_estimator_config(path: str | Path) -> tuple[EstimatorSettings, ConditionSettings]:
    data = read_toml(path)
    unknown = sorted(set(data) - {"estimator", "condition"})
    if unknown:
        raise ParameterError(f"{path}: [{unknown[0]}]: unknown section (known: estimator, condition)")
    est = _build(EstimatorSettings, data.get("estimator", {}), f"{path}: [estimator]")
    cond = _build(ConditionSettings, data.get("condition", {}), f"{path}: [condition]")
    return est, cond
