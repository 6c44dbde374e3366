"""Units that are off: a recording in rpm, mA or ms, a rig file in mm or mH.

docs/recording.md and the rig file are in SI units. A value off by a common factor (1000, or
60/2 pi for rpm) is still a number, and a filter would run on it and publish nonsense. These
checks compare the data with what the rig can physically do and, where dividing by a common
factor would make it plausible, say so.
"""

from __future__ import annotations

import math

import numpy as np

from adhesion.params import Rig
from adhesion.recording import Recording, RecordingError

RPM = 60.0 / (2.0 * math.pi)  # rpm per rad/s
# (factor, what it suggests) tried on a value that is too large
_FACTORS = ((RPM, "rpm"), (1000.0, "a milli-unit"), (1e6, "a micro-unit"))


def _suggestion(value: float, high: float, unit: str) -> str:
    for factor, name in _FACTORS:
        if value / factor <= high:
            return f"; divided by {factor:.4g} it would fit: recorded in {name} rather than {unit}?"
    return ""


def signal_bounds(rig: Rig) -> dict[str, tuple[float, str]]:
    """Per column, a generous bound on |value| that the rig cannot exceed, and its unit."""
    m, g, mass = rig.motor, rig.geometry, rig.mass
    rated_speed = m.rated_power / m.rated_torque  # rad/s
    motor_speed = 3.0 * rated_speed
    wheel_speed = motor_speed / g.gear_ratio
    roller_speed = wheel_speed * g.wheel_radius / g.roller_radius * 2.0  # with creepage either way
    # current: magnetising plus torque-producing at the torque limit, then a wide margin
    i_d = m.rated_rotor_flux / m.magnetizing_inductance
    i_q = m.torque_limit / (1.5 * m.pole_pairs * m.magnetizing_inductance / m.rotor_inductance * m.rated_rotor_flux)
    current = 10.0 * math.hypot(i_d, i_q)
    voltage = 2.0 * m.max_phase_voltage
    load = 5.0 * 1.2 * mass.normal_force * g.contacts * g.roller_radius  # mu < 1.2 at every contact
    return {
        "omega_motor": (motor_speed, "rad/s"),
        "omega_wheel": (wheel_speed, "rad/s"),
        "omega_roller": (roller_speed, "rad/s"),
        "i_alpha": (current, "A"),
        "i_beta": (current, "A"),
        "u_alpha": (voltage, "V"),
        "u_beta": (voltage, "V"),
        "t_load": (load, "N m"),
        "t_e_command": (10.0 * m.torque_limit, "N m"),
    }


def _speed_ratio_problems(rec: Recording, rig: Rig) -> list[str]:
    """Motor and roller speeds must agree through the gear and the radii (creepage is small
    beside a factor of 9.5 or 1000); a disagreement by such a factor is a unit slip. A wheel in
    sustained gross slip can run at any ratio to the roller, so a recording where they roll
    together (within 3 %) for a twentieth of the time or more agrees in its units."""
    if "omega_motor" not in rec or "omega_roller" not in rec:
        return []
    g = rig.geometry
    wm = np.asarray(rec["omega_motor"], float)
    wr = np.asarray(rec["omega_roller"], float)
    ok = np.isfinite(wm) & np.isfinite(wr) & (np.abs(wm) > 1e-3) & (np.abs(wr) > 1e-3)
    if ok.sum() < 10:
        return []
    ratios = wr[ok] * g.roller_radius * g.gear_ratio / (wm[ok] * g.wheel_radius)
    if np.mean(np.abs(ratios - 1.0) < 0.03) >= 0.05:
        return []
    ratio = float(np.median(ratios))
    for factor, name in _FACTORS:
        for r, big, small in ((1.0 / factor, "omega_motor", "omega_roller"), (factor, "omega_roller", "omega_motor")):
            if abs(ratio / r - 1.0) < 0.15:
                return [
                    f"column {big!r} is {factor:.4g} times what {small!r} implies through the gear "
                    f"(ratio {g.gear_ratio:g}) and the radii: {big} recorded in {name} rather than rad/s?"
                ]
    return []


def _count_problems(rec: Recording, rig: Rig) -> list[str] | None:
    """Each shaft's speed against its own encoder's counts (no slip between them): the speed
    of omega_roller against roller_count, omega_motor / i against wheel_count. None when the
    counts are not there to tell."""
    if not {"t", "roller_count", "wheel_count", "omega_roller", "omega_motor"} <= set(rec.columns):
        return None
    t = np.asarray(rec["t"], float)
    if len(t) < 10 or not t[-1] > t[0]:
        return None
    ppr = rig.sensors.encoder_pulses_per_rev
    problems = []
    for col, count, scale in (
        ("omega_roller", "roller_count", 1.0),
        ("omega_motor", "wheel_count", 1.0 / rig.geometry.gear_ratio),
    ):
        c = np.asarray(rec[count], float)
        w = np.asarray(rec[col], float) * scale
        if not (np.isfinite(c[[0, -1]]).all() and np.isfinite(w).mean() > 0.9):
            return None
        from_counts = (c[-1] - c[0]) * 2 * np.pi / (ppr * (t[-1] - t[0]))
        mean = float(np.nanmean(w))
        if abs(from_counts) < 0.5 or abs(mean) < 1e-3:
            return None  # standing still: the counts cannot tell
        ratio = mean / from_counts
        for factor, name in _FACTORS:
            if abs(ratio / factor - 1.0) < 0.15:
                problems.append(
                    f"column {col!r} is {factor:.4g} times the speed of its encoder's counts "
                    f"({count!r}): recorded in {name} rather than rad/s?"
                )
    return problems


def check_recording_units(rec: Recording, rig: Rig, min_rate: float = 100.0) -> None:
    """Raise RecordingError naming every column whose values the rig cannot produce in SI units."""
    problems = []
    for col, (high, unit) in signal_bounds(rig).items():
        if col not in rec:
            continue
        x = np.abs(np.asarray(rec[col], float))
        x = x[np.isfinite(x)]
        if len(x) == 0:
            continue
        typical = float(np.percentile(x, 99))
        if typical > high:
            problems.append(
                f"column {col!r}: values up to {typical:.4g} (99th percentile) but this rig cannot exceed "
                f"{high:.4g} {unit}" + _suggestion(typical, high, unit)
            )
    # each speed against its own encoder where the counts are recorded (a slipping wheel runs
    # at any ratio to the roller), else motor against roller
    by_counts = _count_problems(rec, rig)
    problems += _speed_ratio_problems(rec, rig) if by_counts is None else by_counts
    t = np.asarray(rec["t"], float) if "t" in rec else np.empty(0)
    if len(t) > 2:
        dt = float(np.median(np.diff(t)))
        if dt > 0 and 1.0 / dt < min_rate:
            hint = "; recorded in ms rather than s?" if 1000.0 / dt >= min_rate else ""
            problems.append(f"column 't': samples {dt:.4g} s apart ({1.0 / dt:.3g} Hz), too slow to estimate{hint}")
    if problems:
        raise RecordingError("units: " + "; ".join(problems) + " (docs/recording.md: SI units)")
