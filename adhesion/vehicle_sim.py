"""The vehicle simulator: a vehicle scenario in, a vehicle recording (docs/VEHICLE.md) out.

A car of four driven axles (adhesion.vehicle) runs along a line whose contact condition is
set by position: stretches of contaminant (a leaf film from km 3.20 to 3.45, say) on a base
condition, each axle meeting what the axles ahead have left of it. The driver's effort
programme (traction +, braking -, a fraction of the drives' torque limit, with a jerk limit)
commands each axle's field-oriented drive in torque through what a real drive puts between
them (adhesion.vehicle.Drive: a lag, a power limit, an overspeed taper, a brake that holds a
locked wheel, wheel-slide protection); an outside torque limit per axle (a re-adhesion
controller's) caps it. Bearing and gear losses drag each axle; its speed sensor may count
pulses, silent near standstill. Per sample it reads the drives' sensors and the car's own
(GPS at its rate, Doppler radar, accelerometer, with dropouts), ticks the four drives at
10 kHz and integrates the whole car with classical Runge-Kutta in stiffness-sized sub-steps.

Each axle's right-hand side is the rig's (adhesion.plant: motor_derivatives, electric_torque
and the Polach force on the axle's own load, its contact stiffness scaled as N^(2/3) with the
Hertz ellipse); the car adds M dv/dt = sum of the rail forces - running resistance - M g sin.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numba import njit

from adhesion import plant
from adhesion.borrowed import borrowed
from adhesion.contact import friction_coefficient, polach_creep_force
from adhesion.control import (
    CP_PSI_REF,
    CP_T_MAX,
    CS_THETA,
    CS_TORQUE_CMD,
    N_CS,
    ControlSettings,
    control_parameters,
    foc_torque_tick,
)
from adhesion.params import ParameterError, deep_merge, read_toml
from adhesion.plant import P_GEAR, P_INV_J_EQ, P_LM, P_NC, P_R_W, P_RW_GEAR, plant_parameters
from adhesion.recording import Recording
from adhesion.simulate import segment_index
from adhesion.vehicle import N_AXLES, G, Vehicle, load_vehicle

CONTROL_RATE = 10_000.0  # Hz, the drives' control
MAX_SUBSTEPS = 2000
LOSS_SPEED = 0.5  # rad/s of the motor: the losses' drag turns with the shaft's direction over this
N_AX = 5  # states per axle: i_a, i_b, psi_a, psi_b, w_m
Y_V, Y_S, N_Y = 4 * N_AX, 4 * N_AX + 1, 4 * N_AX + 2  # then the car's speed [m/s] and position [m]

# packed vehicle parameters
(V_MASS, V_DAVIS_A, V_DAVIS_B, V_DAVIS_C, V_BODY_ARM, V_PIVOT_H, V_SPACING, V_WHEELBASE, V_TAU_SUSP,
 V_OFF1, V_OFF2, V_OFF3, V_OFF4, V_STIFF0, V_LOAD0, V_KA, V_KS, V_B, V_V_FLOOR, V_LOSS_T, V_GEAR_LOSS,
 N_VP) = range(22)  # fmt: skip
# packed drive parameters (adhesion.vehicle.Drive)
(D_LAG, D_POWER, D_OVERSPEED, D_BAND, D_FADE, D_WSP, D_WSP_SLIP, D_WSP_DECEL, D_TACHO_STEP, D_TACHO_TIMEOUT, N_DP) = (
    range(11)
)
# each axle's drive state: lagged torque reference, brake released by WSP, the tacho's angle
# since its last pulse, that pulse's time, the period before it and the pulses counted
A_TORQUE, A_RELEASED, A_ANGLE, A_PULSE_T, A_PERIOD, A_PULSES, N_AXS = range(7)
# packed sensor parameters
(S_NOISE, S_I_STD, S_U_STD, S_W_STD, S_GPS_PERIOD, S_GPS_V_STD, S_GPS_S_STD, S_RADAR_STD, S_RADAR_REL,
 S_ACC_STD, S_ACC_BIAS, N_SP) = range(12)  # fmt: skip
N_NOISE = 4 * 5 + 4  # per axle i_a, i_b, u_a, u_b, w_m; radar, accelerometer, GPS speed, GPS position

AXLE_SIGNALS = ("i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor", "t_e_command", "torque_limit", "t_e_drive")
AXLE_TRUTH = (
    "true_mu0",
    "true_mu",
    "true_residual_ratio",
    "true_creepage",
    "true_creep_force",
    "true_normal_force",
    "true_t_e",
    "true_omega_motor",
)
VEHICLE_SIGNALS = ("gps_speed", "gps_position", "radar_speed", "acceleration", "effort")
VEHICLE_TRUTH = ("true_speed", "true_position", "true_acceleration", "true_gradient", "true_resistance")
N_PER_AXLE = len(AXLE_SIGNALS) + len(AXLE_TRUTH)
_V0 = 1 + 4 * N_PER_AXLE  # first vehicle column (after t and the axles')


def axle_column(k: int, name: str) -> str:
    """The recording's column of axle k (1..4): ``axle2_i_alpha``."""
    return f"axle{k}_{name}"


COLUMNS = (
    "t",
    *(axle_column(k + 1, n) for k in range(N_AXLES) for n in (*AXLE_SIGNALS, *AXLE_TRUTH)),
    *VEHICLE_SIGNALS,
    *VEHICLE_TRUTH,
)
COL = {name: i for i, name in enumerate(COLUMNS)}


# --- scenario ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stretch:
    """A contaminated stretch of the line [m from the line's origin], with the condition its
    contaminant gives and the share of it each passing axle removes."""

    start: float
    end: float
    mu0: float
    residual_ratio: float
    cleaning: float
    label: str


@dataclass(frozen=True)
class VehicleScenario:
    name: str
    description: str
    vehicle: Vehicle
    duration: float  # s
    seed: int
    start_position: float  # m from the line's origin (km 3.0 = 3000 m)
    initial_speed: float  # m/s
    base_mu0: float
    base_residual_ratio: float
    stretches: tuple[Stretch, ...]
    gradient_positions: np.ndarray  # m, where each gradient begins
    gradients: np.ndarray  # rise over run [-]
    effort_times: np.ndarray  # s
    efforts: np.ndarray  # -, +1 full traction, -1 full braking (held from each time)
    effort_rate: float  # 1/s, the driver's (and the drives') jerk limit on the effort
    gps: bool
    radar: bool
    accelerometer: bool
    gps_dropouts: np.ndarray  # (K, 2) s, intervals without GPS
    radar_dropouts: np.ndarray  # (K, 2) s, intervals without radar
    noise: bool

    @property
    def sample_rate(self) -> float:
        return self.vehicle.sampling.rate

    @property
    def n_samples(self) -> int:
        return int(round(self.duration * self.sample_rate))


def vehicle_scenario_dir() -> Path:
    return Path(str(resources.files("adhesion.data").joinpath("vehicle_scenarios")))


def list_vehicle_scenarios() -> list[str]:
    """Names of the shipped vehicle scenarios (they begin with ``vehicle_``)."""
    return sorted(p.stem for p in vehicle_scenario_dir().glob("vehicle_*.toml"))


def is_vehicle_scenario(name_or_path: str | Path) -> bool:
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return read_toml(p).get("kind") == "vehicle"
    return p.stem in list_vehicle_scenarios()


def _num(table: Mapping, key: str, where: str, default=None, low=None, high=None, positive=False) -> float:
    v = table.get(key, default)
    if v is None:
        raise ParameterError(f"{where} {key}: missing value")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(f"{where} {key}: expected a finite number, got {v!r}")
    if positive and not v > 0:
        raise ParameterError(f"{where} {key}: must be positive, got {v}")
    if (low is not None and v < low) or (high is not None and v > high):
        raise ParameterError(f"{where} {key}: must lie in [{low}, {high}], got {v}")
    return float(v)


def _condition(entry, vehicle: Vehicle, where: str) -> tuple[float, float]:
    if isinstance(entry, str):
        try:
            c = vehicle.condition(entry)
        except ParameterError as exc:
            raise ParameterError(f"{where}: {exc}") from None
        return c.mu0, c.residual_ratio
    if isinstance(entry, Mapping):
        return (
            _num(entry, "mu0", where, low=0.0, high=2.0, positive=True),
            _num(entry, "residual_ratio", where, low=0.0, high=1.0),
        )
    raise ParameterError(f"{where}: a condition's name or {{ mu0, residual_ratio }}, got {entry!r}")


def _intervals(value, where: str) -> np.ndarray:
    a = np.asarray(value if value is not None else [], float).reshape(-1, 2) if value else np.empty((0, 2))
    if not np.all(np.isfinite(a)) or np.any(a[:, 1] <= a[:, 0]):
        raise ParameterError(f"{where}: a list of [start, end] times with end > start, got {value!r}")
    return a


_TOP = {"kind", "name", "description", "vehicle", "duration", "seed", "start_km", "initial_speed", "line", "driver",
        "sensors", "vehicle_set"}  # fmt: skip


def vehicle_scenario_from_dict(data: Mapping, source: str = "<memory>") -> VehicleScenario:
    """A :class:`VehicleScenario` from parsed TOML; every error names the key."""
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise ParameterError(f"{source}: {unknown[0]}: unknown key (known: {', '.join(sorted(_TOP))})")
    vehicle = load_vehicle(data.get("vehicle"), data.get("vehicle_set"))
    where = f"{source}:"
    duration = _num(data, "duration", where, positive=True)
    line = data.get("line", {})
    base = _condition(line.get("base", "dry"), vehicle, f"{source}: [line] base")
    stretches = []
    for i, st in enumerate(line.get("stretches", [])):
        w = f"{source}: [[line.stretches]] {i + 1}"
        start = 1000.0 * _num(st, "start_km", w)
        end = 1000.0 * _num(st, "end_km", w)
        if end <= start:
            raise ParameterError(f"{w} end_km: {end / 1000} must lie beyond start_km {start / 1000}")
        mu0, d = _condition(st.get("condition"), vehicle, f"{w} condition")
        cleaning = _num(st, "cleaning", w, default=0.0, low=0.0, high=1.0)
        stretches.append(Stretch(start, end, mu0, d, cleaning, str(st.get("label", st.get("condition", "stretch")))))
    stretches.sort(key=lambda s: s.start)
    for a, b in zip(stretches, stretches[1:], strict=False):
        if b.start < a.end:
            raise ParameterError(f"{source}: [[line.stretches]] {a.label!r} and {b.label!r} overlap")
    grad = line.get("gradient", {"km": [0.0], "permille": [0.0]})
    gpos = 1000.0 * np.asarray(grad.get("km", [0.0]), float)
    gval = 1e-3 * np.asarray(grad.get("permille", [0.0]), float)
    if gpos.shape != gval.shape or gpos.size == 0 or np.any(np.diff(gpos) <= 0) or np.any(np.abs(gval) > 0.1):
        raise ParameterError(f"{source}: [line] gradient: km increasing and permille (|.| <= 100) of equal length")
    driver = data.get("driver", {})
    et = np.asarray(driver.get("times", [0.0]), float)
    ev = np.asarray(driver.get("effort", [0.0]), float)
    if et.shape != ev.shape or et.size == 0 or np.any(np.diff(et) <= 0) or np.any(np.abs(ev) > 1.0):
        raise ParameterError(f"{source}: [driver] times (increasing) and effort (in [-1, 1]) of equal length")
    sensors = data.get("sensors", {})
    return VehicleScenario(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        vehicle=vehicle,
        duration=duration,
        seed=int(data.get("seed", 0)),
        start_position=1000.0 * _num(data, "start_km", where, default=0.0),
        initial_speed=_num(data, "initial_speed", where, default=0.0, low=0.0, high=100.0),
        base_mu0=base[0],
        base_residual_ratio=base[1],
        stretches=tuple(stretches),
        gradient_positions=gpos,
        gradients=gval,
        effort_times=et,
        efforts=ev,
        effort_rate=_num(driver, "effort_rate", f"{source}: [driver]", default=0.5, positive=True),
        gps=bool(sensors.get("gps", True)),
        radar=bool(sensors.get("radar", True)),
        accelerometer=bool(sensors.get("accelerometer", True)),
        gps_dropouts=_intervals(sensors.get("gps_dropouts"), f"{source}: [sensors] gps_dropouts"),
        radar_dropouts=_intervals(sensors.get("radar_dropouts"), f"{source}: [sensors] radar_dropouts"),
        noise=bool(sensors.get("noise", True)),
    )


def load_vehicle_scenario(name_or_path: str | Path, overrides: Mapping | None = None) -> VehicleScenario:
    """A shipped vehicle scenario by name (``vehicle_autumn``) or a file, with nested overrides."""
    p = Path(name_or_path)
    if not (p.suffix == ".toml" and p.exists()):
        p = vehicle_scenario_dir() / f"{p.stem}.toml"
        if not p.exists():
            raise ParameterError(
                f"vehicle scenario {str(name_or_path)!r}: no such file, and no shipped one of that "
                f"name (shipped: {', '.join(list_vehicle_scenarios())})"
            )
    data = read_toml(p)
    if overrides:
        data = deep_merge(data, overrides)
    return vehicle_scenario_from_dict(data, source=str(p))


# --- the compiled car ----------------------------------------------------------------------------


def vehicle_parameters(vehicle: Vehicle) -> np.ndarray:
    b, r = vehicle.body, vehicle.resistance
    rig = vehicle.axle_rig
    p = plant_parameters(rig)
    vp = np.zeros(N_VP)
    vp[V_MASS] = b.mass
    vp[V_DAVIS_A], vp[V_DAVIS_B], vp[V_DAVIS_C] = r.a, r.b, r.c
    vp[V_BODY_ARM] = b.cg_height - b.pivot_height
    vp[V_PIVOT_H] = b.pivot_height
    vp[V_SPACING] = b.bogie_spacing
    vp[V_WHEELBASE] = b.bogie_wheelbase
    vp[V_TAU_SUSP] = b.suspension_time_constant
    vp[V_OFF1 : V_OFF4 + 1] = vehicle.axle_offsets
    vp[V_STIFF0] = p[plant.P_STIFF]
    vp[V_LOAD0] = p[plant.P_FN]
    vp[V_KA], vp[V_KS], vp[V_B] = rig.creep.k_a, rig.creep.k_s, rig.creep.friction_decay
    vp[V_V_FLOOR] = plant.SPEED_FLOOR
    vp[V_LOSS_T] = vehicle.drive.loss_torque
    vp[V_GEAR_LOSS] = 1.0 - vehicle.drive.gear_efficiency
    return vp


def drive_parameters(vehicle: Vehicle) -> np.ndarray:
    """The drive's packed parameters (D_*) from the vehicle file's [drive]."""
    d = vehicle.drive
    dp = np.zeros(N_DP)
    dp[D_LAG], dp[D_POWER], dp[D_OVERSPEED], dp[D_BAND] = d.torque_lag, d.power_limit, d.overspeed, d.overspeed_band
    dp[D_FADE], dp[D_WSP], dp[D_WSP_SLIP], dp[D_WSP_DECEL] = (
        d.brake_fade_speed,
        float(d.wsp),
        d.wsp_slip,
        d.wsp_reference_deceleration,
    )
    dp[D_TACHO_STEP] = 2.0 * math.pi / d.tacho_pulses if d.tacho_pulses else 0.0
    dp[D_TACHO_TIMEOUT] = d.tacho_timeout
    return dp


@njit(cache=True, error_model="numpy")
def _inside(intervals, t):
    for i in range(intervals.shape[0]):
        if intervals[i, 0] <= t < intervals[i, 1]:
            return True
    return False


@njit(cache=True, error_model="numpy")
def axle_force(y, k, mu0, d, load, p, vp):
    """(creepage [-], rolling speed [m/s], creep force of one contact [N]) of axle k in state y,
    on its load [N per contact], its contact stiffness scaled with the Hertz ellipse (N^2/3)."""
    w_m = y[N_AX * k + 4]
    v = y[Y_V]
    wheel = p[P_RW_GEAR] * w_m
    speed = 0.5 * (wheel + v)
    vf = abs(speed)
    if vf < vp[V_V_FLOOR]:
        vf = vp[V_V_FLOOR]
    gamma = (wheel - v) / vf
    if load <= 0.0:
        return gamma, speed, 0.0
    stiff = vp[V_STIFF0] * (load / vp[V_LOAD0]) ** (2.0 / 3.0)
    f = polach_creep_force(gamma, vf, mu0, d, load, stiff, vp[V_KA], vp[V_KS], vp[V_B])
    return gamma, speed, f


@njit(cache=True, error_model="numpy")
def davis(v, vp):
    """Running resistance [N] (adhesion.vehicle.running_resistance)."""
    return vp[V_DAVIS_A] * math.tanh(v / 0.05) + vp[V_DAVIS_B] * v + vp[V_DAVIS_C] * v * abs(v)


@njit(cache=True, error_model="numpy")
def loss_torque(t_e, w_m, vp):
    """The drag of bearings and gear at the motor shaft [N m]: a constant part and the gear's
    share of the torque it passes, against the shaft's turning (smoothly through standstill)."""
    return (vp[V_LOSS_T] + vp[V_GEAR_LOSS] * abs(t_e)) * math.tanh(w_m / LOSS_SPEED)


@njit(cache=True, error_model="numpy")
def vehicle_rhs(y, u, mu0, d, loads, grade_force, p, vp, dy, forces):
    """dy/dt of the car into dy; forces[k] the creep force of one contact of axle k [N].

    u : (4, 2) stator voltages [V]; mu0, d : (4,) contact conditions; loads : (4,) normal
    force per contact [N]; grade_force : M g sin(gradient) [N]."""
    nc = p[P_NC]
    total = 0.0
    for k in range(N_AXLES):
        j = N_AX * k
        i_a, i_b, psi_a, psi_b, w_m = y[j], y[j + 1], y[j + 2], y[j + 3], y[j + 4]
        di_a, di_b, dpsi_a, dpsi_b = plant.motor_derivatives(i_a, i_b, psi_a, psi_b, w_m, u[k, 0], u[k, 1], p)
        t_e = plant.electric_torque(i_a, i_b, psi_a, psi_b, p)
        _, _, f = axle_force(y, k, mu0[k], d[k], loads[k], p, vp)
        forces[k] = f
        dy[j], dy[j + 1], dy[j + 2], dy[j + 3] = di_a, di_b, dpsi_a, dpsi_b
        dy[j + 4] = (t_e - loss_torque(t_e, w_m, vp) - nc * p[P_RW_GEAR] * f) * p[P_INV_J_EQ]
        total += nc * f
    v = y[Y_V]
    dy[Y_V] = (total - davis(v, vp) - grade_force) / vp[V_MASS]
    dy[Y_S] = v


@njit(cache=True, error_model="numpy")
def quasi_static_loads(forces, nc, weight, vp, out):
    """Per-contact normal forces [N] under the rail forces of one contact of each axle
    (adhesion.vehicle.axle_loads, compiled)."""
    f_total = nc * (forces[0] + forces[1] + forces[2] + forces[3])
    pivot = f_total * vp[V_BODY_ARM] / vp[V_SPACING]
    front = nc * (forces[0] + forces[1]) * vp[V_PIVOT_H] / vp[V_WHEELBASE]
    rear = nc * (forces[2] + forces[3]) * vp[V_PIVOT_H] / vp[V_WHEELBASE]
    static = weight / N_AXLES
    out[0] = (static - 0.5 * pivot - front) / nc
    out[1] = (static - 0.5 * pivot + front) / nc
    out[2] = (static + 0.5 * pivot - rear) / nc
    out[3] = (static + 0.5 * pivot + rear) / nc


@njit(cache=True, error_model="numpy")
def _conditions(s, vp, base, st_start, st_end, st_mu0, st_d, st_clean, mu0, d):
    """The contact condition under each axle at car position s (the leading axle's) [m]."""
    for k in range(N_AXLES):
        pos = s - vp[V_OFF1 + k]
        mu0[k] = base[0]
        d[k] = base[1]
        for i in range(st_start.shape[0]):
            if st_start[i] <= pos < st_end[i]:
                left = (1.0 - st_clean[i]) ** k  # axles ahead removed part of it
                mu0[k] = base[0] + (st_mu0[i] - base[0]) * left
                d[k] = base[1] + (st_d[i] - base[1]) * left
                break


@njit(cache=True, error_model="numpy")
def _sample_row(
    row, t, dt, y, dy, mu0, d, loads, drv, grade, torque_limits, noise_j, sp, flags, gps_off, radar_off, p, vp
):
    """The sensors and the truth at the sample instant into ``row`` (but the drives' voltages
    and torque commands, which their first control tick writes)."""
    noisy = sp[S_NOISE] > 0.0
    for k in range(N_AXLES):
        c = 1 + k * N_PER_AXLE
        jj = N_AX * k
        row[c + 0] = y[jj] + (sp[S_I_STD] * noise_j[5 * k] if noisy else 0.0)
        row[c + 1] = y[jj + 1] + (sp[S_I_STD] * noise_j[5 * k + 1] if noisy else 0.0)
        row[c + 4] = y[jj + 4] + (sp[S_W_STD] * noise_j[5 * k + 4] if noisy else 0.0)
        row[c + 6] = torque_limits[k]
        gamma, speed, f = axle_force(y, k, mu0[k], d[k], loads[k], p, vp)
        row[c + 8] = mu0[k]
        row[c + 9] = friction_coefficient(mu0[k], d[k], vp[V_B], abs(gamma * speed))
        row[c + 10] = d[k]
        row[c + 11] = gamma
        row[c + 12] = f
        row[c + 13] = loads[k]
        row[c + 14] = plant.electric_torque(y[jj], y[jj + 1], y[jj + 2], y[jj + 3], p)
        row[c + 15] = y[jj + 4]
    v = y[Y_V]
    s = y[Y_S]
    acc = dy[Y_V]
    gps_due = flags[0] > 0.0 and t - drv[2] >= sp[S_GPS_PERIOD] - 0.5 * dt
    if gps_due:
        drv[2] = t
    gps_due = gps_due and not _inside(gps_off, t)
    row[_V0 + 0] = v + sp[S_GPS_V_STD] * noise_j[22] if gps_due else math.nan
    row[_V0 + 1] = s + sp[S_GPS_S_STD] * noise_j[23] if gps_due else math.nan
    if flags[1] > 0.0 and not _inside(radar_off, t):
        row[_V0 + 2] = v + (sp[S_RADAR_STD] + sp[S_RADAR_REL] * abs(v)) * noise_j[20]
    else:
        row[_V0 + 2] = math.nan
    if flags[2] > 0.0:  # specific force along the car: its acceleration and gravity's share
        row[_V0 + 3] = acc + G * grade / math.sqrt(1.0 + grade * grade) + drv[1] + sp[S_ACC_STD] * noise_j[21]
    else:
        row[_V0 + 3] = math.nan
    row[_V0 + 4] = drv[0]
    row[_V0 + 5] = v
    row[_V0 + 6] = s
    row[_V0 + 7] = acc
    row[_V0 + 8] = grade
    row[_V0 + 9] = davis(v, vp)


@njit(cache=True, error_model="numpy")
def drive_torque_estimate(u_a, u_b, i_a, i_b, theta_before, theta_after, h, cp, p):
    """The torque a drive reports [N m]: the air-gap power over the stator frequency it imposes,
    n_p (1.5 u.i - 1.5 Rs |i|^2) / w_e, from its voltage command and measured currents; it
    holds where the voltage runs out and the flux falls short of its reference. Below a few
    hertz, where that quotient is noise, the flux reference times the torque current."""
    dth = theta_after - theta_before
    if dth > math.pi:
        dth -= 2.0 * math.pi
    elif dth < -math.pi:
        dth += 2.0 * math.pi
    w_e = dth / h
    if abs(w_e) > 2.0 * math.pi * 5.0:
        p_gap = 1.5 * (u_a * i_a + u_b * i_b) - 1.5 * p[plant.P_RS] * (i_a * i_a + i_b * i_b)
        return p[plant.P_NP] * p_gap / w_e
    i_q = -math.sin(theta_before) * i_a + math.cos(theta_before) * i_b
    return p[plant.P_K_TORQUE] * cp[CP_PSI_REF] * i_q


@njit(cache=True, error_model="numpy")
def drive_reference(demand, wheel, w_m, ax, h, dp):
    """The torque reference a drive hands its current loops [N m] for the driver's demand [N m]
    at its wheel's rim speed [m/s] and motor speed [rad/s], over a tick of h [s]: the brake
    released while wheel-slide protection says so, lagged, within the power limit, tapered to
    nothing at the overspeed and, braking, faded at standstill; ax the axle's state (A_*)."""
    if demand < 0.0 and ax[A_RELEASED] > 0.0:
        demand = 0.0
    if dp[D_LAG] > 0.0:
        ax[A_TORQUE] += (demand - ax[A_TORQUE]) * (1.0 - math.exp(-h / dp[D_LAG]))
    else:
        ax[A_TORQUE] = demand
    t = ax[A_TORQUE]
    if abs(t * w_m) > dp[D_POWER]:
        t = math.copysign(dp[D_POWER] / abs(w_m), t)
    if t > 0.0 and wheel > dp[D_OVERSPEED] - dp[D_BAND]:
        t *= max(0.0, (dp[D_OVERSPEED] - wheel) / dp[D_BAND])
    if t < 0.0 and wheel < dp[D_FADE]:
        t *= max(wheel, 0.0) / dp[D_FADE]
    return t


@njit(cache=True, error_model="numpy")
def wheel_slide_protection(wheels, dt, drv, axs, dp):
    """Wheel-slide protection over one sample of dt [s], from the wheels' rim speeds [m/s]: its
    reference is the fastest wheel, falling no faster than D_WSP_DECEL (so that it holds over a
    slide of every axle, as far as that bound is right); an axle's brake is released below
    (1 - D_WSP_SLIP) of it and re-applied once the wheel is back within half of that."""
    fastest = wheels[0]
    for k in range(1, N_AXLES):
        fastest = max(fastest, wheels[k])
    drv[3] = max(fastest, drv[3] - dp[D_WSP_DECEL] * dt)
    for k in range(N_AXLES):
        if axs[k, A_RELEASED] > 0.0:
            if wheels[k] >= drv[3] * (1.0 - 0.5 * dp[D_WSP_SLIP]):
                axs[k, A_RELEASED] = 0.0
        elif wheels[k] < drv[3] * (1.0 - dp[D_WSP_SLIP]) and drv[3] > 1.0:
            axs[k, A_RELEASED] = 1.0


@njit(cache=True, error_model="numpy")
def tacho_count(ax, w_m, t_end, h, dp):
    """The pulses of a speed sensor over a tick of h [s] ending at t_end [s] at motor speed w_m."""
    step = dp[D_TACHO_STEP]
    ax[A_ANGLE] = max(ax[A_ANGLE] + w_m * h, -step)  # backwards: no pulses, no debt beyond one
    while ax[A_ANGLE] >= step:
        ax[A_ANGLE] -= step
        t_pulse = t_end - ax[A_ANGLE] / w_m  # the crossing within the tick: what is left over, at the speed
        if ax[A_PULSES] >= 1.0:
            ax[A_PERIOD] = t_pulse - ax[A_PULSE_T]
        ax[A_PULSE_T] = t_pulse
        ax[A_PULSES] += 1.0


@njit(cache=True, error_model="numpy")
def tacho_reading(ax, t, dp):
    """The motor speed a pulse sensor reports at t [s]: one step over the last period, no more
    than one step over the time since the last pulse; 0 before two pulses or after the timeout."""
    if ax[A_PULSES] < 2.0 or t - ax[A_PULSE_T] > dp[D_TACHO_TIMEOUT]:
        return 0.0
    return dp[D_TACHO_STEP] / max(ax[A_PERIOD], t - ax[A_PULSE_T], 1e-9)


@njit(cache=True, error_model="numpy")
def _rk4(y, hs, u, mu0, d, loads, grade_force, p, vp, k1, k2, k3, k4, yt, forces, f_tmp):
    """One classical Runge-Kutta step of the car over hs [s]; forces from its first stage."""
    vehicle_rhs(y, u, mu0, d, loads, grade_force, p, vp, k1, forces)
    for q in range(N_Y):
        yt[q] = y[q] + 0.5 * hs * k1[q]
    vehicle_rhs(yt, u, mu0, d, loads, grade_force, p, vp, k2, f_tmp)
    for q in range(N_Y):
        yt[q] = y[q] + 0.5 * hs * k2[q]
    vehicle_rhs(yt, u, mu0, d, loads, grade_force, p, vp, k3, f_tmp)
    for q in range(N_Y):
        yt[q] = y[q] + hs * k3[q]
    vehicle_rhs(yt, u, mu0, d, loads, grade_force, p, vp, k4, f_tmp)
    for q in range(N_Y):
        y[q] += hs * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q]) / 6.0


@njit(cache=True, error_model="numpy")
def _advance_vehicle(n, k0, dt, n_ctrl, y, cs, axs, loads, drv, ptr, base, st_start, st_end, st_mu0, st_d, st_clean,
                     g_pos, g_val, e_t, e_v, e_rate, torque_limits, gps_off, radar_off, flags, noise, sp, p, vp, cp,
                     dp, out):  # fmt: skip
    """Advance n samples from sample index k0; rows of out get COLUMNS. y (N_Y), cs (4, N_CS),
    axs (4, N_AXS), loads (4, per contact) and drv ([effort, bias, last GPS fix time, WSP
    reference speed]) are the car's state. flags : [gps, radar, accelerometer] 1.0 when fitted."""
    # the caller holds every array for the call: uncounted, they cost no atomic operations (adhesion.borrowed)
    (y, cs, axs, loads, drv, ptr, base, st_start, st_end, st_mu0, st_d, st_clean, g_pos, g_val, e_t, e_v, e_rate,
     torque_limits, gps_off, radar_off, flags, noise, sp, p, vp, cp, dp, out) = borrowed(
        (y, cs, axs, loads, drv, ptr, base, st_start, st_end, st_mu0, st_d, st_clean, g_pos, g_val, e_t, e_v, e_rate,
         torque_limits, gps_off, radar_off, flags, noise, sp, p, vp, cp, dp, out))  # fmt: skip
    h = dt / n_ctrl
    work = np.empty((6, N_Y))
    k1, k2, k3, k4, yt, dy = work[0], work[1], work[2], work[3], work[4], work[5]
    u = np.zeros((N_AXLES, 2))
    per_axle = np.empty((5, N_AXLES))
    mu0, d, forces, f_tmp, qs = per_axle[0], per_axle[1], per_axle[2], per_axle[3], per_axle[4]
    xs = np.empty(plant.N_STATES)
    wheels = np.empty(N_AXLES)
    lam_drive = (vp[V_LOSS_T] + vp[V_GEAR_LOSS] * cp[CP_T_MAX]) / LOSS_SPEED * p[P_INV_J_EQ]  # the losses' drag
    for j in range(n):
        t = (k0 + j) * dt
        _conditions(y[Y_S], vp, base, st_start, st_end, st_mu0, st_d, st_clean, mu0, d)
        ptr[1] = segment_index(g_pos, ptr[1], y[Y_S] - 0.5 * vp[V_OFF4])  # the gradient under the car's middle
        grade = g_val[ptr[1]]
        weight = vp[V_MASS] * G / math.sqrt(1.0 + grade * grade)
        grade_force = weight * grade
        ptr[0] = segment_index(e_t, ptr[0], t)
        step = e_rate * dt
        drv[0] += min(max(e_v[ptr[0]] - drv[0], -step), step)
        vehicle_rhs(y, u, mu0, d, loads, grade_force, p, vp, dy, forces)
        row = out[j]
        row[0] = t
        _sample_row(
            row, t, dt, y, dy, mu0, d, loads, drv, grade, torque_limits, noise[j], sp, flags, gps_off, radar_off, p, vp
        )
        for k in range(N_AXLES):
            wheels[k] = p[P_RW_GEAR] * y[N_AX * k + 4]
            if dp[D_TACHO_STEP] > 0.0:
                row[1 + k * N_PER_AXLE + 4] = tacho_reading(axs[k], t, dp)
        if dp[D_WSP] > 0.0:
            wheel_slide_protection(wheels, dt, drv, axs, dp)
        for c_tick in range(n_ctrl):
            lam = 0.0
            for k in range(N_AXLES):
                jj = N_AX * k
                for q in range(N_AX):
                    xs[q] = y[jj + q]
                xs[plant.W_R] = y[Y_V]  # the axle rig's roller is the car: radius 1 m
                t_ref = drive_reference(drv[0] * cp[CP_T_MAX], p[P_RW_GEAR] * y[jj + 4], y[jj + 4], axs[k], h, dp)
                th = cs[k, CS_THETA]
                u[k, 0], u[k, 1] = foc_torque_tick(xs, t_ref, torque_limits[k], h, cs[k], cp, p)
                if c_tick == 0:
                    c = 1 + k * N_PER_AXLE
                    row[c + 2] = u[k, 0] + (sp[S_U_STD] * noise[j, 5 * k + 2] if sp[S_NOISE] > 0.0 else 0.0)
                    row[c + 3] = u[k, 1] + (sp[S_U_STD] * noise[j, 5 * k + 3] if sp[S_NOISE] > 0.0 else 0.0)
                    row[c + 5] = cs[k, CS_TORQUE_CMD]
                    row[c + 7] = drive_torque_estimate(
                        u[k, 0], u[k, 1], row[c + 0], row[c + 1], th, cs[k, CS_THETA], h, cp, p
                    )
                lam = max(lam, 1.4 * plant.stiffness_rate(xs, 1.0, p))  # load transfer stiffens a contact
            n_sub = min(max(int(math.ceil(h * max(lam, lam_drive) / 2.0)), 1), MAX_SUBSTEPS)
            for _ in range(n_sub):
                _rk4(y, h / n_sub, u, mu0, d, loads, grade_force, p, vp, k1, k2, k3, k4, yt, forces, f_tmp)
            if dp[D_TACHO_STEP] > 0.0:
                for k in range(N_AXLES):
                    tacho_count(axs[k], y[N_AX * k + 4], t + (c_tick + 1) * h, h, dp)
            # the axle loads follow the traction through the suspension
            quasi_static_loads(forces, p[P_NC], weight, vp, qs)
            a = 1.0 - math.exp(-h / vp[V_TAU_SUSP])
            for k in range(N_AXLES):
                loads[k] += a * (qs[k] - loads[k])


class VehicleSimulator:
    """A stepping simulator of one vehicle scenario.

    >>> sim = VehicleSimulator(load_vehicle_scenario("vehicle_autumn"))
    >>> batch = sim.step(200)                        # the next 200 samples, as columns
    >>> batch = sim.step(200, torque_limits=[900.0] * 4)   # re-adhesion limits per axle [N m]
    """

    def __init__(self, scenario: VehicleScenario):
        self.scenario = scenario
        veh = scenario.vehicle
        self.vehicle = veh
        rig = veh.axle_rig
        self.params = plant_parameters(rig)
        self.vehicle_params = vehicle_parameters(veh)
        self.control_params = control_parameters(rig, ControlSettings())
        self.drive_params = drive_parameters(veh)
        self.dt = 1.0 / scenario.sample_rate
        self.n_ctrl = max(1, int(math.ceil(CONTROL_RATE / scenario.sample_rate - 1e-9)))
        self.n_samples = scenario.n_samples
        self.k = 0
        self.rng = np.random.default_rng(scenario.seed)
        s = veh.sensors
        sp = np.zeros(N_SP)
        sp[S_NOISE] = float(scenario.noise)
        sp[S_I_STD] = rig.sensors.current_noise_std
        sp[S_U_STD] = rig.sensors.voltage_noise_std
        sp[S_W_STD] = rig.sensors.motor_speed_noise_std
        sp[S_GPS_PERIOD] = 1.0 / s.gps_rate
        sp[S_GPS_V_STD], sp[S_GPS_S_STD] = s.gps_speed_std, s.gps_position_std
        sp[S_RADAR_STD], sp[S_RADAR_REL] = s.radar_speed_std, s.radar_speed_relative_std
        sp[S_ACC_STD] = s.accelerometer_std
        if not scenario.noise:
            sp[[S_GPS_V_STD, S_GPS_S_STD, S_RADAR_STD, S_RADAR_REL, S_ACC_STD]] = 0.0
        self.sensor_params = sp
        bias = self.rng.uniform(-s.accelerometer_bias, s.accelerometer_bias) if scenario.noise else 0.0
        self.flags = np.array([scenario.gps, scenario.radar, scenario.accelerometer], float)
        # the car rolling at its initial speed, each motor magnetised and turning with its wheel
        self.y = np.zeros(N_Y)
        psi = self.control_params[CP_PSI_REF]
        v0 = scenario.initial_speed
        for k in range(N_AXLES):
            self.y[N_AX * k + 2] = psi
            self.y[N_AX * k] = psi / self.params[P_LM]
            self.y[N_AX * k + 4] = v0 * self.params[P_GEAR] / self.params[P_R_W]
        self.y[Y_V] = v0
        self.y[Y_S] = scenario.start_position
        self.cs = np.zeros((N_AXLES, N_CS))
        self.axs = np.zeros((N_AXLES, N_AXS))
        self.axs[:, A_TORQUE] = (scenario.efforts[0] if scenario.effort_times[0] <= 0 else 0.0) * self.control_params[
            CP_T_MAX
        ]
        w0 = self.y[4]
        if w0 > 0.0 and self.drive_params[D_TACHO_STEP] > 0.0:  # rolling: the sensor has counted already
            self.axs[:, A_PULSES] = 2.0
            self.axs[:, A_PERIOD] = self.drive_params[D_TACHO_STEP] / w0
        self.loads = np.full(N_AXLES, veh.static_axle_load / veh.axle.contacts)
        self.driver = np.array([scenario.efforts[0] if scenario.effort_times[0] <= 0 else 0.0, bias, -np.inf, v0])
        self.ptr = np.zeros(2, dtype=np.int64)
        st = scenario.stretches
        self._line = (
            np.array([scenario.base_mu0, scenario.base_residual_ratio]),
            np.array([x.start for x in st], float),
            np.array([x.end for x in st], float),
            np.array([x.mu0 for x in st], float),
            np.array([x.residual_ratio for x in st], float),
            np.array([x.cleaning for x in st], float),
            scenario.gradient_positions,
            scenario.gradients,
        )

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def done(self) -> bool:
        return self.k >= self.n_samples

    def step(self, n: int = 1, torque_limits=None) -> dict[str, np.ndarray]:
        """Advance n samples (fewer at the end); return them as columns (COLUMNS).

        torque_limits : (4,) limits of |T_e*| [N m] per axle (a re-adhesion controller's), inf
            for none; NaN or negative refused."""
        lim = np.full(N_AXLES, math.inf) if torque_limits is None else np.asarray(torque_limits, float).reshape(-1)
        if lim.shape != (N_AXLES,) or np.any(np.isnan(lim)) or np.any(lim < 0):
            raise ValueError(f"torque_limits: {N_AXLES} values, none NaN or negative, got {torque_limits!r}")
        n = min(int(n), self.n_samples - self.k)
        out = np.empty((max(n, 0), len(COLUMNS)))
        if n > 0:
            sc = self.scenario
            noise = self.rng.standard_normal((n, N_NOISE))
            _advance_vehicle(n, self.k, self.dt, self.n_ctrl, self.y, self.cs, self.axs, self.loads, self.driver,
                             self.ptr,
                             *self._line, sc.effort_times, sc.efforts, sc.effort_rate, lim, sc.gps_dropouts,
                             sc.radar_dropouts, self.flags, noise, self.sensor_params, self.params,
                             self.vehicle_params, self.control_params, self.drive_params, out)  # fmt: skip
            self.k += n
        return {name: out[:, i] for i, name in enumerate(COLUMNS)}

    def run(self, progress: Callable[[int, int], None] | None = None, chunk: float = 1.0) -> Recording:
        n_chunk = max(1, int(round(chunk / self.dt)))
        parts = []
        while not self.done:
            parts.append(self.step(n_chunk))
            if progress is not None:
                progress(self.k, self.n_samples)
        columns = {name: np.concatenate([p[name] for p in parts]) for name in COLUMNS}
        return Recording(columns, metadata=self.metadata())

    def metadata(self) -> dict[str, str]:
        sc = self.scenario
        return {
            "kind": "vehicle",
            "scenario": sc.name,
            "vehicle": sc.vehicle.name,
            "axles": str(N_AXLES),
            "vehicle_file": Path(sc.vehicle.source).stem,
            "sample_rate": repr(sc.sample_rate),
            "seed": str(sc.seed),
            "source": "adhesion vehicle simulator",
            "axle_offsets_m": ",".join(f"{x:g}" for x in sc.vehicle.axle_offsets),
            # route knowledge a train has: where it starts, the line's gradient profile
            "start_position_m": repr(sc.start_position),
            "gradient_km": ",".join(f"{x / 1000.0:g}" for x in sc.gradient_positions),
            "gradient_permille": ",".join(f"{1000.0 * x:g}" for x in sc.gradients),
        }


def simulate_vehicle(scenario: VehicleScenario, progress=None) -> Recording:
    return VehicleSimulator(scenario).run(progress=progress)
