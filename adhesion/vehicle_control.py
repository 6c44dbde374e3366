"""Per-axle re-adhesion on the vehicle, in closed loop, and what it gains against none.

The structure of the rig's (adhesion.readhesion): the estimate arrives in batches and late, so
the work that must be fast sits with each axle's drive, and the estimate above it only sets
what that loop may do. Per batch (10 ms):

- the car's speed filter (:class:`OnlineVehicleSpeed`, the compiled filter of
  adhesion.estimators.vehicle_speed stepped batch by batch) gives the car's speed and sigma;
- each axle's creepage against it; while it stays within the set point the axle's torque
  limit recovers toward its drive's own at ``recovery``; once it passes, the limit is cut to
  the torque the contact carries (the drive's torque less what spins the wheelset up: the
  slip stops growing at once) and lowered further the further the slip is past the set point;
- **fail safe, never open**: while the car's speed is not known well enough to tell a slip
  (sigma beyond ``speed_std_max``, or every axle slipping together) every axle is held to the
  torque of ``safe_mu`` adhesion, the conservative limit, until the speed is known again.

:func:`compare_vehicle_control` runs a programme without the limiter and with it (commands a
batch late) and tabulates the traction effort gained, the time in slip and the braking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adhesion.estimators.vehicle_speed import (
    N_OUT,
    OUT_NAMES,
    VehicleSpeedSettings,
    filter_constants,
    initial_state,
    new_memory,
    run_vehicle_speed,
)
from adhesion.recording import Recording
from adhesion.tables import check_fields, spec
from adhesion.vehicle import N_AXLES, G, Vehicle
from adhesion.vehicle_sim import VEHICLE_SIGNALS, VehicleScenario, VehicleSimulator, axle_column

MODES = ("without", "with")


@dataclass(frozen=True)
class AxleLimiterSettings:
    setpoint: float = spec(0.01, unit="-", gt=0.0, le=0.2)  # |creepage| the loop holds an axle within
    min_slip_velocity: float = spec(0.15, unit="m/s", gt=0.0)  # ... or this slip velocity, at low speed
    gain: float = spec(0.5, unit="-", ge=0.0)  # share of the limit cut per unit of relative excess slip
    recovery: float = spec(0.3, unit="1/s", gt=0.0)  # of the drive's limit per second, back up
    safe_mu: float = spec(0.05, unit="-", gt=0.0, le=1.0)  # adhesion of the safe limit (speed unknown)
    speed_std_max: float = spec(0.5, unit="m/s", gt=0.0)  # a speed less certain than this cannot tell a slip
    batch: float = spec(0.01, unit="s", gt=0.0)  # s of samples per step of the loop

    def __post_init__(self):
        check_fields(self, "axle_limiter")


def safe_torque_limit(vehicle: Vehicle, settings: AxleLimiterSettings | None = None) -> float:
    """The torque of ``safe_mu`` adhesion on an axle's static load [N m]: what an axle may apply
    while the car's speed cannot tell a slip, or no fresh limit has come."""
    settings = settings or AxleLimiterSettings()
    return settings.safe_mu * vehicle.static_axle_load * vehicle.axle.wheel_radius / vehicle.axle.gear_ratio


class OnlineVehicleSpeed:
    """The car's speed filter stepped batch by batch (the same compiled filter as a replay)."""

    def __init__(
        self,
        vehicle: Vehicle,
        settings: VehicleSpeedSettings | None = None,
        gradient_positions=None,
        gradients=None,
        initial_position: float | None = None,
    ):
        self.vehicle = vehicle
        self.settings = settings or VehicleSpeedSettings()
        self.k = filter_constants(vehicle, self.settings)
        self.g_pos = np.asarray([0.0] if gradient_positions is None else gradient_positions, float)
        self.g_val = np.asarray([0.0] if gradients is None else gradients, float)
        self.initial_position = initial_position
        self.x = self.P = None
        self.memory = new_memory()
        self.last = dict.fromkeys(OUT_NAMES, math.nan)
        self.columns: dict[str, np.ndarray] = {}  # the last batch's outputs, one row a sample

    def process(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        n = len(batch["t"])
        nan = np.full(n, np.nan)
        s = self.settings

        def column(name, use=True):
            return np.asarray(batch[name], float) if use and name in batch else nan

        w_m = np.column_stack([column(axle_column(a + 1, "omega_motor"), s.use_axles) for a in range(N_AXLES)])
        torque = np.column_stack([column(axle_column(a + 1, "t_e_drive")) for a in range(N_AXLES)])
        gps_v, gps_s = column("gps_speed", s.use_gps), column("gps_position", s.use_gps)
        radar, acc = column("radar_speed", s.use_radar), column("acceleration", s.use_accelerometer)
        if self.x is None:
            self.x, self.P = initial_state(w_m, gps_v, gps_s, radar, self.vehicle, s, self.initial_position)
        out = np.empty((n, N_OUT))
        run_vehicle_speed(np.asarray(batch["t"], float), w_m, torque, gps_v, gps_s, radar, acc, self.g_pos,
                          self.g_val, self.x, self.P, self.memory, self.k, out)  # fmt: skip
        self.columns = {name: out[:, i] for i, name in enumerate(OUT_NAMES)}
        self.last = dict(zip(OUT_NAMES, map(float, out[-1]), strict=True))
        self.last["all_axles_slip"] = float(out[:, OUT_NAMES.index("all_axles_slip")].max())
        return self.last


class AxleLimiter:
    """The torque limits of the four axles from the car's speed estimate (module docstring)."""

    def __init__(self, vehicle: Vehicle, settings: AxleLimiterSettings | None = None):
        self.vehicle = vehicle
        self.settings = settings or AxleLimiterSettings()
        self.drive_limit = vehicle.motor.torque_limit
        self.limits = np.full(N_AXLES, self.drive_limit)
        self.r_gear = vehicle.axle.wheel_radius / vehicle.axle.gear_ratio
        self.j_eq = vehicle.axle_rig.equivalent_inertia
        self.safe = safe_torque_limit(vehicle, self.settings)
        self.held_safe = 0  # steps at the safe limit (the speed unknown)
        # per axle: its limit is below the drive's because the wheel slipped (not because the
        # speed was unknown and the limit fell back to the safe one), until it recovers
        self.slip_cut = np.zeros(N_AXLES, bool)

    def step(self, batch: dict[str, np.ndarray], speed: dict[str, float], dt: float) -> np.ndarray:
        s = self.settings
        v, v_std = speed["speed"], speed["speed_std"]
        if not (math.isfinite(v) and math.isfinite(v_std)) or v_std > s.speed_std_max or speed["all_axles_slip"] > 0:
            self.limits = np.minimum(self.limits, self.safe)  # fail safe: the conservative limit
            self.held_safe += 1
            return self.limits.copy()  # (slip_cut kept: a fallback is no evidence either way)
        for k in range(N_AXLES):
            w = np.asarray(batch[axle_column(k + 1, "omega_motor")], float)
            wheel = float(w[-1]) * self.r_gear
            slip = wheel - v
            allowed = max(s.setpoint * abs(v), s.min_slip_velocity, 3.0 * v_std)
            excess = (abs(slip) - allowed) / allowed
            if not math.isfinite(wheel):
                self.limits[k] = min(self.limits[k], self.safe)
            elif excess > 0.0:
                # cut to what the contact carries (torque less what spins the wheel up), then more
                tq = float(np.asarray(batch[axle_column(k + 1, "t_e_drive")], float)[-1])
                wdot = (float(w[-1]) - float(w[0])) / max(dt * (len(w) - 1) / len(w), 1e-6)
                carried = abs(tq - self.j_eq * wdot)
                self.limits[k] = min(self.limits[k], carried) * max(0.0, 1.0 - s.gain * min(excess, 1.0))
                self.slip_cut[k] = True
            else:
                self.limits[k] = min(self.drive_limit, self.limits[k] + s.recovery * self.drive_limit * dt)
                if self.limits[k] >= self.drive_limit:
                    self.slip_cut[k] = False
        return self.limits.copy()


def run_vehicle_closed_loop(
    scenario: VehicleScenario,
    mode: str = "with",
    settings: AxleLimiterSettings | None = None,
    speed_settings: VehicleSpeedSettings | None = None,
) -> Recording:
    """The programme with the per-axle limiter (mode "with", each batch's limits acting from
    the next batch: a batch late) or without it ("without")."""
    if mode not in MODES:
        raise ValueError(f"mode: one of {', '.join(MODES)}, got {mode!r}")
    settings = settings or AxleLimiterSettings()
    sim = VehicleSimulator(scenario)
    n = max(1, int(round(settings.batch * scenario.sample_rate)))
    speed = OnlineVehicleSpeed(
        scenario.vehicle, speed_settings, scenario.gradient_positions, scenario.gradients, scenario.start_position
    )
    limiter = AxleLimiter(scenario.vehicle, settings)
    # before the first estimate, the safe limit (without the limiter: none, the drives' own)
    limits = np.full(N_AXLES, limiter.safe if mode == "with" else math.inf)
    parts = []
    while not sim.done:
        batch = sim.step(n, torque_limits=limits)
        if mode == "with":
            limits = limiter.step(batch, speed.process(batch), settings.batch)
        parts.append(batch)
    cols = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    meta = {**sim.metadata(), "control": mode}
    if mode == "with":
        meta["safe_limit_steps"] = str(limiter.held_safe)
    return Recording(cols, meta)


def control_metrics(rec: Recording, scenario: VehicleScenario) -> dict[str, float]:
    """Figures of merit of a run: the traction impulse on the films and everywhere, the time
    in slip (sum over the axles), the peak creepage, the speed at the end of traction and the
    distance the braking took to the programme's end."""
    t = np.asarray(rec["t"], float)
    dt = float(np.median(np.diff(t)))
    force = 2.0 * np.sum(
        [np.asarray(rec[axle_column(k, "true_creep_force")], float) for k in range(1, N_AXLES + 1)], axis=0
    )
    effort = np.asarray(rec["effort"], float)
    creep = np.array([np.asarray(rec[axle_column(k, "true_creepage")], float) for k in range(1, N_AXLES + 1)])
    on_film = np.zeros(len(t), bool)
    pos = np.asarray(rec["true_position"], float)
    for s in scenario.stretches:
        if s.mu0 < 0.1:
            on_film |= (pos >= s.start) & (pos < s.end + scenario.vehicle.axle_offsets[-1])
    traction = effort > 0.05
    braking = effort < -0.05
    end_traction = int(np.flatnonzero(traction)[-1]) if traction.any() else len(t) - 1
    return {
        "traction_impulse_on_films_kNs": float(np.sum(force[traction & on_film]) * dt / 1000.0),
        "braking_impulse_on_films_kNs": float(-np.sum(force[braking & on_film]) * dt / 1000.0),
        "traction_impulse_kNs": float(np.sum(force[traction]) * dt / 1000.0),
        "speed_at_end_of_traction_ms": float(rec["true_speed"][end_traction]),
        "axle_time_in_slip_s": float(np.sum(np.abs(creep) > 0.02) * dt),
        "peak_creepage_percent": float(100.0 * np.max(np.abs(creep))),
        "distance_m": float(pos[-1] - pos[0]),
    }


def compare_vehicle_control(scenario: VehicleScenario, settings: AxleLimiterSettings | None = None):
    """(runs, metrics per mode, (header, rows)) of the programme without and with the limiter."""
    runs = {m: run_vehicle_closed_loop(scenario, m, settings) for m in MODES}
    metrics = {m: control_metrics(r, scenario) for m, r in runs.items()}
    labels = (
        ("traction impulse on the films [kN s]", "traction_impulse_on_films_kNs"),
        ("braking impulse on the films [kN s]", "braking_impulse_on_films_kNs"),
        ("traction impulse, whole run [kN s]", "traction_impulse_kNs"),
        ("speed at the end of traction [m/s]", "speed_at_end_of_traction_ms"),
        ("time in slip, summed over the axles [s]", "axle_time_in_slip_s"),
        ("peak creepage [%]", "peak_creepage_percent"),
        ("distance run [m]", "distance_m"),
    )
    rows = [[label, *(metrics[m][key] for m in MODES)] for label, key in labels]
    return runs, metrics, (["quantity", *MODES], rows)


__all__ = [
    "AxleLimiter",
    "AxleLimiterSettings",
    "G",
    "OnlineVehicleSpeed",
    "VEHICLE_SIGNALS",
    "compare_vehicle_control",
    "control_metrics",
    "run_vehicle_closed_loop",
]
