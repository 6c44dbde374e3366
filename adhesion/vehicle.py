"""A railway vehicle from the rig's parts: a car of mass M on a line, two bogies of two driven
axles, each axle with the rig's induction motor (scaled) under field-oriented control and a
Polach contact on the rail, the contact's condition set by the position along the line.

The vehicle file (``adhesion/data/vehicles/*.toml``) holds the car; the line and the
programme are the vehicle scenario's (:mod:`adhesion.vehicle_sim`). The physics here are pure
functions with units:

- :func:`running_resistance`: Davis A + B v + C v^2;
- :func:`axle_loads`: the axle loads under traction and braking (the body pitching on its
  bogies, each bogie on its axles), which sum to the weight;
- :func:`contamination`: what is left of a stretch's contaminant for each axle, the axles
  ahead having cleaned part of it;
- :meth:`Vehicle.axle_rig`: one axle as a :class:`~adhesion.params.Rig`, its "roller" the
  vehicle (radius 1 m, so its speed in rad/s is the vehicle's in m/s, and inertia the car's
  mass per axle), so that the rig's plant functions and estimators serve an axle.

Axles are numbered 1..4 from the leading end; the vehicle runs forward (v >= 0).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from adhesion.detect import ConditionSettings
from adhesion.params import (
    Condition,
    Creep,
    Geometry,
    Mass,
    Material,
    Motor,
    ParameterError,
    Rig,
    Sampling,
    deep_merge,
    load_rig,
    read_toml,
)
from adhesion.tables import check_fields, from_table, spec

G = 9.80665  # m/s^2
N_AXLES = 4  # two bogies of two axles
# mu0 bands of rail under a train: dry above 0.25 (between damp 0.18 and dry 0.30-0.40), wet
# (damp or wet) above 0.08, low (a leaf film, 0.04-0.06) above 0.03, very low (oil, grease) below
RAIL_CONDITION_BANDS = ConditionSettings(dry_above=0.25, wet_above=0.08, low_above=0.03)


class _Checked:
    def __post_init__(self):
        check_fields(self, type(self).__name__.lower())


@dataclass(frozen=True)
class Body(_Checked):
    mass: float = spec(unit="kg", gt=0.0)  # translating mass of the car
    cg_height: float = spec(unit="m", gt=0.0)  # centre of mass of the body above the rail
    pivot_height: float = spec(unit="m", ge=0.0)  # bogie pivots above the rail
    bogie_spacing: float = spec(unit="m", gt=0.0)  # between the bogie pivots
    bogie_wheelbase: float = spec(unit="m", gt=0.0)  # between the axles of a bogie
    suspension_time_constant: float = spec(0.25, unit="s", gt=0.0)  # lag of the axle loads behind traction

    def __post_init__(self):
        super().__post_init__()
        if self.pivot_height >= self.cg_height:
            raise ParameterError(
                f"body.pivot_height: {self.pivot_height} m must lie below cg_height {self.cg_height} m"
            )
        if self.bogie_wheelbase >= self.bogie_spacing:
            raise ParameterError(
                f"body.bogie_wheelbase: {self.bogie_wheelbase} m must be shorter than "
                f"bogie_spacing {self.bogie_spacing} m"
            )


@dataclass(frozen=True)
class Resistance(_Checked):
    a: float = spec(unit="N", ge=0.0)
    b: float = spec(unit="N s/m", ge=0.0)
    c: float = spec(unit="N s^2/m^2", ge=0.0)


@dataclass(frozen=True)
class Axle(_Checked):
    wheel_radius: float = spec(unit="m", gt=0.0)
    wheel_profile_radius: float = spec(unit="m", gt=0.0, finite=False)
    rail_profile_radius: float = spec(unit="m", gt=0.0, finite=False)
    gear_ratio: float = spec(unit="-", gt=0.0)
    contacts: int = spec(unit="-", gt=0)
    wheelset_inertia: float = spec(unit="kg m^2", gt=0.0)
    # how well the rolling radius is known (wear between calibrations): the wheels' speeds read off by as much
    wheel_radius_tolerance: float = spec(0.01, unit="-", ge=0.0, lt=0.2)


@dataclass(frozen=True)
class Drive(_Checked):
    """An axle's drive and brake as a train has them: what the torque command meets before the
    motor (a lag, a power limit, an overspeed taper, the brake's fade at standstill, wheel-slide
    protection), the losses between motor and rail, and the speed sensor's pulses. The defaults
    are an ideal drive; the shipped car's file sets a real one's."""

    motor_scale: float = spec(unit="-", gt=0.0)  # power of the rig file's motor times this
    dc_link_voltage: float = spec(unit="V", gt=0.0)
    torque_lag: float = spec(0.0, unit="s", ge=0.0, lt=1.0)  # first-order lag of the torque reference
    power_limit: float = spec(math.inf, unit="W", gt=0.0, finite=False)  # |T| w_m at most, per axle
    overspeed: float = spec(math.inf, unit="m/s", gt=0.0, finite=False)  # rim speed where traction ends ...
    overspeed_band: float = spec(1.0, unit="m/s", gt=0.0)  # ... tapering to zero over this band below it
    # the brake (electric and friction, blended) holds a locked wheel: below this rim speed it
    # fades to zero at standstill, so that it never turns a wheel backwards
    brake_fade_speed: float = spec(2.0, unit="m/s", gt=0.0)
    wsp: bool = False  # wheel-slide protection: releases an axle's brake while its wheel slides
    wsp_slip: float = spec(0.15, unit="-", gt=0.0, lt=1.0)  # release below (1 - this) of the reference ...
    wsp_reference_deceleration: float = spec(1.5, unit="m/s^2", gt=0.0)  # ... the fastest wheel, falling at most so
    loss_torque: float = spec(0.0, unit="N m", ge=0.0)  # bearings' drag at the motor shaft
    gear_efficiency: float = spec(1.0, unit="-", gt=0.5, le=1.0)  # share of the motor's torque the gear passes
    tacho_pulses: int = spec(0, unit="-", ge=0)  # speed sensor pulses per motor revolution (0: continuous)
    tacho_timeout: float = spec(0.5, unit="s", gt=0.0)  # no pulse for this long: the sensor reads 0

    @property
    def tacho_resolution(self) -> float:
        """The slowest motor speed the sensor tells from standstill [rad/s] (0: continuous)."""
        return 2.0 * math.pi / (self.tacho_pulses * self.tacho_timeout) if self.tacho_pulses else 0.0


@dataclass(frozen=True)
class OnboardSensors(_Checked):
    gps_rate: float = spec(1.0, unit="Hz", gt=0.0)
    gps_speed_std: float = spec(0.05, unit="m/s", ge=0.0)
    gps_position_std: float = spec(3.0, unit="m", ge=0.0)
    radar_speed_std: float = spec(0.02, unit="m/s", ge=0.0)
    radar_speed_relative_std: float = spec(0.005, unit="-", ge=0.0)
    accelerometer_std: float = spec(0.03, unit="m/s^2", ge=0.0)
    accelerometer_bias: float = spec(0.02, unit="m/s^2", ge=0.0)  # largest |bias|


@dataclass(frozen=True)
class Vehicle:
    name: str
    body: Body
    resistance: Resistance
    axle: Axle
    drive: Drive
    material: Material
    creep: Creep
    sensors: OnboardSensors
    sampling: Sampling
    base_rig: Rig  # whose motor (scaled) and drive sensors the axles carry
    source: str = "<memory>"
    # the words for rail under a train, not the rig's roller: the file's [condition]
    condition_bands: ConditionSettings = field(default_factory=lambda: RAIL_CONDITION_BANDS)

    @cached_property
    def motor(self) -> Motor:
        """The rig's motor scaled in power by drive.motor_scale at the same speed and flux:
        impedances / k, torque (and current) x k, the drive's own DC link."""
        m, k = self.base_rig.motor, self.drive.motor_scale
        return dataclasses.replace(
            m,
            stator_resistance=m.stator_resistance / k,
            rotor_resistance=m.rotor_resistance / k,
            stator_leakage_inductance=m.stator_leakage_inductance / k,
            rotor_leakage_inductance=m.rotor_leakage_inductance / k,
            magnetizing_inductance=m.magnetizing_inductance / k,
            rated_power=m.rated_power * k,
            rated_torque=m.rated_torque * k,
            torque_limit=m.torque_limit * k,
            dc_link_voltage=self.drive.dc_link_voltage,
        )

    @property
    def n_axles(self) -> int:
        return N_AXLES

    @property
    def axle_offsets(self) -> np.ndarray:
        """Distance of each axle behind the leading one [m] (axles 1..4)."""
        b = self.body
        return np.array([0.0, b.bogie_wheelbase, b.bogie_spacing, b.bogie_spacing + b.bogie_wheelbase])

    @property
    def static_axle_load(self) -> float:
        """Weight on each axle on level track [N]."""
        return self.body.mass * G / N_AXLES

    @property
    def motor_inertia(self) -> float:
        """The scaled motor's rotor [kg m^2]: inertia scales with the power at the same speed."""
        return self.base_rig.mass.motor_inertia * self.drive.motor_scale

    @property
    def tractive_effort_limit(self) -> float:
        """Largest force at the rail of one axle from its drive's torque limit [N]."""
        return self.motor.torque_limit * self.axle.gear_ratio / self.axle.wheel_radius

    @cached_property
    def axle_rig(self) -> Rig:
        """One axle as a rig: the wheel on a straight rail, its "roller" the vehicle (radius 1 m,
        so omega_roller [rad/s] is the vehicle speed [m/s]; inertia M / 4 [kg m^2 = kg at 1 m])
        carrying the running resistance as its load. The rig's plant and estimators serve it."""
        base = self.base_rig
        a = self.axle
        scale = self.drive.motor_scale
        # the drive's sensors as the rig's, scaled with the currents (same relative noise)
        sensors = dataclasses.replace(base.sensors, current_noise_std=base.sensors.current_noise_std * scale)
        return Rig(
            name=f"{self.name} axle",
            geometry=Geometry(
                wheel_radius=a.wheel_radius,
                roller_radius=1.0,
                wheel_profile_radius=a.wheel_profile_radius,
                roller_profile_radius=a.rail_profile_radius,
                gear_ratio=a.gear_ratio,
                contacts=a.contacts,
                rail=True,
            ),
            mass=Mass(
                normal_force=self.static_axle_load / a.contacts,
                motor_inertia=self.motor_inertia,
                wheelset_inertia=a.wheelset_inertia,
                roller_inertia=self.body.mass / N_AXLES,
            ),
            material=self.material,
            motor=self.motor,
            load=base.load,
            creep=self.creep,
            sensors=sensors,
            sampling=self.sampling,
            source=f"{self.source} (one axle)",
        )

    def condition(self, name: str) -> Condition:
        try:
            return self.creep.conditions[name]
        except KeyError:
            known = ", ".join(sorted(self.creep.conditions))
            raise ParameterError(f"unknown contact condition {name!r}; the vehicle defines: {known}") from None


# --- the physics ---------------------------------------------------------------------------------


def running_resistance(speed, resistance: Resistance):
    """Davis running resistance [N] against the motion at speed [m/s]: A + B v + C v^2, its
    constant part faded in over the first 5 cm/s so that it stays continuous at standstill."""
    v = np.asarray(speed, float)
    return resistance.a * np.tanh(v / 0.05) + resistance.b * v + resistance.c * v * np.abs(v)


def axle_loads(rail_forces, body: Body, gradient: float = 0.0) -> np.ndarray:
    """Quasi-static axle loads [N] (axles 1..4 from the leading end) under the forces at the
    rail [N] of each axle (positive in traction, forward): the body pitches on its bogies by
    the whole force times (cg_height - pivot_height) over bogie_spacing, each bogie on its
    axles by its own force times pivot_height over its wheelbase; the leading ends unload in
    traction and load in braking. The loads sum to the weight M g cos(gradient).

    gradient : rise over run [-] (positive uphill)."""
    f = np.asarray(rail_forces, float)
    weight = body.mass * G * math.cos(math.atan(gradient))
    static = np.full(N_AXLES, weight / N_AXLES)
    pivot_shift = f.sum() * (body.cg_height - body.pivot_height) / body.bogie_spacing  # per bogie pivot
    front = f[0] + f[1]
    rear = f[2] + f[3]
    in_front = front * body.pivot_height / body.bogie_wheelbase
    in_rear = rear * body.pivot_height / body.bogie_wheelbase
    return static + np.array(
        [
            -0.5 * pivot_shift - in_front,
            -0.5 * pivot_shift + in_front,
            0.5 * pivot_shift - in_rear,
            0.5 * pivot_shift + in_rear,
        ]
    )


def contamination(axle_index, cleaning: float):
    """Fraction of a stretch's contaminant left for the axle of index k (0 = leading) of a
    train whose every axle removes ``cleaning`` of what it meets: (1 - cleaning)^k."""
    return (1.0 - cleaning) ** np.asarray(axle_index, float)


# --- files ---------------------------------------------------------------------------------------

_SECTIONS = {
    "body": Body,
    "resistance": Resistance,
    "axle": Axle,
    "drive": Drive,
    "material": Material,
    "sensors": OnboardSensors,
    "sampling": Sampling,
}


def vehicle_dir() -> Path:
    return Path(str(resources.files("adhesion.data").joinpath("vehicles")))


def default_vehicle_path() -> Path:
    return vehicle_dir() / "four-axle-emu.toml"


def resolve_vehicle_path(name_or_path: str | Path | None) -> Path:
    if name_or_path is None:
        return default_vehicle_path()
    p = Path(name_or_path)
    if p.exists():
        return p
    shipped = vehicle_dir() / f"{p.stem}.toml"
    if shipped.exists():
        return shipped
    names = ", ".join(sorted(q.stem for q in vehicle_dir().glob("*.toml")))
    raise ParameterError(
        f"vehicle {str(name_or_path)!r}: no such file, and no shipped vehicle of that name (shipped: {names})"
    )


def vehicle_from_dict(data: Mapping, source: str = "<memory>", base_rig: Rig | None = None) -> Vehicle:
    """Build and check a :class:`Vehicle` from the parsed tables; every key named on error."""
    data = dict(data)
    name = data.pop("name", None)
    if not isinstance(name, str):
        raise ParameterError(f"{source}: name: expected text, got {name!r}")
    known = set(_SECTIONS) | {"creep", "condition"}
    extra = sorted(set(data) - known)
    if extra:
        raise ParameterError(f"{source}: [{extra[0]}]: unknown section (known: {', '.join(sorted(known))})")
    sections = {}
    for sec, cls in _SECTIONS.items():
        if sec not in data and sec not in ("sensors",):
            raise ParameterError(f"{source}: [{sec}]: missing section")
        sections[sec] = from_table(cls, data.get(sec, {}), f"{source}: [{sec}]")
    if "creep" not in data:
        raise ParameterError(f"{source}: [creep]: missing section")
    sections["creep"] = from_table(Creep, data["creep"], f"{source}: [creep]")
    if "condition" in data:
        # what the file leaves out is the rail's, not the rig's
        rail = {k: v for k, v in dataclasses.asdict(RAIL_CONDITION_BANDS).items() if k != "low_adhesion"}
        sections["condition_bands"] = from_table(
            ConditionSettings, {**rail, **dict(data["condition"])}, f"{source}: [condition]"
        )
    vehicle = Vehicle(name=name, base_rig=base_rig or load_rig(), source=source, **sections)
    vehicle.axle_rig.contact  # noqa: B018 - the contact's geometry is checked now, not at the first step
    return vehicle


def load_vehicle(path: str | Path | None = None, overrides: Mapping | None = None) -> Vehicle:
    """Load a vehicle file (default: the shipped four-axle car), with optional nested overrides."""
    p = resolve_vehicle_path(path)
    data = read_toml(p)
    if overrides:
        data = deep_merge(data, overrides)
    return vehicle_from_dict(data, source=str(p))


__all__ = ["Axle", "Body", "Drive", "G", "N_AXLES", "OnboardSensors", "Resistance", "Vehicle", "axle_loads",
           "contamination", "load_vehicle", "running_resistance", "vehicle_from_dict"]  # fmt: skip
