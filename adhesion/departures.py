"""How a real rig departs from its rig file: the ``[plant]`` table of a scenario.

The estimators are given the rig file; a real plant never matches it. The rotor heats up, the
normal load is not what was set, the contaminant's creep curve has its own shape, the current
sensors have offsets, the inverter has dead time, the encoder loses pulses. A scenario's
``[plant]`` table makes the simulated plant depart in such ways while the recording and every
estimator keep the rig file, so that an estimate can be judged off its own model::

    [plant]
    rotor_resistance_factor = 1.25      # a hot motor
    normal_force_factor = 0.85          # F_N 15 % below the rig file's
    residual_ratio_factor = 0.5         # the contaminant's D, halved
    friction_decay = 0.8                # B [s/m] of the plant's curve
    current_offset = 0.05               # A, on the measured i_alpha

Factors multiply the rig file's value; None keeps it. The sensor errors act on what the
sensors report: the samples, and the drive, whose loops read the same sensors (and which knows
its motor by the rig file, so a hot rotor detunes it); never on the plant's physics.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from adhesion.params import Rig
from adhesion.tables import check_fields, from_table, spec


@dataclass(frozen=True)
class PlantDeparture:
    """The plant's departures from the rig file ([plant] of a scenario); all off by default."""

    stator_resistance_factor: float = spec(1.0, unit="-", ge=0.3, le=3.0)  # temperature
    rotor_resistance_factor: float = spec(1.0, unit="-", ge=0.3, le=3.0)  # temperature
    magnetizing_inductance_factor: float = spec(1.0, unit="-", ge=0.5, le=1.5)  # saturation
    normal_force_factor: float = spec(1.0, unit="-", ge=0.3, le=2.0)  # the load set is not the load
    bearing_drag: float = spec(0.0, unit="N m s/rad", ge=0.0, le=1.0)  # on the roller, unmeasured
    residual_ratio_factor: float = spec(1.0, unit="-", ge=0.0, le=5.0)  # D of every condition (held <= 1)
    friction_decay: float | None = spec(None, unit="s/m", ge=0.0, le=10.0)  # B of the plant's curve
    k_a: float | None = spec(None, unit="-", gt=0.0, le=1.0)  # Polach's reduction in adhesion
    k_s: float | None = spec(None, unit="-", gt=0.0, le=1.0)  # and in slip
    current_offset: float = spec(0.0, unit="A", ge=-5.0, le=5.0)  # on the measured i_alpha
    current_gain_error: float = spec(0.0, unit="-", ge=-0.5, le=0.5)  # of the measured i_alpha
    dead_time_voltage: float = spec(0.0, unit="V", ge=0.0, le=50.0)  # lost per phase against the current
    roller_pulse_loss: float = spec(0.0, unit="-", ge=0.0, le=0.2)  # share of the roller's pulses not counted
    # a torsionally compliant wheelset (0: rigid, as the estimators take it): the axle between the
    # motor's side and the wheels twists; the wheelset's inertia turns on the wheels' side
    wheelset_torsional_stiffness: float = spec(0.0, unit="N m/rad", ge=0.0, le=1.0e6)
    wheelset_torsional_damping: float = spec(0.0, unit="N m s/rad", ge=0.0, le=1.0e3)

    def __post_init__(self):
        check_fields(self, "plant")

    @property
    def any(self) -> bool:
        """True if the plant departs from the rig file at all."""
        return self != PlantDeparture()

    def describe(self) -> str:
        """The departures in one line (recording metadata), '' for none."""
        default = PlantDeparture()
        parts = [
            f"{f.name}={getattr(self, f.name):g}"
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(default, f.name)
        ]
        return ", ".join(parts)


def departure_from_table(table: dict, where: str = "[plant]") -> PlantDeparture:
    """PlantDeparture from a scenario's [plant] table, every key checked."""
    return from_table(PlantDeparture, table, where)


def plant_rig(rig: Rig, d: PlantDeparture) -> Rig:
    """The rig the simulated plant runs on: the rig file with the motor and curve departures."""
    m = rig.motor
    motor = dataclasses.replace(
        m,
        stator_resistance=m.stator_resistance * d.stator_resistance_factor,
        rotor_resistance=m.rotor_resistance * d.rotor_resistance_factor,
        magnetizing_inductance=m.magnetizing_inductance * d.magnetizing_inductance_factor,
    )
    creep = rig.creep
    creep = dataclasses.replace(
        creep,
        k_a=creep.k_a if d.k_a is None else d.k_a,
        k_s=creep.k_s if d.k_s is None else d.k_s,
        friction_decay=creep.friction_decay if d.friction_decay is None else d.friction_decay,
    )
    mass = dataclasses.replace(rig.mass, normal_force=rig.mass.normal_force * d.normal_force_factor)
    return dataclasses.replace(rig, motor=motor, creep=creep, mass=mass)
