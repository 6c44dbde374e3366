"""The one TOML-to-dataclass converter: types from hints, ranges from fields, keys named."""

import dataclasses
import math
from collections.abc import Mapping

import pytest

from adhesion.estimators import EstimatorSettings
from adhesion.estimators.config import load_estimator_config
from adhesion.params import Condition
from adhesion.tables import ParameterError, check_fields, from_table, spec


@dataclasses.dataclass(frozen=True)
class Example:
    rate: float = spec(unit="Hz", gt=0.0)
    window: float | None = spec(None, unit="s", gt=0.0, le=1.0)
    count: int = spec(3, ge=1)
    mode: str = spec("a", choices=("a", "b"))
    pair: tuple[float, float] = (0.0, 1.0)
    names: tuple[str, ...] = spec((), choices=("x", "y"))
    radius: float = spec(1.0, gt=0.0, finite=False)
    table: dict[str, float] = dataclasses.field(default_factory=dict)
    parts: Mapping[str, Condition] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        check_fields(self, "example")


W = "f.toml: [example]"


def test_values_are_converted_and_defaults_kept():
    e = from_table(Example, {"rate": 10, "window": 0.5, "pair": [1, 2], "names": ["y"], "radius": math.inf,
                             "table": {"k": 3}, "parts": {"dry": {"mu0": 0.5, "residual_ratio": 0.4}}}, W)  # fmt: skip
    assert e.rate == 10.0 and isinstance(e.rate, float)
    assert e.window == 0.5 and e.pair == (1.0, 2.0) and e.names == ("y",) and math.isinf(e.radius)
    assert e.table == {"k": 3.0} and isinstance(e.table["k"], float)
    assert e.parts["dry"] == Condition(0.5, 0.4)
    assert e.count == 3 and e.mode == "a"


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({}, r"\[example\] rate: missing value"),
        ({"rate": 1, "speed": 2}, r"\[example\] speed: unknown key \(known keys: rate, window"),
        ({"rate": "fast"}, r"\[example\] rate: expected a number, got str 'fast'"),
        ({"rate": True}, r"\[example\] rate: expected a number, got bool"),
        ({"rate": 0}, r"\[example\] rate: must be positive, got 0.0"),
        ({"rate": math.nan}, r"\[example\] rate: NaN is not a value"),
        ({"rate": math.inf}, r"\[example\] rate: must be finite"),
        # float | None fields are checked as floats (they were not before this converter)
        ({"rate": 1, "window": "x"}, r"\[example\] window: expected a number"),
        ({"rate": 1, "window": 2.0}, r"\[example\] window: must lie in \(0, 1\], got 2.0"),
        ({"rate": 1, "count": 1.5}, r"\[example\] count: expected an integer"),
        ({"rate": 1, "mode": "c"}, r"\[example\] mode: 'c' is not one of a, b"),
        ({"rate": 1, "pair": [1]}, r"\[example\] pair: expected a list of 2 values"),
        ({"rate": 1, "names": ["z"]}, r"\[example\] names: 'z' is not one of x, y"),
        ({"rate": 1, "table": {"k": "v"}}, r"\[example\] table.k: expected a number"),
        (
            {"rate": 1, "parts": {"dry": {"mu0": 3.0, "residual_ratio": 0.4}}},
            r"\[example\] parts.dry.mu0: must lie in \(0, 2\], got 3.0",
        ),
        ({"rate": 1, "parts": {"dry": {"mu": 0.3}}}, r"\[example\] parts.dry.mu: unknown key"),
    ],
)
def test_bad_values_name_the_file_section_and_key(table, message):
    with pytest.raises(ParameterError, match=message):
        from_table(Example, table, W)


def test_direct_construction_meets_the_same_ranges():
    with pytest.raises(ParameterError, match=r"^example.window: must lie in \(0, 1\]"):
        Example(rate=1.0, window=5.0)
    with pytest.raises(ParameterError, match=r"^example.rate: must be positive"):
        Example(rate=-1.0)


def test_estimator_config_file_checks_optional_floats(tmp_path):
    path = tmp_path / "est.toml"
    path.write_text('[estimator]\nencoder_speed_variance = "small"\n')
    with pytest.raises(ParameterError, match=r"est.toml: \[estimator\] encoder_speed_variance: expected a number"):
        load_estimator_config(path)
    path.write_text("[estimator]\nencoder_speed_variance = -0.1\n")
    with pytest.raises(ParameterError, match=r"\[estimator\] encoder_speed_variance: must be positive"):
        load_estimator_config(path)
    path.write_text('[estimator]\nencoder_speed_variance = 0.05\nkind = "ekf"\n[condition]\nlow_adhesion = ["low"]\n')
    est, cond = load_estimator_config(path)
    assert est == EstimatorSettings(encoder_speed_variance=0.05, kind="ekf")
    assert cond.low_adhesion == ("low",)
    path.write_text("[condition]\ndry_above = 0.1\n")
    with pytest.raises(ParameterError, match=r"\[condition\] dry_above: need dry_above > wet_above"):
        load_estimator_config(path)
