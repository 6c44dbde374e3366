"""The rig without its roller encoder (thesis z3): the roller's speed from the motor's side and
the load, and what the contact can then be said to be.

The thesis's z3 filter integrates the roller's speed from the creep force it believes in, and
drifts. The vehicle's idea (adhesion.estimators.vehicle_speed) gives it a footing: a Kalman
filter on the two bodies and what links them,

    J_eq dw_m/dt = T_e (1 + m) - F r / i       the motor and wheelset (T_e the drive's torque)
    J_r  dw_r/dt = R_r F - T_load              the roller
    x = [w_m, w_r, F, f, m, a, b]

F the force at the rims (both contacts, a random walk: the wheel's speed tells it, no speed is
differentiated), m the error of the torque's scale (learnt while the wheel adheres), and

- **the load model**: the load torque read is a + b w_r by the DC generator's law (b = belt^2
  k_phi^2 / (R_a + R_L) to its tolerance; a, bearing drag and brushes). With the test's load
  resistance given, the load read tells the roller's speed in a slip; without it, or with the
  generator disconnected, it only enters the balance (a load that does not depend on the speed
  tells nothing of it);
- **adhesion**: while the wheel adheres, w_m r / i = R_r w_r (1 + c). The creepage c of an
  adhering wheel lies between the file's curve's linear part (any mu0) and the peak of the
  softest curve that just carries the force (mu0 = mu_used, the least falling friction of a
  contaminant); c = low + f (high - low), and the state is f, the creepage's place in that
  range: slow (where a curve puts an adhering wheel stays put from one force to the next), its
  prior the range's middle with a sigma of RANGE_SPREAD. So the range's systematic is carried
  across operating points rather than averaged away. The link is refused while the wheel runs
  away from the locked pair's acceleration (the slip test) or beyond the gate; after a slip it
  is taken back within the creepage's spread, or after RELOCK_AFTER of a steady gap that the
  load does not contradict (the filter then admits it was off).

In a slip the roller's speed rests on the balance and the load, its sigma growing as they
allow; the creepage is then told (several per cent against a sigma of a few tenths), while in
adhesion it is known no better than its range, and mu0 follows
adhesion.contact_state's rules (a lower bound in adhesion, an interval in a slip). A wheel that
slips from the first sample on, with no load that depends on the speed, cannot be told from
one that adheres: nothing in the signals separates them.

:func:`run_roller_speed` is compiled, per sample; :func:`estimate_roller_speed` takes arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from adhesion.borrowed import borrowed
from adhesion.contact import optimum_creepage_scalar, polach_creep_force
from adhesion.contact_state import SlipFrictionSettings, contact_state
from adhesion.detect import ConditionSettings
from adhesion.params import Rig
from adhesion.plant import P_STIFF, plant_parameters
from adhesion.tables import check_fields, spec

X_WM, X_WR, X_F, X_C, X_M, X_A, X_B, N_X = range(8)
(K_J_R, K_R_R, K_RW_GEAR, K_J_EQ, K_GEAR_R, K_TORQUE_STD, K_FORCE_WALK, K_CREEP_STD, K_CREEP_TAU, K_WM_STD,
 K_LINK_STD, K_LOAD_ABS, K_LOAD_REL, K_GATE, K_STEADY, K_A_WALK, K_B_WALK, K_M_WALK, K_USE_LOAD, K_A_MARGIN,
 K_LIN_SLOPE, K_FN, K_STIFF, K_KA, K_KS, K_DECAY, K_D_HIGH, K_CONTACTS, K_ROLLER_Q, N_K) = range(30)  # fmt: skip
# Polach's reduction factors of the softest contaminant's curve (k_A, k_S of the file are the stiffest)
SOFT_K_A, SOFT_K_S = 0.6, 0.2
OUT_NAMES = ("omega_roller", "omega_roller_std", "omega_motor", "force", "force_std", "load_offset", "load_slope",
             "load_slope_std", "torque_scale_error", "wheel_used", "force_smooth")  # fmt: skip
N_OUT = len(OUT_NAMES)
(M_REFUSED_TIME, M_LAST_T, M_GAP, M_GAP_SLOPE, M_WHEEL1, M_WHEEL2, M_LOCK1, M_LOCK2, M_LOW, M_HIGH, M_COUNT,
 M_FORCE1, M_FORCE2, N_MEMORY) = range(14)  # fmt: skip
FORCE_SMOOTHING = 0.005  # s, each of two stages: the rims' force as adhesion reads it (the state is a random walk)
MAX_ADHESION_CREEPAGE = 0.05  # beyond, a wheel slips whatever the curve (and at a crawl the peak runs off)
# the creepage's sigma per width of its range: its ends within 1.5 sigma of the middle (a
# uniform's is 0.29; the rest for the torque's and the curve's errors besides)
RANGE_SPREAD = 0.35
RANGE_EVERY = 64  # samples between two searches of the creepage's range (the curve's peak)
# s, of the wheel's speed whose slope is its acceleration, and of the locked pair's acceleration
# (the same two stages: both lag alike behind a torque step)
ACCELERATION_SMOOTHING = 0.003
# the most of the roller's sigma that lets a wheel back after a slip: a share of its speed and
# a floor (rad/s, the speeds' noise at a crawl)
RETAKE_SHARE, RETAKE_FLOOR = 0.02, 0.05
CLAMP_MU = 0.02  # adhesion used beyond which the force's sign is the creepage's
RELOCK_AFTER = 0.5  # s of the wheel refused while its gap to the roller holds steady
GAP_SMOOTHING = 0.05  # s, of the wheel-roller gap whose slope tells a steady gap


@dataclass(frozen=True)
class RollerSpeedSettings:
    """The filter's noise model (units as named)."""

    creepage_std: float = spec(0.002, unit="-", gt=0.0)  # of the creepage beside its range (the radii's tolerance)
    creepage_time: float = spec(100.0, unit="s", gt=0.0)  # correlation time of the creepage's place in its range
    torque_relative_std: float = spec(0.1, unit="-", ge=0.0)  # of the drive's torque estimate (its scale: m)
    torque_std: float = spec(0.05, unit="N m", ge=0.0)  # white, of the drive's torque
    # what the roller's balance misses (drag, the torque estimate's own errors, a shaft's
    # twist): a torque density on it, that its speed's sigma grows by while the wheel slips
    roller_torque_density: float = spec(0.2, unit="N m/sqrt(Hz)", ge=0.0)
    torque_scale_walk: float = spec(0.01, unit="1/sqrt(s)", ge=0.0)  # of m (the motor heating, its load)
    force_walk: float = spec(2000.0, unit="N/sqrt(s)", gt=0.0)  # how fast the rims' force may change
    link_std: float = spec(0.01, unit="rad/s", gt=0.0)  # of the adhesion link, beyond the creepage
    load_std: float = spec(0.01, unit="N m", gt=0.0)  # of a load torque reading (the clamp's 2 mA and noise)
    load_relative_std: float = spec(0.01, unit="-", ge=0.0)  # of a reading, white (the generator's ripple)
    # the generator's load resistance as the test set it (None: not known; inf: disconnected):
    # with it, the load read tells the roller's speed; without, it only enters the balance
    load_resistance: float | None = spec(None, unit="ohm", ge=0.0, finite=False)
    load_model_std: float = spec(0.05, unit="-", gt=0.0)  # of the law's slope: resistances' tolerance, heating
    drag_std: float = spec(0.5, unit="N m", gt=0.0)  # of the law's offset (bearings, brushes)
    load_walk: float = spec(0.003, unit="1/sqrt(s)", ge=0.0)  # relative random walk of a and b (heating)
    steady_gap: float = spec(0.5, unit="m/s^2", gt=0.0)  # the gap's slope below which it holds steady
    # the largest D of a contaminant: the least falling friction, the farthest peak
    residual_ratio_high: float = spec(0.7, unit="-", gt=0.0, le=1.0)
    # the wheel's acceleration off the locked pair's by more than this: it runs away (slips)
    acceleration_margin: float = spec(0.3, unit="m/s^2", gt=0.0)
    gate: float = spec(9.0, unit="-", gt=0.0)  # NIS beyond which the link or a load reading is refused
    use_load: bool = True

    def __post_init__(self):
        check_fields(self, "roller_speed")


def filter_constants(rig: Rig, settings: RollerSpeedSettings) -> np.ndarray:
    g = rig.geometry
    k = np.zeros(N_K)
    k[K_J_R] = rig.mass.roller_inertia
    k[K_R_R] = g.roller_radius
    k[K_RW_GEAR] = g.wheel_radius / g.gear_ratio
    k[K_J_EQ] = rig.equivalent_inertia
    k[K_GEAR_R] = g.gear_ratio / g.wheel_radius
    k[K_TORQUE_STD] = settings.torque_std
    k[K_FORCE_WALK] = settings.force_walk
    k[K_CREEP_STD] = settings.creepage_std
    k[K_CREEP_TAU] = settings.creepage_time
    k[K_WM_STD] = rig.sensors.motor_speed_noise_std
    k[K_LINK_STD] = settings.link_std
    k[K_LOAD_ABS] = settings.load_std
    k[K_LOAD_REL] = settings.load_relative_std
    k[K_GATE] = settings.gate
    k[K_STEADY] = settings.steady_gap / g.roller_radius
    k[K_A_WALK] = settings.load_walk * settings.drag_std
    k[K_B_WALK] = settings.load_walk
    k[K_M_WALK] = settings.torque_scale_walk
    k[K_ROLLER_Q] = (settings.roller_torque_density / rig.mass.roller_inertia) ** 2
    # the load's reading tells the speed by the generator's law, where there is one to use
    b = rig.load.torque_coefficient(settings.load_resistance) if settings.load_resistance is not None else 0.0
    k[K_USE_LOAD] = 1.0 if settings.use_load and b > 0.0 else 0.0
    k[K_A_MARGIN] = settings.acceleration_margin / g.roller_radius
    p = plant_parameters(rig)
    k[K_FN], k[K_STIFF] = rig.mass.normal_force, p[P_STIFF]
    # the range's far end on the softest curve a contaminant may have
    k[K_KA], k[K_KS] = min(rig.creep.k_a, SOFT_K_A), min(rig.creep.k_s, SOFT_K_S)
    k[K_DECAY] = rig.creep.friction_decay
    k[K_D_HIGH] = settings.residual_ratio_high
    k[K_CONTACTS] = g.contacts
    # a contact's force per unit creepage on the curve's linear part (mu0 drops out there)
    tiny = 1e-6
    k[K_LIN_SLOPE] = (
        polach_creep_force(tiny, 1.0, 1.0, 1.0, k[K_FN], k[K_STIFF], rig.creep.k_a, rig.creep.k_s, 0.0) / tiny
    )
    return k


@njit(cache=True, error_model="numpy")
def _update(x, P, H, nu, r, gate, consider=False):
    """Update with a scalar measurement (innovation nu, row H, variance r); refused beyond the
    gate (NIS; 0: never). consider: the slow parameters (m, a, b) keep their values and
    variances (a Schmidt update), their correlations carried. True if taken."""
    ph = P @ H
    s = H @ ph + r
    if gate > 0.0 and nu * nu / s > gate:
        return False
    gain = ph / s
    if consider:
        gain[X_M] = gain[X_A] = gain[X_B] = 0.0
    n = x.shape[0]
    for i in range(n):
        x[i] += gain[i] * nu
    # P - K H P - P H' K' + K s K' (Joseph-free: exact for the optimal and the Schmidt gain)
    for i in range(n):
        for j in range(n):
            P[i, j] += -gain[i] * ph[j] - ph[i] * gain[j] + gain[i] * s * gain[j]
    return True


@njit(cache=True, error_model="numpy")
def _propagate(x, P, dt, t_e, t_load, state, k):
    """The predict over dt by the two bodies' balances (explicit Euler: dt is a sample)."""
    w_r, force, m = x[X_WR], x[X_F], x[X_M]
    load = t_load if np.isfinite(t_load) else x[X_A] + x[X_B] * w_r
    x[X_WM] += (t_e * (1.0 + m) - force / k[K_GEAR_R]) / k[K_J_EQ] * dt
    x[X_WR] += (k[K_R_R] * force - load) / k[K_J_R] * dt
    F = np.eye(N_X)
    F[X_WM, X_F] = -dt / (k[K_GEAR_R] * k[K_J_EQ])
    F[X_WM, X_M] = dt * t_e / k[K_J_EQ]
    F[X_WR, X_F] = dt * k[K_R_R] / k[K_J_R]
    if not np.isfinite(t_load):
        F[X_WR, X_WR] -= dt * x[X_B] / k[K_J_R]
        F[X_WR, X_A] = -dt / k[K_J_R]
        F[X_WR, X_B] = -dt * w_r / k[K_J_R]
    # the creepage's place in the range the force allows: a fraction f, slow Gauss-Markov about
    # the middle (where a curve puts an adhering wheel stays put from one force to the next)
    _creepage_range(x, state, k)
    decay = math.exp(-dt / k[K_CREEP_TAU])
    x[X_C] = 0.5 + decay * (x[X_C] - 0.5)
    F[X_C, X_C] = decay
    Pn = F @ P @ F.T
    Pn[X_WM, X_WM] += (k[K_TORQUE_STD] / k[K_J_EQ]) ** 2 * dt
    Pn[X_WR, X_WR] += k[K_ROLLER_Q] * dt
    Pn[X_F, X_F] += k[K_FORCE_WALK] ** 2 * dt
    Pn[X_C, X_C] += RANGE_SPREAD**2 * (1.0 - decay * decay)
    Pn[X_M, X_M] += k[K_M_WALK] ** 2 * dt
    Pn[X_A, X_A] += k[K_A_WALK] ** 2 * dt
    Pn[X_B, X_B] += (k[K_B_WALK] * max(abs(x[X_B]), 0.1)) ** 2 * dt
    P[:, :] = Pn


@njit(cache=True, error_model="numpy")
def _load_update(x, P, t_load, k):
    """The load torque read, a + b w_r by the generator's law: always taken, for it is what
    tells the speed in a slip, when it disagrees with the wheel most."""
    H = np.zeros(N_X)
    H[X_WR] = x[X_B]
    H[X_A] = 1.0
    H[X_B] = x[X_WR]
    sd = k[K_LOAD_ABS] + k[K_LOAD_REL] * abs(t_load)
    _update(x, P, H, t_load - (x[X_A] + x[X_B] * x[X_WR]), sd * sd, 0.0)
    x[X_B] = max(x[X_B], 0.0)  # a load torque that falls as the roller speeds up is no load


@njit(cache=True, error_model="numpy")
def _load_agrees(x, P, w_wheel, t_load, state, k):
    """Whether the load model leaves the roller at w_wheel possible (3 sigma), or cannot tell."""
    b = x[X_B]
    if not np.isfinite(t_load) or k[K_USE_LOAD] == 0.0 or b * b < 9.0 * P[X_B, X_B]:
        return True
    w_load = (t_load - x[X_A]) / b
    sd = k[K_LOAD_ABS] + k[K_LOAD_REL] * abs(t_load)
    var = (P[X_A, X_A] + w_load * w_load * P[X_B, X_B] + 2.0 * w_load * P[X_A, X_B] + sd * sd) / (b * b)
    width = state[M_HIGH] - state[M_LOW]
    return abs(w_wheel - w_load) < 3.0 * math.sqrt(var + P[X_C, X_C] * (w_wheel * width) ** 2)


@njit(cache=True, error_model="numpy")
def _creepage_range(x, state, k):
    """The creepage an adhering wheel may run at with the force it carries (into state
    M_LOW, M_HIGH): from the file's curve's linear part (any mu0) up to the peak of the curve that
    just carries it (mu0 = mu_used, the softest shape and least falling friction of a
    contaminant), searched every
    RANGE_EVERY samples (the force and speed change little between)."""
    # on the smoothed force: the state's is a random walk, and its noise would move the range
    force = state[M_FORCE2] if np.isfinite(state[M_FORCE2]) else x[X_F]
    f_contact = abs(force) / k[K_CONTACTS]
    low = f_contact / k[K_LIN_SLOPE]
    state[M_COUNT] -= 1.0
    if state[M_COUNT] <= 0.0 or not np.isfinite(state[M_HIGH]):
        state[M_COUNT] = RANGE_EVERY
        mu = max(f_contact / k[K_FN], 0.005)
        speed = max(abs(x[X_WR]) * k[K_R_R], 0.05)
        state[M_HIGH] = optimum_creepage_scalar(
            speed, mu, k[K_D_HIGH], k[K_FN], k[K_STIFF], k[K_KA], k[K_KS], k[K_DECAY]
        )
    state[M_HIGH] = min(state[M_HIGH], MAX_ADHESION_CREEPAGE)
    state[M_LOW] = low
    return low, max(state[M_HIGH], low)


@njit(cache=True, error_model="numpy")
def prime(x, P, state, k):
    """Before the first sample: the creepage anywhere in its range (the fraction f at its middle)."""
    _creepage_range(x, state, k)
    x[X_C] = 0.5
    P[X_C, :] = 0.0
    P[:, X_C] = 0.0
    P[X_C, X_C] = RANGE_SPREAD**2


@njit(cache=True, error_model="numpy")
def _creepage_of(x, state):
    """The creepage (signed) the fraction f gives in the current range, and d creepage / d f."""
    force = state[M_FORCE2] if np.isfinite(state[M_FORCE2]) else x[X_F]
    sign = -1.0 if force < 0.0 else 1.0
    width = state[M_HIGH] - state[M_LOW]
    return sign * (state[M_LOW] + x[X_C] * width), sign * width


@njit(cache=True, error_model="numpy")
def _smooth_twice(state, first, value, alpha):
    """Two first-order stages in state[first] and state[first + 1] (each M_*1 with its M_*2 next
    to it), started at the first value; alpha = dt / tau of each."""
    if not np.isfinite(state[first]):
        state[first] = state[first + 1] = value
    state[first] += alpha * (value - state[first])
    state[first + 1] += alpha * (state[first] - state[first + 1])


@njit(cache=True, error_model="numpy")
def _runaway(x, t_e, t_load, w_m, dt, state, k):
    """Whether the wheel accelerates off what it and the roller would do locked together,
    ((i R_r / r) T_e (1 + m) - T_load) / (J_r + J_eq (i R_r / r)^2), by more than the margin
    (roller terms): the acceleration test of a slip, on the slopes of twice-smoothed signals."""
    n_ratio = k[K_R_R] / k[K_RW_GEAR]  # motor speed per roller speed, locked
    load = t_load if np.isfinite(t_load) else x[X_A] + x[X_B] * x[X_WR]
    a_lock = (n_ratio * t_e * (1.0 + x[X_M]) - load) / (k[K_J_R] + k[K_J_EQ] * n_ratio * n_ratio)
    alpha = min(dt / ACCELERATION_SMOOTHING, 1.0)
    _smooth_twice(state, M_WHEEL1, w_m, alpha)
    _smooth_twice(state, M_LOCK1, a_lock, alpha)
    wheel_acc = (state[M_WHEEL1] - state[M_WHEEL2]) / ACCELERATION_SMOOTHING / n_ratio
    return abs(wheel_acc - state[M_LOCK2]) > k[K_A_MARGIN]


@njit(cache=True, error_model="numpy")
def _link_update(x, P, runaway, t_load, dt, state, k):
    """Adhesion: the wheel's rim at the roller's surface within the creepage, unless the wheel
    runs away. 1.0 if taken."""
    ratio = k[K_RW_GEAR] / k[K_R_R]
    creepage, slope = _creepage_of(x, state)
    gain = 1.0 + creepage
    H = np.zeros(N_X)
    H[X_WM] = ratio
    H[X_WR] = -gain
    H[X_C] = -x[X_WR] * slope
    gap = ratio * x[X_WM] - gain * x[X_WR]
    nu = -gap
    # the link's own noise and the creepage's base (the radii's tolerance)
    r = k[K_LINK_STD] ** 2 + (k[K_CREEP_STD] * x[X_WR]) ** 2
    # the gap's slope (of its smoothed value): steady in adhesion and in a settled slip alike
    if not np.isfinite(state[M_GAP]):
        state[M_GAP], state[M_GAP_SLOPE] = gap, 0.0
    alpha = min(dt / GAP_SMOOTHING, 1.0)
    previous = state[M_GAP]
    state[M_GAP] += alpha * (gap - state[M_GAP])
    if dt > 0.0:
        state[M_GAP_SLOPE] += alpha * ((state[M_GAP] - previous) / dt - state[M_GAP_SLOPE])
    # coming out of a slip the torque's scale and the load's law are held (considered, not
    # moved): a wheel taken back a little early must not teach them the slip's gap
    consider = state[M_REFUSED_TIME] > 0.0
    # ... and taken back only where it meets the roller within the creepage's spread and a
    # share of the speed, however wide the roller's sigma has grown (else by the relock below):
    # a wheel still slipping may, for an instant, accelerate as the locked pair would
    retake = min(P[X_WR, X_WR], (RETAKE_SHARE * x[X_WR]) ** 2 + RETAKE_FLOOR**2)
    near = not consider or nu * nu < k[K_GATE] * (r + P[X_C, X_C] * (x[X_WR] * slope) ** 2 + retake)
    accepted = not runaway and near and _update(x, P, H, nu, r, k[K_GATE], consider)
    if accepted:
        x[X_C] = min(max(x[X_C], 0.0), 1.0)  # the creepage within its range
    steady = not runaway and abs(state[M_GAP_SLOPE]) < k[K_STEADY]
    if (
        not accepted
        and steady
        and state[M_REFUSED_TIME] >= RELOCK_AFTER
        and _load_agrees(x, P, ratio * x[X_WM], t_load, state, k)
    ):
        # refused for long while the gap holds: the wheel adheres and the filter is off (a
        # re-adhesion it did not follow): the roller's variance covers the gap
        P[X_WR, X_WR] += gap * gap
        accepted = _update(x, P, H, nu, r, 0.0, True)
    if accepted:
        state[M_REFUSED_TIME] = 0.0
        return 1.0
    state[M_REFUSED_TIME] += dt
    return 0.0


@njit(cache=True, error_model="numpy")
def run_roller_speed(t, w_m, t_e, t_load, x, P, state, k, out):
    """The filter over samples: w_m (N) motor speed [rad/s], t_e (N) the drive's torque [N m],
    t_load (N) the load torque read [N m] (NaN: none); x, P the state (X_*) updated in place;
    state the filter's memory (M_*, :func:`new_memory`); out (N, N_OUT)."""
    # the caller holds every array for the call: uncounted, they cost no atomic operations (adhesion.borrowed)
    t, w_m, t_e, t_load, x, P, state, k, out = borrowed((t, w_m, t_e, t_load, x, P, state, k, out))
    for n in range(t.shape[0]):
        dt = t[n] - state[M_LAST_T] if np.isfinite(state[M_LAST_T]) else 0.0
        state[M_LAST_T] = t[n]
        if dt > 0.0 and np.isfinite(t_e[n]):
            _propagate(x, P, dt, t_e[n], t_load[n], state, k)
        if np.isfinite(w_m[n]):
            H = np.zeros(N_X)
            H[X_WM] = 1.0
            _update(x, P, H, w_m[n] - x[X_WM], k[K_WM_STD] ** 2, 0.0)
        if k[K_USE_LOAD] != 0.0 and np.isfinite(t_load[n]):
            _load_update(x, P, t_load[n], k)
        used = 0.0
        if np.isfinite(w_m[n]) and np.isfinite(t_e[n]):
            runaway = _runaway(x, t_e[n], t_load[n], w_m[n], dt, state, k)
            used = _link_update(x, P, runaway, t_load[n], dt, state, k)
        row = out[n]
        row[0] = x[X_WR]
        row[1] = math.sqrt(max(P[X_WR, X_WR], 0.0))
        row[2] = x[X_WM]
        row[3] = x[X_F]
        row[4] = math.sqrt(max(P[X_F, X_F], 0.0))
        row[5] = x[X_A]
        row[6] = x[X_B]
        row[7] = math.sqrt(max(P[X_B, X_B], 0.0))
        row[8] = x[X_M]
        row[9] = used
        _smooth_twice(state, M_FORCE1, x[X_F], min(dt / FORCE_SMOOTHING, 1.0))
        row[10] = state[M_FORCE2]


def new_memory() -> np.ndarray:
    m = np.full(N_MEMORY, np.nan)
    m[M_REFUSED_TIME] = m[M_COUNT] = 0.0
    return m


def initial_state(
    w_m0: float, t_e0: float, t_load0: float, rig: Rig, settings: RollerSpeedSettings
) -> tuple[np.ndarray, np.ndarray]:
    """With the generator's law and a load read, the roller at the speed the load gives; else at
    the wheel's (within a creepage of a few per cent: a wheel that slips from the first sample
    on cannot be told from one that adheres without a load that depends on the speed). The
    force, what the torque would hold steady, with a doubt as large."""
    g = rig.geometry
    x = np.zeros(N_X)
    P = np.zeros((N_X, N_X))
    w_m0 = w_m0 if math.isfinite(w_m0) else 0.0
    x[X_WM], P[X_WM, X_WM] = w_m0, rig.sensors.motor_speed_noise_std**2
    x[X_WR] = w_m0 * g.wheel_radius / (g.gear_ratio * g.roller_radius)
    P[X_WR, X_WR] = (0.03 * abs(x[X_WR]) + 0.5) ** 2
    torque = t_e0 if math.isfinite(t_e0) else 0.0
    x[X_F] = torque * g.gear_ratio / g.wheel_radius
    P[X_F, X_F] = (0.5 * abs(x[X_F]) + 20.0) ** 2
    P[X_C, X_C] = RANGE_SPREAD**2  # the creepage's place in its range (prime sets it again)
    P[X_M, X_M] = settings.torque_relative_std**2
    P[X_A, X_A] = settings.drag_std**2
    if settings.load_resistance is None:
        return x, P
    b = rig.load.torque_coefficient(settings.load_resistance)
    x[X_B], P[X_B, X_B] = b, (settings.load_model_std * b) ** 2
    if b > 0.0 and math.isfinite(t_load0):
        x[X_WR] = t_load0 / b
        P[X_WR, X_WR] = (x[X_WR] * settings.load_model_std) ** 2 + (settings.drag_std / b) ** 2
    return x, P


def estimate_roller_speed(
    t, omega_motor, t_e, t_load, rig: Rig, settings: RollerSpeedSettings | None = None
) -> dict[str, np.ndarray]:
    """OUT_NAMES columns (and ``t``) over samples: times [s], the motor's speed [rad/s], the
    drive's torque [N m] (an estimate from the currents, or the command), the load torque read
    [N m] (None or NaN: not measured)."""
    settings = settings or RollerSpeedSettings()
    t = np.ascontiguousarray(t, float)
    n = len(t)
    w_m = np.ascontiguousarray(omega_motor, float)
    t_e = np.ascontiguousarray(t_e, float)
    t_load = np.full(n, np.nan) if t_load is None else np.ascontiguousarray(t_load, float)
    for name, a in (("omega_motor", w_m), ("t_e", t_e), ("t_load", t_load)):
        if a.shape != (n,):
            raise ValueError(f"{name}: {a.shape[0]} samples against {n} times")
    first = np.flatnonzero(np.isfinite(w_m))
    at = first[0] if first.size else 0
    x, P = initial_state(
        float(w_m[at]) if n else math.nan,
        float(t_e[at]) if n else math.nan,
        float(t_load[at]) if n else math.nan,
        rig,
        settings,
    )
    out = np.empty((n, N_OUT))
    k = filter_constants(rig, settings)
    state = new_memory()
    prime(x, P, state, k)
    run_roller_speed(t, w_m, t_e, t_load, x, P, state, k, out)
    cols = {"t": t}
    cols.update({name: out[:, i] for i, name in enumerate(OUT_NAMES)})
    return cols


def adhesion_without_roller(
    t,
    omega_motor,
    t_e,
    t_load,
    rig: Rig,
    settings: RollerSpeedSettings | None = None,
    slip: SlipFrictionSettings | None = None,
    conditions: ConditionSettings | None = None,
) -> dict[str, np.ndarray]:
    """The roller's speed (estimate_roller_speed's columns) and the contact's state by
    adhesion.contact_state (CONTACT_OUTPUTS) over samples, on the filter's wheel speed, roller
    speed with its sigma and rims' force (smoothed); the arguments as estimate_roller_speed's."""
    roller = estimate_roller_speed(t, omega_motor, t_e, t_load, rig, settings)
    g = rig.geometry
    torque = np.asarray(t_e, float)
    scale = np.abs(np.where(np.isfinite(torque), torque, 0.0)) * g.gear_ratio / g.wheel_radius
    contact = contact_state(roller["omega_motor"] * g.wheel_radius / g.gear_ratio,
                            roller["omega_roller"] * g.roller_radius, roller["omega_roller_std"] * g.roller_radius,
                            roller["force_smooth"], scale, g.contacts * rig.mass.normal_force, g.contacts,
                            plant_parameters(rig)[P_STIFF], rig.creep, slip, conditions)  # fmt: skip
    return {**roller, **contact}
