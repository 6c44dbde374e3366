"""Rig parameters: TOML files into frozen dataclasses.

A rig file has the layout of ``huddersfield-rig.toml`` (shipped with the package and the
default). Every field below carries its unit in the comment. Loading checks each key: an
unknown key, a missing value, a wrong type or a non-physical value raises
:class:`ParameterError` with the file, the section and the key named.

Overrides (a scenario's ``[rig]`` table, ``--rig-set section.key=value`` on the command
line, or a motor variant such as ``[motor_b]``) are merged before validation, so the rig
file itself is never edited.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

DEFAULT_RIG_NAME = "huddersfield-rig.toml"


class ParameterError(ValueError):
    """A parameter file (rig, scenario or configuration) is not acceptable; the message names the key."""


# --- the dataclasses -------------------------------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    wheel_radius: float  # m, rolling radius of the wheel at the contact
    roller_radius: float  # m, rolling radius of the roller
    wheel_profile_radius: float  # m, lateral radius of the wheel tread (inf = conical)
    roller_profile_radius: float  # m, lateral crown radius of the roller
    gear_ratio: float  # -, motor speed / wheelset speed
    contacts: int  # -, wheel-roller contacts per wheelset


@dataclass(frozen=True)
class Mass:
    normal_force: float  # N, per contact
    motor_inertia: float  # kg m^2, rotor + pinion
    wheelset_inertia: float  # kg m^2, axle + wheels + gear wheel
    roller_inertia: float  # kg m^2, roller axle with rollers and pulley


@dataclass(frozen=True)
class Material:
    youngs_modulus: float  # Pa
    poisson_ratio: float  # -

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))


@dataclass(frozen=True)
class Motor:
    stator_resistance: float  # ohm, Rs
    rotor_resistance: float  # ohm, Rr (referred to the stator)
    stator_leakage_inductance: float  # H, Lls
    rotor_leakage_inductance: float  # H, Llr
    magnetizing_inductance: float  # H, Lm
    pole_pairs: int  # -, n_p
    rated_power: float  # W
    rated_torque: float  # N m
    torque_limit: float  # N m, limit of the speed controller's torque command
    rated_rotor_flux: float  # Wb, rotor flux command of the field-oriented control
    dc_link_voltage: float  # V; stator voltage magnitude limited to dc_link_voltage / sqrt(3)

    @property
    def stator_inductance(self) -> float:
        """Ls = Lls + Lm [H]."""
        return self.stator_leakage_inductance + self.magnetizing_inductance

    @property
    def rotor_inductance(self) -> float:
        """Lr = Llr + Lm [H]."""
        return self.rotor_leakage_inductance + self.magnetizing_inductance

    @property
    def leakage_coefficient(self) -> float:
        """sigma = 1 - Lm^2 / (Ls Lr) [-]."""
        return 1.0 - self.magnetizing_inductance**2 / (self.stator_inductance * self.rotor_inductance)

    @property
    def rotor_time_constant(self) -> float:
        """tau_r = Lr / Rr [s]."""
        return self.rotor_inductance / self.rotor_resistance

    @property
    def max_phase_voltage(self) -> float:
        """Largest stator voltage magnitude in the alpha-beta frame, dc_link / sqrt(3) [V]."""
        return self.dc_link_voltage / math.sqrt(3.0)


@dataclass(frozen=True)
class Load:
    flux_constant: float  # V s/rad, k_phi of the permanent-magnet DC generator
    armature_resistance: float  # ohm, R_a
    belt_ratio: float  # -, generator speed / roller speed

    def torque_coefficient(self, load_resistance: float) -> float:
        """T_load / w_r = belt^2 k_phi^2 / (R_a + R_L) [N m s/rad]; 0 when R_L = inf (thesis 3-7..3-13)."""
        if math.isinf(load_resistance):
            return 0.0
        return (self.belt_ratio * self.flux_constant) ** 2 / (self.armature_resistance + load_resistance)

    def current(self, roller_speed, load_resistance: float):
        """Generator current I_dc = belt k_phi w_r / (R_a + R_L) [A] from the roller speed [rad/s]."""
        if math.isinf(load_resistance):
            return 0.0 * roller_speed
        return self.belt_ratio * self.flux_constant * roller_speed / (self.armature_resistance + load_resistance)

    @property
    def torque_per_amp(self) -> float:
        """T_load / I_dc = belt k_phi [N m/A]."""
        return self.belt_ratio * self.flux_constant


@dataclass(frozen=True)
class Condition:
    mu0: float  # -, friction coefficient of the condition
    residual_ratio: float  # -, D: friction at infinite slip velocity / mu0


@dataclass(frozen=True)
class Creep:
    k_a: float  # -, Polach reduction factor in the adhesion area
    k_s: float  # -, Polach reduction factor in the slip area
    friction_decay: float  # s/m, B: exponential decrease of friction with slip velocity
    conditions: Mapping[str, Condition] = field(default_factory=dict)  # named contact conditions


@dataclass(frozen=True)
class Sensors:
    encoder_pulses_per_rev: int  # -, per revolution of each axle encoder
    hall_clamp_sensitivity: float  # V/A
    hall_clamp_accuracy: tuple[float, float]  # (-, A): fraction of reading, absolute
    current_noise_std: float  # A, inverter stator current noise
    voltage_noise_std: float  # V, inverter stator voltage noise
    motor_speed_noise_std: float  # rad/s, inverter speed feedback noise


@dataclass(frozen=True)
class Sampling:
    rate: float  # Hz


@dataclass(frozen=True)
class ContactPatch:
    """Hertz contact ellipse and Kalker's coefficient derived from the geometry."""

    a: float  # m, semi-axis in the rolling direction
    b: float  # m, lateral semi-axis
    c11: float  # -, Kalker's longitudinal creepage coefficient
    max_pressure: float  # Pa, p0


@dataclass(frozen=True)
class Rig:
    name: str
    geometry: Geometry
    mass: Mass
    material: Material
    motor: Motor
    load: Load
    creep: Creep
    sensors: Sensors
    sampling: Sampling
    motor_variants: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    source: str = "<memory>"

    @cached_property
    def contact(self) -> ContactPatch:
        """Hertz ellipse (a along the rolling direction) and Kalker c11 of one wheel-roller contact."""
        from adhesion import contact

        g, m = self.geometry, self.material
        a, b, p0 = contact.hertz_ellipse(
            normal_force=self.mass.normal_force,
            curvature_rolling=0.5 * (1.0 / g.wheel_radius + 1.0 / g.roller_radius),
            curvature_lateral=0.5 * (1.0 / g.wheel_profile_radius + 1.0 / g.roller_profile_radius),
            youngs_modulus=m.youngs_modulus,
            poisson_ratio=m.poisson_ratio,
        )
        c11 = contact.kalker_c11(a / b, m.poisson_ratio)
        return ContactPatch(a=float(a), b=float(b), c11=float(c11), max_pressure=float(p0))

    @property
    def equivalent_inertia(self) -> float:
        """J_eq = J_motor + J_wheelset / i^2, at the motor shaft [kg m^2]."""
        return self.mass.motor_inertia + self.mass.wheelset_inertia / self.geometry.gear_ratio**2

    def condition(self, name: str) -> Condition:
        try:
            return self.creep.conditions[name]
        except KeyError:
            known = ", ".join(sorted(self.creep.conditions))
            raise ParameterError(f"unknown contact condition {name!r}; the rig defines: {known}") from None


# --- checks ------------------------------------------------------------------------------------

_POSITIVE = "positive"
_NONNEGATIVE = "non-negative"
# per (section, key): the physical range a value must lie in
_RANGES: dict[tuple[str, str], str] = {}
for _sec, _cls in (("geometry", Geometry), ("mass", Mass), ("motor", Motor), ("load", Load), ("sampling", Sampling)):
    for _f in dataclasses.fields(_cls):
        _RANGES[(_sec, _f.name)] = _POSITIVE
_RANGES[("load", "armature_resistance")] = _NONNEGATIVE
_RANGES[("material", "youngs_modulus")] = _POSITIVE
for _k in ("k_a", "k_s", "friction_decay"):
    _RANGES[("creep", _k)] = _NONNEGATIVE
for _k in ("current_noise_std", "voltage_noise_std", "motor_speed_noise_std"):
    _RANGES[("sensors", _k)] = _NONNEGATIVE
_RANGES[("sensors", "encoder_pulses_per_rev")] = _POSITIVE
_RANGES[("sensors", "hall_clamp_sensitivity")] = _POSITIVE

_SECTIONS = {
    "geometry": Geometry,
    "mass": Mass,
    "material": Material,
    "motor": Motor,
    "load": Load,
    "creep": Creep,
    "sensors": Sensors,
    "sampling": Sampling,
}
# keys whose value may be infinite
_MAY_BE_INF = {("geometry", "wheel_profile_radius"), ("geometry", "roller_profile_radius")}


def _where(source: str, section: str, key: str | None = None) -> str:
    return f"{source}: [{section}]" + (f" {key}" if key else "")


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check one value against a field's type hint, converting int to float where a float is asked."""
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if math.isnan(value):
            raise ParameterError(f"{where}: NaN is not a value")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ParameterError(f"{where}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ParameterError(f"{where}: expected text, got {type(value).__name__} {value!r}")
        return value
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ParameterError(f"{where}: expected a list of {len(args)} numbers, got {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    raise TypeError(f"no coercion for {hint}")  # a programming error, not a user's


def _build_section(cls, table: Any, source: str, section: str):
    if not isinstance(table, dict):
        raise ParameterError(f"{_where(source, section)}: expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.name != "conditions"]
    unknown = sorted(set(table) - set(names) - ({"conditions"} if cls is Creep else set()))
    if unknown:
        raise ParameterError(f"{_where(source, section, unknown[0])}: unknown key (known keys: {', '.join(names)})")
    values = {}
    for name in names:
        where = _where(source, section, name)
        if name not in table:
            raise ParameterError(f"{where}: missing value")
        v = _coerce(table[name], hints[name], where)
        if isinstance(v, float) and math.isinf(v) and (section, name) not in _MAY_BE_INF:
            raise ParameterError(f"{where}: must be finite, got {v}")
        rule = _RANGES.get((section, name))
        if rule == _POSITIVE and not v > 0:
            hint = " (Ls = Lls + Lm: a leakage of zero or less means Lm >= Ls)" if "leakage" in name else ""
            raise ParameterError(f"{where}: must be positive, got {v}{hint}")
        if rule == _NONNEGATIVE and not v >= 0:
            raise ParameterError(f"{where}: must not be negative, got {v}")
        values[name] = v
    if cls is Creep:
        values["conditions"] = _build_conditions(table.get("conditions", {}), source)
    return cls(**values)


def _build_conditions(table: Any, source: str) -> Mapping[str, Condition]:
    if not isinstance(table, dict):
        raise ParameterError(f"{_where(source, 'creep.conditions')}: expected a table")
    out = {}
    for name, entry in table.items():
        out[name] = _build_condition(entry, f"{source}: [creep.conditions] {name}")
    return MappingProxyType(out)


def _build_condition(entry: Any, where: str) -> Condition:
    if not isinstance(entry, dict):
        raise ParameterError(f"{where}: expected {{ mu0 = ..., residual_ratio = ... }}, got {entry!r}")
    unknown = sorted(set(entry) - {"mu0", "residual_ratio"})
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}: unknown key (known keys: mu0, residual_ratio)")
    vals = {}
    for k in ("mu0", "residual_ratio"):
        if k not in entry:
            raise ParameterError(f"{where}.{k}: missing value")
        vals[k] = _coerce(entry[k], float, f"{where}.{k}")
    if not 0.0 < vals["mu0"] <= 2.0:
        raise ParameterError(f"{where}.mu0: must lie in (0, 2], got {vals['mu0']}")
    if not 0.0 <= vals["residual_ratio"] <= 1.0:
        raise ParameterError(f"{where}.residual_ratio: must lie in [0, 1], got {vals['residual_ratio']}")
    return Condition(**vals)


def condition_from_table(entry: Any, where: str) -> Condition:
    """A condition given inline, ``{ mu0 = 0.4, residual_ratio = 0.6 }``, checked like the rig's."""
    return _build_condition(entry, where)


# rig keys that are often written in the wrong unit, with the range a lab rig or a vehicle spans
_PLAUSIBLE = {
    ("geometry", "wheel_radius"): (0.02, 1.0, "m"),
    ("geometry", "roller_radius"): (0.02, 3.0, "m"),
    ("mass", "normal_force"): (1.0, 2.0e5, "N"),
    ("motor", "stator_resistance"): (1e-3, 500.0, "ohm"),
    ("motor", "rotor_resistance"): (1e-3, 500.0, "ohm"),
    ("motor", "magnetizing_inductance"): (1e-4, 20.0, "H"),
    ("motor", "stator_leakage_inductance"): (1e-6, 5.0, "H"),
    ("motor", "rotor_leakage_inductance"): (1e-6, 5.0, "H"),
    ("motor", "rated_power"): (10.0, 2.0e7, "W"),
    ("motor", "dc_link_voltage"): (12.0, 5.0e4, "V"),
    ("sampling", "rate"): (100.0, 1.0e6, "Hz"),
}


def _check_units(rig: Rig) -> None:
    """A value outside what any rig spans, with the likely unit slip (mm for m, mH for H ...)."""
    for (section, key), (low, high, unit) in _PLAUSIBLE.items():
        value = getattr(getattr(rig, section), key)
        if not math.isfinite(value):
            continue
        if low <= value <= high:
            continue
        hint = ""
        if value > high and low <= value / 1000.0 <= high:
            hint = f"; written in milli-{unit}?"
        elif value < low and low <= value * 1000.0 <= high:
            hint = f"; written in kilo-{unit}?"
        raise ParameterError(
            f"{rig.source}: [{section}] {key} = {value:g} {unit} is outside {low:g} .. {high:g} {unit}{hint}"
        )


def _check_physics(rig: Rig) -> None:
    _check_units(rig)
    s = rig.source
    mat = rig.material
    if not -1.0 < mat.poisson_ratio < 0.5:
        raise ParameterError(
            f"{_where(s, 'material', 'poisson_ratio')}: must lie in (-1, 0.5), got {mat.poisson_ratio}"
        )
    m = rig.motor
    # Ls = Lls + Lm: a non-positive leakage is the same as Lm >= Ls, which makes sigma <= 0
    if m.leakage_coefficient <= 0.0:
        raise ParameterError(
            f"{_where(s, 'motor', 'magnetizing_inductance')}: Lm = {m.magnetizing_inductance} H "
            f"must be smaller than Ls = {m.stator_inductance} H and Lr = {m.rotor_inductance} H"
        )
    if m.torque_limit > 10 * m.rated_torque:
        raise ParameterError(
            f"{_where(s, 'motor', 'torque_limit')}: {m.torque_limit} N m is over ten times the rated torque"
        )
    acc = rig.sensors.hall_clamp_accuracy
    if acc[0] < 0 or acc[1] < 0:
        raise ParameterError(f"{_where(s, 'sensors', 'hall_clamp_accuracy')}: must not be negative, got {acc}")
    if rig.geometry.contacts < 1:
        raise ParameterError(f"{_where(s, 'geometry', 'contacts')}: at least one contact, got {rig.geometry.contacts}")


# --- loading and overrides ------------------------------------------------------------------


def deep_merge(base: dict, override: Mapping) -> dict:
    """A copy of ``base`` with the tables of ``override`` merged in, key by key."""
    out = copy.deepcopy(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_assignment(text: str) -> tuple[list[str], Any]:
    """``'motor.rotor_resistance=9.24'`` -> (['motor', 'rotor_resistance'], 9.24); the value is read as TOML."""
    if "=" not in text:
        raise ParameterError(f"override {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    path = [p.strip() for p in key.strip().split(".") if p.strip()]
    if not path:
        raise ParameterError(f"override {text!r}: empty key")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # bare text, e.g. a condition name
    return path, value


def assignments_to_table(assignments: list[str]) -> dict:
    """Several ``a.b=value`` strings as one nested table."""
    table: dict = {}
    for text in assignments:
        path, value = parse_assignment(text)
        node = table
        for p in path[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ParameterError(f"override {text!r}: {p} is not a table")
        node[path[-1]] = value
    return table


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None


def default_rig_path() -> Path:
    return Path(str(resources.files("adhesion.data").joinpath(DEFAULT_RIG_NAME)))


def rig_from_dict(data: Mapping, source: str = "<memory>", motor: str | None = None) -> Rig:
    """Build and check a :class:`Rig` from the parsed TOML tables.

    motor : name of a motor variant section (e.g. ``"motor_b"``) whose keys replace those of
        ``[motor]``; the variant holds only the fields that differ.
    """
    data = dict(data)
    variants = {k: v for k, v in data.items() if k.startswith("motor_") and isinstance(v, dict)}
    for k in variants:
        data.pop(k)
    if motor and motor != "motor":
        if motor not in variants:
            raise ParameterError(
                f"{source}: no motor variant [{motor}] (the file has: {', '.join(variants) or 'none'})"
            )
        unknown = sorted(set(variants[motor]) - {f.name for f in dataclasses.fields(Motor)})
        if unknown:
            raise ParameterError(f"{_where(source, motor, unknown[0])}: unknown key")
        data["motor"] = {**data.get("motor", {}), **variants[motor]}
    name = data.pop("name", None)
    if name is None:
        raise ParameterError(f"{source}: name: missing value")
    if not isinstance(name, str):
        raise ParameterError(f"{source}: name: expected text, got {name!r}")
    extra = sorted(set(data) - set(_SECTIONS))
    if extra:
        raise ParameterError(f"{source}: [{extra[0]}]: unknown section (known: {', '.join(_SECTIONS)})")
    sections = {}
    for sec, cls in _SECTIONS.items():
        if sec not in data:
            raise ParameterError(f"{_where(source, sec)}: missing section")
        sections[sec] = _build_section(cls, data[sec], source, sec)
    for mv_name, mv in variants.items():
        unknown = sorted(set(mv) - {f.name for f in dataclasses.fields(Motor)})
        if unknown:
            raise ParameterError(f"{_where(source, mv_name, unknown[0])}: unknown key")
    rig = Rig(name=name, source=source, motor_variants=MappingProxyType(variants), **sections)
    _check_physics(rig)
    return rig


def load_rig(
    path: str | Path | None = None,
    overrides: Mapping | None = None,
    motor: str | None = None,
) -> Rig:
    """Load a rig file (default: the shipped Huddersfield rig), with optional overrides.

    overrides : nested tables in the rig file's layout, e.g. ``{"mass": {"normal_force": 300.0}}``.
    motor : a motor variant section, e.g. ``"motor_b"`` for thesis Table 3-4 "Motor B".
    """
    path = Path(path) if path is not None else default_rig_path()
    data = read_toml(path)
    if overrides:
        data = deep_merge(data, overrides)
    return rig_from_dict(data, source=str(path), motor=motor)
