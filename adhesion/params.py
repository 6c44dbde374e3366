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
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

from adhesion.tables import ParameterError, check_fields, from_table, spec

DEFAULT_RIG_NAME = "huddersfield-rig.toml"


# --- the dataclasses -------------------------------------------------------------------------
# every field: its unit, and the range a rig may take (checked on loading and on construction)

_LEAKAGE_HINT = "Ls = Lls + Lm: a leakage of zero or less means Lm >= Ls"


class _Checked:
    def __post_init__(self):
        check_fields(self, type(self).__name__.lower())


@dataclass(frozen=True)
class Geometry(_Checked):
    wheel_radius: float = spec(unit="m", gt=0.0)  # rolling radius of the wheel at the contact
    roller_radius: float = spec(unit="m", gt=0.0)  # rolling radius of the roller
    wheel_profile_radius: float = spec(unit="m", gt=0.0, finite=False)  # lateral radius of the tread (inf: conical)
    roller_profile_radius: float = spec(unit="m", gt=0.0, finite=False)  # lateral crown radius of the roller
    gear_ratio: float = spec(unit="-", gt=0.0)  # motor speed / wheelset speed
    contacts: int = spec(unit="-", gt=0)  # wheel-roller contacts per wheelset
    # the wheel runs on a straight rail, not a roller: the contact's rolling curvature is the
    # wheel's alone (a vehicle's axle, adhesion.vehicle: its "roller" stands for the vehicle)
    rail: bool = False


@dataclass(frozen=True)
class Mass(_Checked):
    normal_force: float = spec(unit="N", gt=0.0)  # per contact
    motor_inertia: float = spec(unit="kg m^2", gt=0.0)  # rotor + pinion
    wheelset_inertia: float = spec(unit="kg m^2", gt=0.0)  # axle + wheels + gear wheel
    roller_inertia: float = spec(unit="kg m^2", gt=0.0)  # roller axle with rollers and pulley


@dataclass(frozen=True)
class Material(_Checked):
    youngs_modulus: float = spec(unit="Pa", gt=0.0)
    poisson_ratio: float = spec(unit="-", gt=-1.0, lt=0.5)

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))


@dataclass(frozen=True)
class Motor(_Checked):
    stator_resistance: float = spec(unit="ohm", gt=0.0)  # Rs
    rotor_resistance: float = spec(unit="ohm", gt=0.0)  # Rr (referred to the stator)
    stator_leakage_inductance: float = spec(unit="H", gt=0.0, hint=_LEAKAGE_HINT)  # Lls
    rotor_leakage_inductance: float = spec(unit="H", gt=0.0, hint=_LEAKAGE_HINT)  # Llr
    magnetizing_inductance: float = spec(unit="H", gt=0.0)  # Lm
    pole_pairs: int = spec(unit="-", gt=0)  # n_p
    rated_power: float = spec(unit="W", gt=0.0)
    rated_torque: float = spec(unit="N m", gt=0.0)
    torque_limit: float = spec(unit="N m", gt=0.0)  # limit of the speed controller's torque command
    rated_rotor_flux: float = spec(unit="Wb", gt=0.0)  # rotor flux command of the field-oriented control
    dc_link_voltage: float = spec(unit="V", gt=0.0)  # stator voltage magnitude limited to dc_link_voltage / sqrt(3)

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
class Load(_Checked):
    flux_constant: float = spec(unit="V s/rad", gt=0.0)  # k_phi of the permanent-magnet DC generator
    armature_resistance: float = spec(unit="ohm", ge=0.0)  # R_a
    belt_ratio: float = spec(unit="-", gt=0.0)  # generator speed / roller speed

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
class Condition(_Checked):
    mu0: float = spec(unit="-", gt=0.0, le=2.0)  # friction coefficient of the condition
    residual_ratio: float = spec(unit="-", ge=0.0, le=1.0)  # D: friction at infinite slip velocity / mu0


@dataclass(frozen=True)
class Creep(_Checked):
    k_a: float = spec(unit="-", ge=0.0)  # Polach reduction factor in the adhesion area
    k_s: float = spec(unit="-", ge=0.0)  # Polach reduction factor in the slip area
    friction_decay: float = spec(unit="s/m", ge=0.0)  # B: exponential decrease of friction with slip velocity
    conditions: Mapping[str, Condition] = field(default_factory=dict)  # named contact conditions


@dataclass(frozen=True)
class Sensors(_Checked):
    encoder_pulses_per_rev: int = spec(unit="-", gt=0)  # per revolution of each axle encoder
    hall_clamp_sensitivity: float = spec(unit="V/A", gt=0.0)
    hall_clamp_accuracy: tuple[float, float] = spec(unit="-, A")  # fraction of reading, absolute
    current_noise_std: float = spec(unit="A", ge=0.0)  # inverter stator current noise
    voltage_noise_std: float = spec(unit="V", ge=0.0)  # inverter stator voltage noise
    motor_speed_noise_std: float = spec(unit="rad/s", ge=0.0)  # inverter speed feedback noise


@dataclass(frozen=True)
class Sampling(_Checked):
    rate: float = spec(unit="Hz", gt=0.0)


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
            curvature_rolling=0.5 * (1.0 / g.wheel_radius + (0.0 if g.rail else 1.0 / g.roller_radius)),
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


def _where(source: str, section: str, key: str | None = None) -> str:
    return f"{source}: [{section}]" + (f" {key}" if key else "")


def condition_from_table(entry: Any, where: str) -> Condition:
    """A condition given inline, ``{ mu0 = 0.4, residual_ratio = 0.6 }``, checked like the rig's."""
    return from_table(Condition, entry, where)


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
        sections[sec] = from_table(cls, data[sec], _where(source, sec))
    for mv_name, mv in variants.items():
        unknown = sorted(set(mv) - {f.name for f in dataclasses.fields(Motor)})
        if unknown:
            raise ParameterError(f"{_where(source, mv_name, unknown[0])}: unknown key")
    rig = Rig(name=name, source=source, motor_variants=MappingProxyType(variants), **sections)
    _check_physics(rig)
    return rig


def load_rig(path: str | Path | None = None, overrides: Mapping | None = None, motor: str | None = None) -> Rig:
    """Load a rig file (default: the shipped Huddersfield rig), with optional overrides.

    overrides : nested tables in the rig file's layout, e.g. ``{"mass": {"normal_force": 300.0}}``.
    motor : a motor variant section, e.g. ``"motor_b"`` for thesis Table 3-4 "Motor B".
    """
    path = Path(path) if path is not None else default_rig_path()
    data = read_toml(path)
    if overrides:
        data = deep_merge(data, overrides)
    return rig_from_dict(data, source=str(path), motor=motor)
