"""Scenario files: a test programme of the rig, from a TOML file into a frozen dataclass.

A scenario names the rig (and overrides), the duration and sample rate, the drive control,
the speed command, the friction programme (named conditions or mu0 and D), the load
(generator resistance and/or a gradient), the sensors and the random seed. The thesis's
programmes ship with the package (``adhesion/data/scenarios``); ``list_scenarios()`` names them.

Layout (every table optional but ``[speed_command]`` and ``[friction]``)::

    name = "ch5-base"
    duration = 35.0            # s
    sample_rate = 10000.0      # Hz, default the rig's [sampling] rate
    seed = 1
    initial = "settle"         # "settle" (run settle_time at the t = 0 commands first),
                               # "rest" (magnetised, at standstill) or "cold" (all zero)
    settle_time = 2.0          # s
    contact_time = 0.0         # s, wheel lowered onto the roller
    [rig]                      # file (default the shipped rig), motor variant, overrides
    file = "huddersfield-rig.toml"
    motor = "motor_b"
    overrides = { mass = { normal_force = 300.0 } }
    [control]                  # adhesion.control.ControlSettings fields
    [speed_command]            # motor speed steps: values [rad/s] or values_over_pi
    times = [0, 5, 10]
    values_over_pi = [20, 30, 20]
    [friction]                 # condition steps: rig condition names or { mu0, residual_ratio }
    times = [0, 2]
    conditions = ["dry", { mu0 = 0.3, residual_ratio = 0.2 }]
    [load]
    cases = [inf, 3.0, 1.5, 1.0, 0.0]     # thesis Table 5-1 [ohm]; pick one with case
    case = 1
    resistance = { times = [0], values = [inf] }   # or a resistance programme [ohm]
    grade = { times = [0, 3.7], values = [0.07, 0.02] }  # gradient load [-]
    [sensors]
    noise = true               # inverter current, voltage and speed noise
    encoders = true            # speeds from encoder counts (else ideal)
    hall_clamp = true          # generator current through the clamp (else ideal)
    speed_window = 0.01        # s, window of the speed from counts
    unmeasured = []            # recording columns written as NaN, e.g. ["t_load"]
    [plant]                    # how the plant departs from the rig file (adhesion.departures):
    rotor_resistance_factor = 1.25   # the estimators keep the rig file
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from adhesion.control import ControlSettings
from adhesion.departures import PlantDeparture, departure_from_table
from adhesion.params import ParameterError, Rig, condition_from_table, deep_merge, default_rig_path, load_rig, read_toml
from adhesion.tables import check_fields, from_table, spec

OPTIONAL_MEASUREMENTS = ("omega_roller", "omega_wheel", "t_load", "roller_count", "wheel_count", "t_e_command")


@dataclass(frozen=True)
class Programme:
    """Piecewise-constant values: ``values[i]`` holds from ``times[i]`` until ``times[i+1]``."""

    times: np.ndarray  # s
    values: np.ndarray  # (n,) or (n, k)
    labels: tuple[str, ...] = ()

    def at(self, t):
        """Value(s) at time(s) t (before the first time: the first value)."""
        idx = np.clip(np.searchsorted(self.times, np.asarray(t, float), side="right") - 1, 0, len(self.times) - 1)
        return self.values[idx]

    @staticmethod
    def constant(value, label: str = "") -> Programme:
        return Programme(np.array([0.0]), np.atleast_1d(np.asarray(value, float)), (label,) if label else ())


@dataclass(frozen=True)
class SensorSettings:
    noise: bool = True  # inverter signals with noise
    encoders: bool = True  # speeds from encoder counts
    hall_clamp: bool = True  # load through the Hall clamp
    speed_window: float = spec(0.01, unit="s", gt=0.0)
    unmeasured: tuple[str, ...] = spec((), choices=OPTIONAL_MEASUREMENTS)  # recording columns written as NaN
    # a roller encoder that fails: its counter stops from start to end (the pulses it misses stay
    # lost); the drive's slip loop and the samples both see it
    roller_encoder_loss_start: float = spec(math.inf, unit="s", ge=0.0, finite=False)
    roller_encoder_loss_end: float = spec(math.inf, unit="s", ge=0.0, finite=False)

    def __post_init__(self):
        check_fields(self, "sensors")
        if self.roller_encoder_loss_end < self.roller_encoder_loss_start:
            raise ParameterError(
                f"sensors.roller_encoder_loss_end: {self.roller_encoder_loss_end} is before "
                f"roller_encoder_loss_start {self.roller_encoder_loss_start}"
            )


@dataclass(frozen=True)
class Scenario:
    name: str
    rig: Rig
    duration: float  # s
    sample_rate: float  # Hz
    seed: int
    speed_command: Programme  # motor speed [rad/s]
    friction: Programme  # columns mu0 [-], residual_ratio [-]
    load_resistance: Programme  # ohm (inf = generator disconnected)
    grade: Programme  # gradient [-] (rise / run) of the equivalent slope
    control: ControlSettings = field(default_factory=ControlSettings)
    sensors: SensorSettings = field(default_factory=SensorSettings)
    plant: PlantDeparture = field(default_factory=PlantDeparture)  # the plant off the rig file
    initial: str = "settle"
    settle_time: float = 2.0  # s
    contact_time: float = 0.0  # s
    description: str = ""
    source: str = "<memory>"

    @property
    def n_samples(self) -> int:
        return int(round(self.duration * self.sample_rate)) + 1

    def load_programmes(self) -> tuple[Programme, Programme]:
        """(T_load / w_r [N m s/rad], constant load torque [N m]) as programmes.

        The gradient is turned into a torque on the roller as the component of the weight
        carried by the wheelset along the slope: T = R_r n_c F_N sin(atan(grade)), the
        roller's surface standing in for the track under a vehicle of weight n_c F_N.
        """
        load = self.rig.load
        coeff = np.array([load.torque_coefficient(float(r)) for r in self.load_resistance.values])
        rig = self.rig
        weight = rig.geometry.contacts * rig.mass.normal_force
        torque = rig.geometry.roller_radius * weight * np.sin(np.arctan(self.grade.values.astype(float)))
        return Programme(self.load_resistance.times, coeff), Programme(self.grade.times, torque)

    def with_changes(self, **changes) -> Scenario:
        return dataclasses.replace(self, **changes)


# --- loading -----------------------------------------------------------------------------------


def scenario_dir() -> Path:
    return Path(str(resources.files("adhesion.data").joinpath("scenarios")))


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in scenario_dir().glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or the shipped scenario of that name."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    shipped = scenario_dir() / f"{Path(name_or_path).stem}.toml"
    if shipped.exists() and not p.exists():
        return shipped
    if p.exists():
        return p
    import difflib

    from adhesion.vehicle_sim import list_vehicle_scenarios  # here: vehicle_sim imports this module

    shipped_names = list_scenarios() + list_vehicle_scenarios()
    close = difflib.get_close_matches(Path(name_or_path).stem, shipped_names, n=1)
    raise ParameterError(
        f"scenario {str(name_or_path)!r}: no such file, and no shipped scenario of that name"
        + (f" (did you mean {close[0]!r}?)" if close else "")
        + f" (shipped: {', '.join(shipped_names)})"
    )


_TOP_KEYS = {
    "name",
    "description",
    "duration",
    "sample_rate",
    "seed",
    "initial",
    "settle_time",
    "contact_time",
    "rig",
    "control",
    "speed_command",
    "friction",
    "load",
    "sensors",
    "plant",
}


def _number(v: Any, where: str, positive: bool = False, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParameterError(f"{where}: expected a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ParameterError(f"{where}: expected a finite number, got {v}")
    if positive and not v > 0:
        raise ParameterError(f"{where}: must be positive, got {v}")
    return v


def _times(table: Mapping, where: str, n: int) -> np.ndarray:
    if "times" not in table:
        raise ParameterError(f"{where}.times: missing value")
    times = table["times"]
    if not isinstance(times, list) or not times:
        raise ParameterError(f"{where}.times: expected a non-empty list of times [s]")
    t = np.array([_number(x, f"{where}.times[{i}]") for i, x in enumerate(times)])
    if len(t) != n:
        raise ParameterError(f"{where}: {len(t)} times but {n} values")
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ParameterError(f"{where}.times[{i}]: times must increase, got {t[i - 1]} then {t[i]}")
    if t[0] < 0:
        raise ParameterError(f"{where}.times[0]: must not be negative, got {t[0]}")
    return t


def _value_programme(table: Any, where: str, allow_inf: bool = False, nonnegative: bool = True) -> Programme:
    if isinstance(table, (int, float)) and not isinstance(table, bool):
        return Programme.constant(_number(table, where, allow_inf=allow_inf))
    if not isinstance(table, dict):
        raise ParameterError(f"{where}: expected a number or {{ times = [...], values = [...] }}")
    unknown = sorted(set(table) - {"times", "values", "values_over_pi"})
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}: unknown key (known: times, values, values_over_pi)")
    if ("values" in table) == ("values_over_pi" in table):
        raise ParameterError(f"{where}: give exactly one of values, values_over_pi")
    key = "values" if "values" in table else "values_over_pi"
    raw = table[key]
    if not isinstance(raw, list) or not raw:
        raise ParameterError(f"{where}.{key}: expected a non-empty list")
    vals = np.array([_number(x, f"{where}.{key}[{i}]", allow_inf=allow_inf) for i, x in enumerate(raw)])
    if key == "values_over_pi":
        vals = vals * math.pi
    if nonnegative and np.any(vals < 0):
        i = int(np.flatnonzero(vals < 0)[0])
        raise ParameterError(f"{where}.{key}[{i}]: must not be negative, got {vals[i]}")
    return Programme(_times(table, where, len(vals)), vals)


def _friction_programme(table: Any, rig: Rig, where: str) -> Programme:
    if not isinstance(table, dict):
        raise ParameterError(f"{where}: expected a table with times and conditions")
    unknown = sorted(set(table) - {"times", "conditions"})
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}: unknown key (known: times, conditions)")
    conds = table.get("conditions")
    if not isinstance(conds, list) or not conds:
        raise ParameterError(f"{where}.conditions: expected a non-empty list of condition names or tables")
    values, labels = [], []
    for i, c in enumerate(conds):
        w = f"{where}.conditions[{i}]"
        if isinstance(c, str):
            if c not in rig.creep.conditions:
                raise ParameterError(
                    f"{w}: unknown condition {c!r} (the rig defines: {', '.join(sorted(rig.creep.conditions))})"
                )
            cond = rig.creep.conditions[c]
            labels.append(c)
        else:
            cond = condition_from_table(c, w)
            labels.append(_name_of(cond, rig))
        values.append((cond.mu0, cond.residual_ratio))
    return Programme(_times(table, where, len(values)), np.array(values), tuple(labels))


def _name_of(cond, rig: Rig) -> str:
    for name, c in rig.creep.conditions.items():
        if math.isclose(c.mu0, cond.mu0) and math.isclose(c.residual_ratio, cond.residual_ratio):
            return name
    return f"mu0={cond.mu0:g}"


def _load_programmes(table: Any, where: str) -> tuple[Programme, Programme]:
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ParameterError(f"{where}: expected a table")
    unknown = sorted(set(table) - {"cases", "case", "resistance", "grade"})
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}: unknown key (known: cases, case, resistance, grade)")
    if "resistance" in table and "cases" in table:
        raise ParameterError(f"{where}: give either resistance or cases with case, not both")
    if "cases" in table:
        cases = table["cases"]
        if not isinstance(cases, list) or not cases:
            raise ParameterError(f"{where}.cases: expected a list of resistances [ohm]")
        case = table.get("case", 0)
        if isinstance(case, bool) or not isinstance(case, int) or not 0 <= case < len(cases):
            raise ParameterError(f"{where}.case: expected an integer from 0 to {len(cases) - 1}, got {case!r}")
        r = _number(cases[case], f"{where}.cases[{case}]", allow_inf=True)
        if r < 0:
            raise ParameterError(f"{where}.cases[{case}]: must not be negative, got {r}")
        resistance = Programme.constant(r, f"case {case}")
    elif "resistance" in table:
        resistance = _value_programme(table["resistance"], f"{where}.resistance", allow_inf=True)
    else:
        resistance = Programme.constant(math.inf)
    grade = (
        _value_programme(table["grade"], f"{where}.grade", nonnegative=False)
        if "grade" in table
        else Programme.constant(0.0)
    )
    return resistance, grade


def scenario_from_dict(data: Mapping, source: str = "<memory>", base_dir: Path | None = None) -> Scenario:
    """Build and check a :class:`Scenario` from parsed TOML tables."""
    data = dict(data)
    w = source
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ParameterError(f"{w}: {unknown[0]}: unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    rig_table = data.get("rig", {}) or {}
    if not isinstance(rig_table, dict):
        raise ParameterError(f"{w}: [rig]: expected a table")
    bad = sorted(set(rig_table) - {"file", "motor", "overrides"})
    if bad:
        raise ParameterError(f"{w}: [rig] {bad[0]}: unknown key (known: file, motor, overrides)")
    rig_file = rig_table.get("file")
    if rig_file is None:
        rig_path = default_rig_path()
    else:
        rig_path = Path(rig_file)
        if not rig_path.is_absolute():
            candidates = [(base_dir or Path.cwd()) / rig_path, default_rig_path().parent / rig_path]
            rig_path = next((c for c in candidates if c.exists()), candidates[0])
    overrides = rig_table.get("overrides", {})
    if not isinstance(overrides, dict):
        raise ParameterError(f"{w}: [rig] overrides: expected a table in the rig file's layout")
    rig = load_rig(rig_path, overrides=overrides, motor=rig_table.get("motor"))

    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ParameterError(f"{w}: name: expected text")
    if "duration" not in data:
        raise ParameterError(f"{w}: duration: missing value")
    duration = _number(data["duration"], f"{w}: duration", positive=True)
    rate = _number(data.get("sample_rate", rig.sampling.rate), f"{w}: sample_rate", positive=True)
    if not 100.0 <= rate <= 1.0e6:
        raise ParameterError(f"{w}: sample_rate: {rate} Hz is outside 100 Hz .. 1 MHz")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"{w}: seed: expected a non-negative integer, got {seed!r}")
    initial = data.get("initial", "settle")
    if initial not in ("settle", "rest", "cold"):
        raise ParameterError(f"{w}: initial: expected 'settle', 'rest' or 'cold', got {initial!r}")
    settle = _number(data.get("settle_time", 2.0), f"{w}: settle_time")
    if settle < 0:
        raise ParameterError(f"{w}: settle_time: must not be negative")
    contact = _number(data.get("contact_time", 0.0), f"{w}: contact_time")
    if "speed_command" not in data:
        raise ParameterError(f"{w}: [speed_command]: missing table")
    speed = _value_programme(data["speed_command"], f"{w}: [speed_command]", nonnegative=False)
    if "friction" not in data:
        raise ParameterError(f"{w}: [friction]: missing table")
    friction = _friction_programme(data["friction"], rig, f"{w}: [friction]")
    resistance, grade = _load_programmes(data.get("load"), f"{w}: [load]")
    control = from_table(ControlSettings, data.get("control") or {}, f"{w}: [control]")
    sensors = from_table(SensorSettings, data.get("sensors") or {}, f"{w}: [sensors]")
    if sensors.speed_window * rate < 1:
        raise ParameterError(f"{w}: [sensors] speed_window: shorter than one sample at {rate} Hz")
    plant = departure_from_table(data.get("plant") or {}, f"{w}: [plant]")
    desc = data.get("description", "")
    return Scenario(
        name=name,
        rig=rig,
        duration=duration,
        sample_rate=rate,
        seed=seed,
        speed_command=speed,
        friction=friction,
        load_resistance=resistance,
        grade=grade,
        control=control,
        sensors=sensors,
        plant=plant,
        initial=initial,
        settle_time=settle,
        contact_time=contact,
        description=desc if isinstance(desc, str) else "",
        source=source,
    )


def load_scenario(name_or_path: str | Path, overrides: Mapping | None = None) -> Scenario:
    """Load a scenario file (or a shipped scenario by name), with optional overrides.

    overrides : nested tables in the scenario layout, e.g. ``{"load": {"case": 3}}`` or
        ``{"rig": {"overrides": {"mass": {"normal_force": 300.0}}}}``.
    """
    path = resolve_scenario_path(name_or_path)
    data = read_toml(path)
    if overrides:
        data = deep_merge(data, overrides)
    return scenario_from_dict(data, source=str(path), base_dir=path.parent)
