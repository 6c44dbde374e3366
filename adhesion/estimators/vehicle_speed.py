"""The vehicle's speed and position without a roller: a Kalman filter on [position, speed,
accelerometer bias] that fuses what a car has.

- **Propagation**: the accelerometer's specific force less its bias and the line's gradient
  (the route's profile is known), or, without an accelerometer, the force balance: the drives'
  torques at the rail less the axles' own angular acceleration, the running resistance and the
  grade, over the car's mass (whose uncertainty, with the torques', sets the process noise).
- **Car sensors**: GPS speed and position at their fixes, Doppler radar speed.
- **The axles**: in traction the car runs no faster than its slowest wheel, in braking no
  slower than its fastest, within the creepage that good adhesion needs. That wheel's speed is
  a measurement of the car's speed, gated by its innovation: when every axle slips together
  (autumn's leaf film), the wheels run away from the force balance and are refused, and the
  speed rests on the rest, its uncertainty growing as it must. That refusal held beyond
  ALL_SLIP_AFTER with every wheel off to the slip side is the all-axles-slip detection.

Everything per sample is compiled (:func:`run_vehicle_speed`); :func:`estimate_vehicle_speed`
takes a vehicle recording (docs/VEHICLE.md) and returns columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.borrowed import borrowed
from adhesion.tables import check_fields, spec
from adhesion.vehicle import N_AXLES, G, Vehicle

X_S, X_V, X_B, X_C, X_R, X_M, N_X = range(7)
(K_MASS, K_DAVIS_A, K_DAVIS_B, K_DAVIS_C, K_RW_GEAR, K_J_EQ, K_GEAR_R, K_ACC_STD, K_BIAS_RW, K_FORCE_REL,
 K_FORCE_ABS, K_CREEP_STD, K_W_STD, K_GPS_V, K_GPS_S, K_RADAR, K_RADAR_REL, K_GATE, K_ALL_SLIP_AFTER,
 K_BIAS0, K_CREEP_TAU, K_A_MAX, K_V_SILENT, K_LIMIT_SPEED, K_PULSE_RIM, K_R_TOL,
 N_K) = range(27)  # fmt: skip
OUT_NAMES = ("speed", "speed_std", "position", "position_std", "accelerometer_bias", "all_axles_slip", "axles_used",
             "propagation", "wheel_radius_error", "wheel_radius_error_std")  # fmt: skip
N_OUT = len(OUT_NAMES)
WHEEL_SMOOTHING = 0.01  # s, the time constant of the wheels' speeds whose slope gives their acceleration
ACCELERATION_MARGIN = 0.3  # m/s^2 beyond the drives' limit (and the grade) before a wheel's is called slip
RELOCK_AFTER = 1.0  # s of the axles refused while they agree, after which the filter admits it may be off ...
RELOCK_SPREAD = (0.1, 0.002)  # m/s and share of the speed: the wheels agree within this (adhering axles do)
# ... by no more than its acceleration's error over the refusal: RELOCK_DRIFT of the accelerometer's bias
# bound (or the force balance's error) per second; four locked or spinning wheels agree too, far beyond it
RELOCK_DRIFT = 2.0
RADIUS_TRUST_TIME = 2.0  # s since the last GPS or radar speed within which the wheels' radius may be learnt
ALL_SLIP_AFTER = 0.05  # s of the axles refused, every wheel on the slip side, before all-axles slip is called
PROPAGATION = ("accelerometer", "force balance")
# the filter's memory between samples (run_vehicle_speed's ``state``): how long the axles have been
# refused with every wheel on the slip side, and refused at all; the last sample's time; each
# axle's motor speed smoothed once and twice over WHEEL_SMOOTHING
# axle's motor speed smoothed once and twice over WHEEL_SMOOTHING; the drift the filter may have
# made while the axles were refused [m/s]; when GPS or radar last told the speed [s]
M_SLIP_TIME, M_REFUSED_TIME, M_LAST_T, M_SMOOTH, M_SMOOTH2 = 0, 1, 2, 3, 3 + N_AXLES
M_DRIFT, M_ABSOLUTE_T, M_AXLE_T = 3 + 2 * N_AXLES, 4 + 2 * N_AXLES, 5 + 2 * N_AXLES
N_MEMORY = 6 + 2 * N_AXLES


def new_memory() -> np.ndarray:
    m = np.full(N_MEMORY, np.nan)
    m[M_SLIP_TIME] = m[M_REFUSED_TIME] = m[M_DRIFT] = 0.0
    m[M_ABSOLUTE_T] = m[M_AXLE_T] = -np.inf
    return m


INITIAL_POSITION_STD = 2.0  # m, of a position given at the start (a balise)
FORCE_WHITE_SHARE = 0.2  # of force_relative_std that is white (the rest, the mass and torque scale, a state)
ACC_MODEL_DENSITY = 0.02  # m/s^2/sqrt(Hz): the accelerometer's propagation errors besides its noise


@dataclass(frozen=True)
class VehicleSpeedSettings:
    """The filter's noise model (units as named); defaults from the vehicle file's sensors."""

    creepage_std: float = spec(0.004, unit="-", gt=0.0)  # spread of the creepage good adhesion needs
    creepage_time: float = spec(2.0, unit="s", gt=0.0)  # correlation time of the creepage's offset (a state)
    force_relative_std: float = spec(0.15, unit="-", ge=0.0)  # of the drives' force over the mass (payload, torque)
    force_std: float = spec(0.03, unit="m/s^2", ge=0.0)  # and an absolute part (resistance, wind)
    bias_walk: float = spec(1e-3, unit="m/s^2/sqrt(s)", ge=0.0)  # random walk of the accelerometer's bias
    gate: float = spec(9.0, unit="-", gt=0.0)  # NIS beyond which an axle measurement is refused
    use_axles: bool = True
    use_gps: bool = True
    use_radar: bool = True
    use_accelerometer: bool = True

    def __post_init__(self):
        check_fields(self, "vehicle_speed")


def filter_constants(vehicle: Vehicle, settings: VehicleSpeedSettings) -> np.ndarray:
    rig = vehicle.axle_rig
    s = vehicle.sensors
    k = np.zeros(N_K)
    k[K_MASS] = vehicle.body.mass
    k[K_DAVIS_A], k[K_DAVIS_B], k[K_DAVIS_C] = vehicle.resistance.a, vehicle.resistance.b, vehicle.resistance.c
    k[K_RW_GEAR] = vehicle.axle.wheel_radius / vehicle.axle.gear_ratio
    k[K_J_EQ] = rig.equivalent_inertia
    k[K_GEAR_R] = vehicle.axle.gear_ratio / vehicle.axle.wheel_radius
    k[K_ACC_STD] = s.accelerometer_std
    k[K_BIAS_RW] = settings.bias_walk
    k[K_FORCE_REL] = settings.force_relative_std
    k[K_FORCE_ABS] = settings.force_std
    k[K_CREEP_STD] = settings.creepage_std
    k[K_W_STD] = rig.sensors.motor_speed_noise_std * k[K_RW_GEAR]
    k[K_GPS_V], k[K_GPS_S] = s.gps_speed_std, s.gps_position_std
    k[K_RADAR], k[K_RADAR_REL] = s.radar_speed_std, s.radar_speed_relative_std
    k[K_GATE] = settings.gate
    k[K_ALL_SLIP_AFTER] = ALL_SLIP_AFTER
    k[K_BIAS0] = s.accelerometer_bias
    k[K_CREEP_TAU] = settings.creepage_time
    # no car accelerates (or brakes) faster than all its drives' limits allow: a wheel that does slips
    k[K_A_MAX] = N_AXLES * vehicle.tractive_effort_limit / vehicle.body.mass + ACCELERATION_MARGIN
    # a pulse sensor reads 0 below its resolution and until its second pulse: from standstill at
    # the largest acceleration the rim has run two pulses' length by then
    drive = vehicle.drive
    k[K_PULSE_RIM] = 2.0 * math.pi / drive.tacho_pulses * k[K_RW_GEAR] if drive.tacho_pulses else 0.0
    k[K_V_SILENT] = max(drive.tacho_resolution * k[K_RW_GEAR], math.sqrt(4.0 * k[K_A_MAX] * k[K_PULSE_RIM]))
    # a wheel this near the drives' overspeed is held there by the drive, not the rail: it tells nothing
    k[K_LIMIT_SPEED] = drive.overspeed - 2.0 * drive.overspeed_band
    k[K_R_TOL] = vehicle.axle.wheel_radius_tolerance
    return k


@njit(cache=True, error_model="numpy")
def _update(x, P, H, nu, r, gate, frozen=-1):
    """Update with a scalar measurement of innovation nu, row H, variance r; refused (False)
    beyond the gate (NIS), gate 0 never. State ``frozen`` (>= 0) is considered, not updated: its
    gain is 0 and P follows the Joseph form of that gain, so its doubt still counts."""
    ph = P @ H
    s = H @ ph + r
    if gate > 0.0 and nu * nu / s > gate:
        return False
    gain = ph / s
    if frozen >= 0:
        gain[frozen] = 0.0
        a = np.eye(N_X) - np.outer(gain, H)
        P[:, :] = a @ P @ a.T + r * np.outer(gain, gain)
    for i in range(N_X):
        x[i] += gain[i] * nu
    if frozen < 0:
        for i in range(N_X):
            for j in range(N_X):
                P[i, j] -= gain[i] * ph[j]
    return True


@njit(cache=True, error_model="numpy")
def _scalar_update(x, P, row, z, r, gate):
    """Update with z = x[row] + noise (variance r); the wheels' radius error considered, not
    updated (it is learnt from the wheels alone, coasting: _axle_update)."""
    H = np.zeros(N_X)
    H[row] = 1.0
    return _update(x, P, H, z - x[row], r, gate, X_R)


@njit(cache=True, error_model="numpy")
def _grade_at(g_pos, g_val, s):
    k = 0
    while k + 1 < g_pos.shape[0] and s >= g_pos[k + 1]:
        k += 1
    g = g_val[k]
    return g / math.sqrt(1.0 + g * g)


@njit(cache=True, error_model="numpy")
def _rail_force(w_m, torque, dt, state, k, wheel, rim_acc):
    """(force at the rail [N], the size of the terms that make it [N]) from the drives: torque
    less the axles' own acceleration, the slope of their twice-smoothed speeds (a difference of
    samples is noise); the wheels' rim speeds and accelerations into wheel, rim_acc."""
    f_rail = 0.0
    f_scale = 0.0
    alpha = min(dt / WHEEL_SMOOTHING, 1.0)
    for a in range(N_AXLES):
        if not np.isfinite(state[M_SMOOTH + a]):
            state[M_SMOOTH + a] = state[M_SMOOTH2 + a] = w_m[a]
        wdot = 0.0
        if np.isfinite(w_m[a]):
            state[M_SMOOTH + a] += alpha * (w_m[a] - state[M_SMOOTH + a])
            state[M_SMOOTH2 + a] += alpha * (state[M_SMOOTH + a] - state[M_SMOOTH2 + a])
            wdot = (state[M_SMOOTH + a] - state[M_SMOOTH2 + a]) / WHEEL_SMOOTHING
        if np.isfinite(torque[a]):
            f_rail += (torque[a] - k[K_J_EQ] * wdot) * k[K_GEAR_R]
            f_scale += (abs(torque[a]) + abs(k[K_J_EQ] * wdot)) * k[K_GEAR_R]
        wheel[a] = w_m[a] * k[K_RW_GEAR]
        rim_acc[a] = wdot * k[K_RW_GEAR]
    return f_rail, f_scale


@njit(cache=True, error_model="numpy")
def _propagate(x, P, dt, acc, f_rail, f_scale, grade, k):
    """The predict over dt: on the accelerometer (acc finite) or the force balance."""
    v = x[X_V]
    use_acc = np.isfinite(acc)
    if use_acc:
        # the sensor's white noise per sample, and what the model misses (the gradient's
        # survey, the sensor's scale and mounting) as a density
        a_in = acc - x[X_B] - G * grade
        q_v = (k[K_ACC_STD] * dt) ** 2 + ACC_MODEL_DENSITY**2 * dt
    else:
        # the drives' force over the car's mass, scaled by (1 + m): m, the error of the mass
        # and of the torques, a state that the adhering wheels calibrate
        resist = k[K_DAVIS_A] * math.tanh(v / 0.05) + k[K_DAVIS_B] * v + k[K_DAVIS_C] * v * abs(v)
        a_in = ((1.0 + x[X_M]) * f_rail - resist) / k[K_MASS] - G * grade
        # a drive's torque estimate errs most where its voltage runs out, as a spinning wheel's
        # does; the spin's own term is then as large: both scale the white part
        sd = k[K_FORCE_ABS] + FORCE_WHITE_SHARE * k[K_FORCE_REL] * f_scale / k[K_MASS]
        q_v = sd * sd * dt
    x[X_S] += v * dt + 0.5 * a_in * dt * dt
    x[X_V] += a_in * dt
    # F: position from speed; the bias (accelerometer) or the force's scale (balance) into both
    u = 1.0 if use_acc else 0.0
    f_m = 0.0 if use_acc else f_rail / k[K_MASS]
    F = np.eye(N_X)
    F[X_S, X_V] = dt
    F[X_S, X_B] = -0.5 * dt * dt * u
    F[X_V, X_B] = -dt * u
    F[X_S, X_M] = 0.5 * dt * dt * f_m
    F[X_V, X_M] = dt * f_m
    Pn = F @ P @ F.T
    Pn[X_V, X_V] += q_v
    Pn[X_S, X_S] += q_v * dt * dt / 3.0
    Pn[X_B, X_B] += k[K_BIAS_RW] ** 2 * dt
    # the creepage offset: Gauss-Markov, its spread the creepage's
    decay = math.exp(-dt / k[K_CREEP_TAU])
    x[X_C] *= decay
    Pn[X_C, :] *= decay
    Pn[:, X_C] *= decay
    Pn[X_C, X_C] += k[K_CREEP_STD] ** 2 * (1.0 - decay * decay)
    P[:, :] = Pn


@njit(cache=True, error_model="numpy")
def _usable_wheels(wheel, rim_acc, x, P, k, vals, accs):
    """Sort the wheels: into vals, accs (ascending) those that can tell the car's speed; and
    count those silent (a pulse sensor below its resolution) and those held at the drives'
    overspeed while the car is clearly slower. Returns (usable, silent, at the limit)."""
    v_hi = x[X_V] + 3.0 * math.sqrt(max(P[X_V, X_V], 0.0))
    n_ok = n_silent = n_limit = 0
    for a in np.argsort(wheel):
        if wheel[a] < k[K_V_SILENT] and k[K_PULSE_RIM] > 0.0:
            n_silent += 1
        elif wheel[a] > k[K_LIMIT_SPEED] > v_hi:
            n_limit += 1
        else:
            vals[n_ok], accs[n_ok] = wheel[a], rim_acc[a]
            n_ok += 1
    return n_ok, n_silent, n_limit


@njit(cache=True, error_model="numpy")
def _standstill(x, P, k):
    """Every wheel silent and the car may be as slow: its speed lies in [0, K_V_SILENT], no more
    is known; the estimate kept inside and its sigma wide enough to span that range."""
    x[X_V] = min(max(x[X_V], 0.0), k[K_V_SILENT])
    floor = 0.5 * max(x[X_V], k[K_V_SILENT] - x[X_V])
    if P[X_V, X_V] < floor * floor:
        P[X_V, X_V] = floor * floor


@njit(cache=True, error_model="numpy")
def _axle_update(x, P, wheel, rim_acc, f_rail, grade, dt, t, use_acc, state, k):
    """The axles' measurement: the slowest usable wheel in traction, the fastest in braking, the
    middle coasting; refused while it runs away, beyond the gate, and, when the wheels agree,
    beyond what the filter can have drifted. Returns 1.0 if taken."""
    vals = np.empty(N_AXLES)
    accs = np.empty(N_AXLES)
    n_ok, n_silent, n_limit = _usable_wheels(wheel, rim_acc, x, P, k, vals, accs)
    sense = 1.0 if f_rail > 0.02 * k[K_MASS] else (-1.0 if f_rail < -0.02 * k[K_MASS] else 0.0)
    v = x[X_V]
    if use_acc:
        a_err = RELOCK_DRIFT * k[K_BIAS0] + ACC_MODEL_DENSITY
    else:
        a_err = k[K_FORCE_ABS] + k[K_FORCE_REL] * abs(f_rail) / k[K_MASS]
    if n_ok == 0:
        if n_silent == N_AXLES and v - 3.0 * math.sqrt(P[X_V, X_V]) < k[K_V_SILENT]:
            _standstill(x, P, k)
            state[M_SLIP_TIME] = state[M_REFUSED_TIME] = state[M_DRIFT] = 0.0
            return 1.0
        state[M_REFUSED_TIME] += dt
        state[M_DRIFT] += a_err * dt
        state[M_SLIP_TIME] += dt  # every wheel locked (silent at speed) or held at the overspeed
        return 0.0
    j = 0 if sense > 0.0 else (n_ok - 1 if sense < 0.0 else (n_ok - 1) // 2)
    z = vals[j] if sense != 0.0 or n_ok % 2 == 1 else 0.5 * (vals[j] + vals[j + 1])
    z_acc = accs[j]
    if k[K_PULSE_RIM] > 0.0:
        period = k[K_PULSE_RIM] / max(z, k[K_V_SILENT])
        if t - state[M_AXLE_T] < period and state[M_REFUSED_TIME] == 0.0:
            return 1.0  # a pulse sensor tells nothing new between its pulses: one update per period
        z += z_acc * 0.5 * period  # a period meter's reading is the mean over its last period: half of one ago
    # the wheel chosen runs up (or down) faster than the car can: every wheel slips (a pulse
    # sensor's first readings from standstill are steps, not accelerations)
    runaway = abs(z_acc) > k[K_A_MAX] + G * abs(grade) and z > 2.0 * k[K_V_SILENT]
    # z = v (1 + c + r): the creepage's offset c a state (its mean follows the force), the
    # wheels' radius error r another (constant: learnt only coasting, while GPS or radar tell v),
    # the rest white (the encoders' noise, a pulse sensor's lag over its period)
    gain = 1.0 + x[X_C] + x[X_R]
    H = np.zeros(N_X)
    H[X_V] = gain
    H[X_C] = v
    H[X_R] = v
    sd = k[K_W_STD] + 0.01 + (0.5 * k[K_A_MAX] * k[K_PULSE_RIM] / max(z, k[K_V_SILENT]))
    nu = z - gain * v
    learn = sense == 0.0 and t - state[M_ABSOLUTE_T] <= RADIUS_TRUST_TIME and v > 5.0 * k[K_V_SILENT]
    frozen = -1 if learn else X_R
    agree = n_limit == 0 and vals[n_ok - 1] - vals[0] < RELOCK_SPREAD[0] + RELOCK_SPREAD[1] * abs(z)
    accepted = not runaway and _update(x, P, H, nu, sd * sd, k[K_GATE], frozen)
    drift2 = state[M_DRIFT] ** 2
    if (
        not accepted
        and agree
        and state[M_REFUSED_TIME] >= RELOCK_AFTER
        and nu * nu <= k[K_GATE] * (H @ P @ H + sd * sd + drift2)
    ):
        # refused for long while every wheel agrees, within what the filter can have drifted:
        # the wheels adhere and the filter is off (a re-adhesion it did not follow)
        P[X_V, X_V] += drift2
        accepted = _update(x, P, H, nu, sd * sd, 0.0, frozen)
    if accepted:
        state[M_AXLE_T] = t
        x[X_R] = min(max(x[X_R], -k[K_R_TOL]), k[K_R_TOL])
        state[M_SLIP_TIME] = state[M_REFUSED_TIME] = state[M_DRIFT] = 0.0
        return 1.0
    state[M_REFUSED_TIME] += dt
    state[M_DRIFT] += a_err * dt
    # refused: all the wheels off to one side of the car's speed? (with the brakes released by
    # wheel-slide protection the drives' force says neither traction nor braking)
    margin = 3.0 * math.sqrt(P[X_V, X_V] + (k[K_CREEP_STD] ** 2 + P[X_R, X_R]) * v * v + sd * sd)
    slip_side = runaway or vals[0] - v > margin or v - vals[n_ok - 1] > margin
    state[M_SLIP_TIME] = state[M_SLIP_TIME] + dt if slip_side or n_limit > 0 else 0.0
    return 0.0


@njit(cache=True, error_model="numpy")
def run_vehicle_speed(t, w_m, torque, gps_v, gps_s, radar, acc, g_pos, g_val, x, P, state, k, out):
    """The filter over samples: w_m (N, 4) motor speeds [rad/s], torque (N, 4) the drives'
    torques [N m], gps_v, gps_s, radar, acc (N) the car's sensors (NaN: none); x, P the state
    (X_*) updated in place; state the filter's memory (M_*, :func:`new_memory`); out (N, N_OUT)."""
    # the caller holds every array for the call: uncounted, they cost no atomic operations (adhesion.borrowed)
    t, w_m, torque, gps_v, gps_s, radar, acc, g_pos, g_val, x, P, state, k, out = borrowed(
        (t, w_m, torque, gps_v, gps_s, radar, acc, g_pos, g_val, x, P, state, k, out)
    )
    wheel = np.empty(N_AXLES)
    rim_acc = np.empty(N_AXLES)
    for n in range(t.shape[0]):
        dt = t[n] - state[M_LAST_T] if np.isfinite(state[M_LAST_T]) else 0.0
        f_rail, f_scale = _rail_force(w_m[n], torque[n], dt, state, k, wheel, rim_acc)
        state[M_LAST_T] = t[n]
        grade = _grade_at(g_pos, g_val, x[X_S])
        if dt > 0.0:
            _propagate(x, P, dt, acc[n], f_rail, f_scale, grade, k)
        if np.isfinite(gps_v[n]):
            _scalar_update(x, P, X_V, gps_v[n], k[K_GPS_V] ** 2, 0.0)
            state[M_ABSOLUTE_T] = t[n]
        if np.isfinite(gps_s[n]):
            _scalar_update(x, P, X_S, gps_s[n], k[K_GPS_S] ** 2, 0.0)
        if np.isfinite(radar[n]):
            sd = k[K_RADAR] + k[K_RADAR_REL] * abs(x[X_V])
            _scalar_update(x, P, X_V, radar[n], sd * sd, 0.0)
            state[M_ABSOLUTE_T] = t[n]
        used = 0.0
        if np.all(np.isfinite(wheel)):
            used = _axle_update(x, P, wheel, rim_acc, f_rail, grade, dt, t[n], np.isfinite(acc[n]), state, k)
        # the accelerometer's bias lies within the bound its maker states, whatever pulled it
        x[X_B] = min(max(x[X_B], -k[K_BIAS0]), k[K_BIAS0])
        row = out[n]
        row[0] = x[X_V]
        row[1] = math.sqrt(max(P[X_V, X_V], 0.0))
        row[2] = x[X_S]
        row[3] = math.sqrt(max(P[X_S, X_S], 0.0))
        row[4] = x[X_B]
        row[5] = 1.0 if state[M_SLIP_TIME] >= k[K_ALL_SLIP_AFTER] else 0.0
        row[6] = used
        row[7] = 0.0 if np.isfinite(acc[n]) else 1.0
        row[8] = x[X_R]
        row[9] = math.sqrt(max(P[X_R, X_R], 0.0))


def estimate_vehicle_speed(
    rec,
    vehicle: Vehicle,
    gradient_positions=None,
    gradients=None,
    settings: VehicleSpeedSettings | None = None,
    initial_position: float | None = None,
) -> dict[str, np.ndarray]:
    """The car's speed, position and their standard deviations over a vehicle recording
    (docs/VEHICLE.md), from the columns it has and the settings allow; a dict of OUT_NAMES
    columns and ``t``. The line's gradient profile (positions [m], rise over run) is route
    knowledge; level track without it. initial_position [m]: where the run starts, if known."""
    from adhesion.vehicle_sim import axle_column

    settings = settings or VehicleSpeedSettings()
    t = np.asarray(rec["t"], float)
    n = len(t)

    def column(name, use=True):
        return np.asarray(rec[name], float) if use and name in rec else np.full(n, np.nan)

    w_m = np.column_stack([column(axle_column(a + 1, "omega_motor"), settings.use_axles) for a in range(N_AXLES)])
    # the drives' own torque estimates, else their commands (which the voltage limit can leave unmet)
    torque = np.column_stack(
        [
            column(axle_column(a + 1, "t_e_drive" if axle_column(a + 1, "t_e_drive") in rec else "t_e_command"))
            for a in range(N_AXLES)
        ]
    )
    gps_v = column("gps_speed", settings.use_gps)
    gps_s = column("gps_position", settings.use_gps)
    radar = column("radar_speed", settings.use_radar)
    acc = column("acceleration", settings.use_accelerometer)
    g_pos = np.asarray([0.0] if gradient_positions is None else gradient_positions, float)
    g_val = np.asarray([0.0] if gradients is None else gradients, float)
    k = filter_constants(vehicle, settings)
    x, P = initial_state(w_m, gps_v, gps_s, radar, vehicle, settings, initial_position)
    state = new_memory()
    out = np.empty((n, N_OUT))
    run_vehicle_speed(t, w_m, torque, gps_v, gps_s, radar, acc, g_pos, g_val, x, P, state, k, out)
    cols = {"t": t}
    cols.update({name: out[:, i] for i, name in enumerate(OUT_NAMES)})
    return cols


def initial_state(
    w_m, gps_v, gps_s, radar, vehicle: Vehicle, settings: VehicleSpeedSettings, initial_position: float | None = None
):
    """The first sample's: speed from the radar, else the median wheel, else GPS; position as
    given (a balise, the timetable's start: INITIAL_POSITION_STD), else the first GPS fix, else
    0 with a kilometre's doubt; the bias within the sensor's bound."""
    x = np.zeros(N_X)
    P = np.zeros((N_X, N_X))
    r_gear = vehicle.axle.wheel_radius / vehicle.axle.gear_ratio
    wheel = np.nanmedian(w_m[0]) * r_gear if np.isfinite(w_m[0]).any() else np.nan
    for v, sd in ((radar[0], 0.1), (wheel, 0.5), (gps_v[0], 0.2), (0.0, 30.0)):
        if np.isfinite(v):
            x[X_V], P[X_V, X_V] = v, sd * sd
            break
    if initial_position is not None:
        x[X_S], P[X_S, X_S] = initial_position, INITIAL_POSITION_STD**2
    elif np.isfinite(gps_s[0]):
        x[X_S], P[X_S, X_S] = gps_s[0], vehicle.sensors.gps_position_std**2
    else:
        x[X_S], P[X_S, X_S] = 0.0, 1e6
    P[X_B, X_B] = vehicle.sensors.accelerometer_bias**2
    P[X_C, X_C] = settings.creepage_std**2
    P[X_R, X_R] = vehicle.axle.wheel_radius_tolerance**2
    P[X_M, X_M] = settings.force_relative_std**2
    return x, P
