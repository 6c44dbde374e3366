"""The filters' process and measurement models, built from :mod:`adhesion.plant`.

Two state layouts ("formulations") share one process function:

``compact`` (the default):
    x = [i_as, i_bs, psi_ar, psi_br, w_m, w_r, log mu0, T_load, logit D, ln(R_r / R_r,file), theta_r]
    The stator voltage is an input (it is measured at the inverter); creepage, creep force and
    mu are functions of the state, reported with every estimate. theta_r, the roller angle,
    lets encoder counts be used as an angle measurement. The friction enters as log mu0 and
    logit D (D the residual ratio of the friction law, a slow state with a prior that matters,
    and becomes observable, only in gross slip): both stay in range without clipping, and the
    log of the gross-slip force is nearly additive in them, so the unscented transform does
    not drift along the valley mu0 (a + b D) = const where only their product is observed.
    The rotor resistance is a slow state (a random walk of its log): it heats with the motor,
    and the torque a model with the cold one infers is off by as much as the friction it seeks.
``thesis``: x = [i_as, i_bs, psi_ar, psi_br, w_m, u_as, u_bs, gamma, F, w_r, mu, mu0, T_load]
    thesis 4-26 / 5-2: the voltage is a state that is measured, gamma, F and mu are states
    recomputed from the propagated speeds at each step.

mu0 and T_load are random walks. In the thesis formulation D is a setting of the filter.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from adhesion.contact import friction_coefficient
from adhesion.plant import (
    N_PARAMS,
    P_B,
    P_GEAR,
    P_INV_J_EQ,
    P_INV_J_R,
    P_INV_SIGMA_LS,
    P_INV_TAU,
    P_K_I,
    P_K_PSI_TAU,
    P_LAMBDA_E,
    P_LM_TAU,
    P_NC,
    P_NP,
    P_R_R,
    P_RR,
    P_RS,
    P_RW_GEAR,
    P_SIGMA,
    P_TAU_R,
    P_V_FLOOR,
    creep_force_of,
    creepage_of,
    electric_torque,
    plant_derivatives,
    plant_rhs,
    rolling_speed,
    stiffness_rate_at,
)

COMPACT, THESIS = 0, 1
FORMULATIONS = {"compact": COMPACT, "thesis": THESIS}
STATE_NAMES = {
    COMPACT: (
        "i_alpha",
        "i_beta",
        "psi_alpha",
        "psi_beta",
        "omega_motor",
        "omega_roller",
        "log_mu0",
        "t_load",
        "logit_residual_ratio",
        "log_rotor_resistance",
        "theta_roller",
    ),
    THESIS: (
        "i_alpha",
        "i_beta",
        "psi_alpha",
        "psi_beta",
        "omega_motor",
        "u_alpha",
        "u_beta",
        "omega_roller",
        "mu0",
        "t_load",
        "creepage",
        "creep_force",
        "mu",
    ),
}
N_STATE = {form: len(names) for form, names in STATE_NAMES.items()}
# States at the end of a layout that are passive: no other state's propagation depends on them
# (the roller angle only accumulates w_r; the thesis's creepage, creep force and mu are
# recomputed from the speeds). Their sigma points need no propagation of their own (see
# steps.ukf_predict), and passive_gain says how a perturbation of them survives a step: 1
# (carried) or 0 (recomputed).
PASSIVE_STATES = {COMPACT: ("theta_roller",), THESIS: ("creepage", "creep_force", "mu")}
N_ACTIVE = {form: N_STATE[form] - len(PASSIVE_STATES[form]) for form in STATE_NAMES}
STATE_INDEX = {form: {name: i for i, name in enumerate(names)} for form, names in STATE_NAMES.items()}
assert all(STATE_NAMES[f][N_ACTIVE[f] :] == PASSIVE_STATES[f] for f in STATE_NAMES), "passive states go last"


def _by_form(name: str, missing: int = -1) -> tuple[int, int]:
    """A state's index in each formulation, (compact, thesis), for the compiled code to read."""
    return STATE_INDEX[COMPACT].get(name, missing), STATE_INDEX[THESIS].get(name, missing)


# state indices the compiled code reads, per formulation (C_: compact, T_: thesis; module ints are
# constants to numba, and a select between two of them costs nothing, unlike a tuple indexed at run time)
C_W_M, T_W_M = _by_form("omega_motor")
C_W_R, T_W_R = _by_form("omega_roller")
C_MU0, T_MU0 = STATE_INDEX[COMPACT]["log_mu0"], STATE_INDEX[THESIS]["mu0"]  # log mu0 (compact) or mu0 (thesis)
C_T_LOAD, T_T_LOAD = _by_form("t_load")
C_LOGIT_D = STATE_INDEX[COMPACT]["logit_residual_ratio"]
C_LOG_RR = STATE_INDEX[COMPACT]["log_rotor_resistance"]  # ln(R_r / R_r of the rig file): it heats up
C_THETA_R = STATE_INDEX[COMPACT]["theta_roller"]
T_U_A, T_U_B = STATE_INDEX[THESIS]["u_alpha"], STATE_INDEX[THESIS]["u_beta"]
T_GAMMA, T_FORCE, T_MU = (STATE_INDEX[THESIS][k] for k in ("creepage", "creep_force", "mu"))
N_ACTIVE_C, N_ACTIVE_T = N_ACTIVE[COMPACT], N_ACTIVE[THESIS]


@njit(cache=True, error_model="numpy", inline="always")
def ix_w_m(form):
    return C_W_M if form == COMPACT else T_W_M


@njit(cache=True, error_model="numpy", inline="always")
def ix_w_r(form):
    return C_W_R if form == COMPACT else T_W_R


@njit(cache=True, error_model="numpy", inline="always")
def ix_mu0(form):
    return C_MU0 if form == COMPACT else T_MU0


@njit(cache=True, error_model="numpy", inline="always")
def ix_t_load(form):
    return C_T_LOAD if form == COMPACT else T_T_LOAD


# measurement channels, in the order of the measurement vector the filters take
CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B, CH_W_R, CH_T_LOAD, CH_THETA_R, N_CH = range(9)
CHANNEL_NAMES = ("i_alpha", "i_beta", "omega_motor", "u_alpha", "u_beta", "omega_roller", "t_load", "theta_roller")

# where each channel sits in the state (-1: not a state of that formulation), from the names
STATE_OF_CHANNEL = {form: tuple(STATE_INDEX[form].get(name, -1) for name in CHANNEL_NAMES) for form in STATE_NAMES}

# filter settings vector
(F_FORM, F_D, F_MU_MIN, F_MU_MAX, F_MU_VAR_MAX, F_TL_MAX, F_ORDER, F_INVERTER_RATE, F_SLOPE_STD, F_FN_STD,
 F_D_LOW, F_D_HIGH, F_B_SPREAD, F_NIS_WINDOW, F_NIS_HIGH, F_NIS_LOW, F_INFLATE, F_MEMORY_RATE,
 F_RR_TORQUE, F_STIFF, F_TORQUE_STD, F_DETUNED_STD, F_MU_WALK, F_UNTOLD_RATE, N_F) = range(25)  # fmt: skip

MAX_SUBSTEPS = 64
FRAME_FLUX = 1e-3  # Wb: below this rotor flux the electrical states have no frame of their own (frame_rate)
STIFF_STEP = 1.0  # the step times the slip mode's rate beyond which that mode is integrated exponentially
# the step times the electrical rate (model.substeps, in the rotor flux's frame) that the
# exponential Heun sub-steps keep to: its error in the currents grows as the cube of the step,
# and at 0.2 (0.8 ms at 94 rad/s on the rig, in the stator's frame) it was as large as the block
# mean's noise (the filter's NIS per channel 1.6 where 0.6 is right); at 0.1 it is an eighth of that
ELECTRICAL_STEP = 0.1


@njit(cache=True, error_model="numpy")
def n_active(fp):
    return N_ACTIVE_C if int(fp[F_FORM]) == COMPACT else N_ACTIVE_T


@njit(cache=True, error_model="numpy")
def passive_gain(fp):
    """1.0 if a passive state's perturbation is carried through a step (the roller angle), 0.0 if
    the step recomputes the state (the thesis's algebraic states)."""
    return 1.0 if int(fp[F_FORM]) == COMPACT else 0.0


@njit(cache=True, error_model="numpy")
def residual_ratio_of(x, fp):
    """D of the friction law: from logit D in the compact formulation, else the setting."""
    if int(fp[F_FORM]) == COMPACT:
        return 1.0 / (1.0 + math.exp(-x[C_LOGIT_D]))
    return fp[F_D]


@njit(cache=True, error_model="numpy")
def mu0_of(x, fp):
    """mu0 from the state (exp of log mu0 in the compact formulation)."""
    form = int(fp[F_FORM])
    if form == COMPACT:
        return math.exp(x[ix_mu0(form)])
    return x[ix_mu0(form)]


@njit(cache=True, error_model="numpy")
def frame_rate(x, p, fp):
    """The rate [rad/s] at which the rotor flux of state x turns: n_p w_m plus the slip
    frequency (L_m / tau_r) (psi x i) / |psi|^2, with the state's rotor resistance; 0 where the
    motor holds no flux. Long sub-steps (:func:`process`, the exponential ones) take the
    electrical states in a frame turning at this rate, where they stand nearly still: Heun's
    error then grows with how fast they change in that frame, not with the stator frequency."""
    form = int(fp[F_FORM])
    psi_a = x[2]
    psi_b = x[3]
    m2 = psi_a * psi_a + psi_b * psi_b
    if not m2 > FRAME_FLUX**2:
        return 0.0
    k = math.exp(x[C_LOG_RR]) if form == COMPACT else 1.0
    w = p[P_NP] * x[ix_w_m(form)] + p[P_LM_TAU] * k * (psi_a * x[1] - psi_b * x[0]) / m2
    return w if math.isfinite(w) else 0.0


@njit(cache=True, error_model="numpy")
def input_rate(uu, dt, w_f, fp):
    """How fast [1/s] the stator voltage over a step (uu as :func:`stage_voltages` takes it)
    moves in the frame turning at w_f [rad/s]: the difference of its turn from the frame's and
    the relative rate of its magnitude. A held voltage stands still in the stator's frame."""
    frac, m0, d_phi, d_m = voltage_turn(uu, dt, fp)
    if not (frac > 0.0 and m0 > 0.0):
        return abs(w_f)
    return abs(frac * d_phi / dt - w_f) + frac * abs(d_m) / (m0 * dt)


@njit(cache=True, error_model="numpy")
def substeps(x, uu, dt, w_f, p, fp):
    """Sub-steps the process integration needs over dt at state x, from the contact's stiffness.

    Negative: that many sub-steps with the contact's slip mode integrated exponentially (Heun
    with fp[F_STIFF] set, where the slip mode would decay by more than e^-STIFF_STEP in the
    step: see :func:`process`); their number is then set by the electrical part. Explicit
    steps that long are stable with sub-steps, but they relax the slip mode at the wrong rate
    (Heun keeps 1 + z + z^2/2 of it, 0.51 against e^z = 0.31 at z = -1.2), and the filter's
    creepage then carries the measurement noise its corrections put in.

    uu : the step's voltage (:func:`stage_voltages`); w_f : the frame of the electrical states
    (:func:`frame_rate` of x), in which the electrical part's rate is taken."""
    form = int(fp[F_FORM])
    w_m = x[ix_w_m(form)]
    w_r = x[ix_w_r(form)]
    lam = stiffness_rate_at(w_m, w_r, 1.0, p)
    # stable limits on the negative real axis: 2.78 (RK4) and 2 (Heun); sized with a margin
    limit = 2.4 if fp[F_ORDER] >= 4 else 1.6
    n_sub = int(math.ceil(dt * lam / limit))
    if dt * lam > STIFF_STEP and fp[F_STIFF] > 0.0 and fp[F_ORDER] < 4:
        # without the contact, and in the frame of the rotor flux (process): its decay and how
        # far the speed's part of the turn differs from the flux's (the slip frequency)
        electrical = p[P_LAMBDA_E] + abs(p[P_NP] * w_m - w_f) + input_rate(uu, dt, w_f, fp)
        if electrical < lam:
            # the slip mode's rate here is integrated exactly; how far it changes as the
            # creepage halves or doubles (the creep curve's bend) is left to the explicit part,
            # in steps it is stable with, and the electrical part in steps it is accurate with
            bend = _slip_rate_change(w_m, w_r, x, fp, p)
            n_explicit = max(math.ceil(dt * bend / limit), math.ceil(dt * electrical / ELECTRICAL_STEP))
            return -min(max(int(n_explicit), 1), MAX_SUBSTEPS)
    if n_sub < 1:
        return 1
    if n_sub > MAX_SUBSTEPS:
        return MAX_SUBSTEPS
    return n_sub


@njit(cache=True, error_model="numpy")
def _slip_mode(w_m, w_r, f0, mu0, d, p):
    """The contact's slip mode at the speeds w_m, w_r [rad/s] (creep force f0 there): the speeds'
    Jacobian through the creep force is of rank one, J = u v^T with v = (R_w / i, -R_r) (the slip velocity) and
    u = -(dF/dw) n_c (R_w / (i J_eq), -R_r / J_r); returns (u_m, u_r, lambda = v^T u <= 0), the
    creep curve's slope taken by a difference and as 0 past the peak (only the stable, stiff
    side needs the exponential treatment)."""
    v = abs(rolling_speed(w_m, w_r, p))
    if v < p[P_V_FLOOR]:
        v = p[P_V_FLOOR]
    gamma = creepage_of(w_m, w_r, p)
    step = 1e-6 + 1e-3 * abs(gamma)
    slope = (creep_force_of(gamma + step, v, mu0, d, p) - f0) / step
    if not slope > 0.0:
        slope = 0.0
    a = p[P_RW_GEAR]
    b = p[P_R_R]
    k = p[P_NC] * slope / v  # dF/d(slip velocity) of all contacts
    u_m = -k * a * p[P_INV_J_EQ]
    u_r = k * b * p[P_INV_J_R]
    return u_m, u_r, a * u_m - b * u_r


@njit(cache=True, error_model="numpy")
def _slip_rate_change(w_m, w_r, x, fp, p):
    """The largest change [1/s] of the slip mode's rate (_slip_mode) between the creepage of the
    speeds w_m, w_r [rad/s] and twice it, and down to none (in adhesion, where the slip may
    relax all the way) or half of it (past the peak): small on the curve's straight start and
    far past its peak, large where it bends."""
    mu0 = max(mu0_of(x, fp), fp[F_MU_MIN])
    d = residual_ratio_of(x, fp)
    v = rolling_speed(w_m, w_r, p)
    gamma = creepage_of(w_m, w_r, p)
    f0 = creep_force_of(gamma, v, mu0, d, p)
    _, _, here = _slip_mode(w_m, w_r, f0, mu0, d, p)
    # the same speeds' sum with the slip velocity scaled: y moved along v = (R_w / i, -R_r)
    a = p[P_RW_GEAR]
    b = p[P_R_R]
    slip = a * w_m - b * w_r
    worst = 0.0
    for scale in (0.0 if here < 0.0 else 0.5, 2.0):
        delta = (scale - 1.0) * slip
        z_m = w_m + 0.5 * delta / a
        z_r = w_r - 0.5 * delta / b
        g = creepage_of(z_m, z_r, p)
        _, _, there = _slip_mode(z_m, z_r, creep_force_of(g, rolling_speed(z_m, z_r, p), mu0, d, p), mu0, d, p)
        worst = max(worst, abs(there - here))
    return worst


@njit(cache=True, error_model="numpy")
def _phi_gains(h, lam):
    """(phi_1(h lam) - 1) / lam and (phi_2(h lam) - 1/2) / lam [s], with phi_1(z) = (e^z - 1)/z and
    phi_2(z) = (e^z - 1 - z)/z^2 (their series near 0)."""
    z = h * lam
    if abs(z) < 1e-4:
        return h * (0.5 + z / 6.0), h * (1.0 / 6.0 + z / 24.0)
    e = math.expm1(z)
    return h * (e / z - 1.0) / z, h * ((e - z) / (z * z) - 0.5) / z


@njit(cache=True, error_model="numpy")
def turn_fraction(inverter_rate, dt):
    """The fraction 1 - 1/N of the angle between the voltages at the start and the end of dt [s]
    by which an inverter that updates N = round(inverter_rate dt) times in it turns its voltage
    (stage_voltages); 0 where it updates once (N = 1, the zero-order hold). The one rule of the
    turn for a step, a block's mean voltage and the voltage between samples (loops)."""
    n_upd = inverter_rate * dt
    if not n_upd > 1.5:
        return 0.0
    return 1.0 - 1.0 / math.floor(n_upd + 0.5)


@njit(cache=True, error_model="numpy", inline="always")
def voltage_turn(uu, dt, fp):
    """(frac, m0, d_phi, d_m) of a step's voltage uu = [u_a, u_b, u_a_next, u_b_next]: the
    fraction of the turn an inverter makes in dt (turn_fraction; 0 without a finite u_next),
    the start's magnitude [V], and the angle [rad] and the change of magnitude [V] from the
    start to the end (0 unless frac and m0 are above 0)."""
    frac = 0.0
    if np.isfinite(uu[2]) and np.isfinite(uu[3]):
        frac = turn_fraction(fp[F_INVERTER_RATE], dt)
    m0 = math.sqrt(uu[0] * uu[0] + uu[1] * uu[1])
    d_phi = 0.0
    d_m = 0.0
    if frac > 0.0 and m0 > 0.0:
        m1 = math.sqrt(uu[2] * uu[2] + uu[3] * uu[3])
        d_phi = math.atan2(uu[0] * uu[3] - uu[1] * uu[2], uu[0] * uu[2] + uu[1] * uu[3])
        d_m = m1 - m0
    return frac, m0, d_phi, d_m


@njit(cache=True, error_model="numpy")
def stage_voltages(uu, dt, n_sub, fp, out):
    """The stator voltage at every stage of the process integration over one step, into ``out``.

    uu = [u_a, u_b, u_a_next, u_b_next]: the voltage at the start of the step and at its end.
    An inverter that updates its voltage N times per step holds it between updates while the
    vector turns at the stator frequency: modelled as a turn from u toward u_next by the
    fraction 1 - 1/N of the angle (and magnitude) between them, spread evenly over the step.
    N = 1 (the recording samples at the inverter's rate) is the zero-order hold; without a
    finite u_next the voltage is held.
    """
    n_sub = abs(n_sub)  # negative: sub-steps with the slip mode integrated exponentially (substeps)
    u_a = uu[0]
    u_b = uu[1]
    frac, m0, d_phi, d_m = voltage_turn(uu, dt, fp)
    rk4 = fp[F_ORDER] >= 4
    h = dt / n_sub
    k = 0
    for i in range(n_sub):
        for s in range(4 if rk4 else 2):
            if rk4:
                tau = i * h + (0.0 if s == 0 else (h if s == 3 else 0.5 * h))
            else:
                tau = i * h + s * h
            if frac == 0.0:
                out[k, 0] = u_a
                out[k, 1] = u_b
            else:
                q = frac * tau / dt
                c = math.cos(q * d_phi)
                sn = math.sin(q * d_phi)
                g = (m0 + q * d_m) / m0
                out[k, 0] = g * (c * u_a - sn * u_b)
                out[k, 1] = g * (sn * u_a + c * u_b)
            k += 1


@njit(cache=True, error_model="numpy")
def rotor_resistance_into(x, p, fp, pw):
    """The plant parameters ``p`` with the rotor resistance of state x (compact formulation),
    into the work array ``pw``; returns the parameters to integrate with (``p`` itself in the
    thesis formulation). R_r enters through 1 / tau_r = R_r / L_r only."""
    if int(fp[F_FORM]) != COMPACT:
        return p
    for i in range(p.shape[0]):
        pw[i] = p[i]
    return rotor_resistance_onto(x, p, fp, pw)


@njit(cache=True, error_model="numpy")
def rotor_resistance_onto(x, p, fp, pw):
    """:func:`rotor_resistance_into` where ``pw`` holds ``p`` already but for the entries the
    rotor resistance sets: a predict copies the parameters once, not once per sigma point."""
    if int(fp[F_FORM]) != COMPACT:
        return p
    k = math.exp(x[C_LOG_RR])
    pw[P_RR] = p[P_RR] * k
    pw[P_TAU_R] = p[P_TAU_R] / k
    pw[P_K_I] = p[P_RS] * p[P_INV_SIGMA_LS] + (1.0 - p[P_SIGMA]) * k / (p[P_SIGMA] * p[P_TAU_R])
    pw[P_K_PSI_TAU] = p[P_K_PSI_TAU] * k
    pw[P_LM_TAU] = p[P_LM_TAU] * k
    pw[P_INV_TAU] = p[P_INV_TAU] * k
    pw[P_LAMBDA_E] = pw[P_K_I]
    return pw


@njit(cache=True, error_model="numpy")
def process(x, us, dt, n_sub, w_f, p, fp, xp, dx, k1, k2, k3, k4):
    """Propagate state x over dt [s] into ``xp`` on the plant's right-hand side, in ``n_sub``
    sub-steps of Heun's method (fp[F_ORDER] = 2) or classical Runge-Kutta (4).

    us : the stator voltage at each stage [V], from :func:`stage_voltages` (compact
        formulation; the thesis formulation holds its own voltage states).
    w_f : the rate [rad/s] of the frame the exponential sub-steps (n_sub < 0) take the currents
        and fluxes in (:func:`frame_rate` of the filter's mean, one frame for all its sigma
        points; 0: the stator's frame). Heun's method on dy/dt = w J y + N(y) with the turn
        w J taken exactly (Lawson's integrating factor): exact for states that turn at w_f.
    Work arrays: dx, k1..k4 of length 6. ``p`` holds the state's rotor resistance
    (:func:`rotor_resistance_into`).
    """
    form = int(fp[F_FORM])
    exponential = n_sub < 0  # the slip mode's own decay (substeps)
    if exponential:
        n_sub = -n_sub
    d = residual_ratio_of(x, fp)
    i_wm = ix_w_m(form)
    i_wr = ix_w_r(form)
    mu0 = mu0_of(x, fp)
    t_load = x[ix_t_load(form)]
    thesis = form == THESIS
    mu_min = fp[F_MU_MIN]
    if mu0 < mu_min:
        mu0 = mu_min
    # the plant state: currents, fluxes, speeds
    y = dx  # reuse as the 6-vector of plant states
    y[0] = x[0]
    y[1] = x[1]
    y[2] = x[2]
    y[3] = x[3]
    y[4] = x[i_wm]
    y[5] = x[i_wr]
    h = dt / n_sub
    theta = 0.0
    yt = xp  # use the output as scratch for the stage state (first 6 entries)
    rk4 = fp[F_ORDER] >= 4
    n_st = 4 if rk4 else 2
    a_w = p[P_RW_GEAR]
    b_w = p[P_R_R]
    turn = exponential and w_f != 0.0
    c_f = math.cos(w_f * h) if turn else 1.0
    s_f = math.sin(w_f * h) if turn else 0.0
    for sub in range(n_sub):
        w_r0 = y[5]
        st = sub * n_st
        if thesis:
            ua0 = x[T_U_A]
            ub0 = x[T_U_B]
            ua1, ub1, ua2, ub2, ua3, ub3 = ua0, ub0, ua0, ub0, ua0, ub0
        else:
            ua0 = us[st, 0]
            ub0 = us[st, 1]
            ua1 = us[st + 1, 0]
            ub1 = us[st + 1, 1]
            ua2, ub2, ua3, ub3 = ua1, ub1, ua1, ub1
            if rk4:
                ua2 = us[st + 2, 0]
                ub2 = us[st + 2, 1]
                ua3 = us[st + 3, 0]
                ub3 = us[st + 3, 1]
        f0, _, _ = plant_rhs(y, ua0, ub0, mu0, d, 0.0, t_load, 1.0, p, k1)
        if exponential:
            # exponential Heun (ETD2RK, Cox and Matthews 2002) with the slip mode's rank-one J:
            # Heun for every other direction, the slip mode's own decay e^(h lambda) for it
            u_m, u_r, lam = _slip_mode(y[4], y[5], f0, mu0, d, p)
            g1, g2 = _phi_gains(h, lam)
            s1 = g1 * (a_w * k1[4] - b_w * k1[5])
            for i in range(6):
                yt[i] = y[i] + h * k1[i]
            if turn:
                yt[0], yt[1] = _turned_stage(y[0], y[1], k1[0], k1[1], h, w_f, c_f, s_f)
                yt[2], yt[3] = _turned_stage(y[2], y[3], k1[2], k1[3], h, w_f, c_f, s_f)
            yt[4] += h * s1 * u_m
            yt[5] += h * s1 * u_r
            plant_rhs(yt, ua1, ub1, mu0, d, 0.0, t_load, 1.0, p, k2)
            # y+ = yt + h phi_2(hJ) (k2 - k1 - J (yt - y)), J (yt - y) = u v^T (yt - y)
            dv = a_w * (yt[4] - y[4]) - b_w * (yt[5] - y[5])
            s2 = g2 * (a_w * (k2[4] - k1[4]) - b_w * (k2[5] - k1[5]) - lam * dv) - 0.5 * dv
            if turn:
                y[0], y[1] = _turned_end(y[0], y[1], k1[0], k1[1], yt[0], yt[1], k2[0], k2[1], h, w_f, c_f, s_f)
                y[2], y[3] = _turned_end(y[2], y[3], k1[2], k1[3], yt[2], yt[3], k2[2], k2[3], h, w_f, c_f, s_f)
                for i in range(4, 6):
                    y[i] += 0.5 * h * (k1[i] + k2[i])
            else:
                for i in range(6):
                    y[i] += 0.5 * h * (k1[i] + k2[i])
            y[4] += h * (s1 + s2) * u_m
            y[5] += h * (s1 + s2) * u_r
            theta += 0.5 * h * (w_r0 + y[5])
        elif rk4:
            for i in range(6):
                yt[i] = y[i] + 0.5 * h * k1[i]
            plant_rhs(yt, ua1, ub1, mu0, d, 0.0, t_load, 1.0, p, k2)
            for i in range(6):
                yt[i] = y[i] + 0.5 * h * k2[i]
            plant_rhs(yt, ua2, ub2, mu0, d, 0.0, t_load, 1.0, p, k3)
            for i in range(6):
                yt[i] = y[i] + h * k3[i]
            plant_rhs(yt, ua3, ub3, mu0, d, 0.0, t_load, 1.0, p, k4)
            # the roller angle advances by the same quadrature of w_r
            theta += (
                h / 6.0 * (w_r0 + 2.0 * (w_r0 + 0.5 * h * k1[5]) + 2.0 * (w_r0 + 0.5 * h * k2[5]) + w_r0 + h * k3[5])
            )
            for i in range(6):
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        else:
            for i in range(6):
                yt[i] = y[i] + h * k1[i]
            plant_rhs(yt, ua1, ub1, mu0, d, 0.0, t_load, 1.0, p, k2)
            theta += h * (w_r0 + 0.5 * h * k1[5])
            for i in range(6):
                y[i] += 0.5 * h * (k1[i] + k2[i])
    w_m = y[4]
    w_r = y[5]
    # the plant's states come from the integration; the slow ones (friction, load, voltage) carry over
    a0, a1, a2, a3 = y[0], y[1], y[2], y[3]
    xp[0] = a0
    xp[1] = a1
    xp[2] = a2
    xp[3] = a3
    xp[i_wm] = w_m
    xp[i_wr] = w_r
    if form == COMPACT:
        xp[C_MU0] = x[C_MU0]
        xp[C_T_LOAD] = x[C_T_LOAD]
        xp[C_LOGIT_D] = x[C_LOGIT_D]
        xp[C_LOG_RR] = x[C_LOG_RR]
        xp[C_THETA_R] = x[C_THETA_R] + theta
    else:
        xp[T_U_A] = x[T_U_A]
        xp[T_U_B] = x[T_U_B]
        xp[T_MU0] = x[T_MU0]
        xp[T_T_LOAD] = x[T_T_LOAD]
        gamma = creepage_of(w_m, w_r, p)
        v = rolling_speed(w_m, w_r, p)
        xp[T_GAMMA] = gamma
        xp[T_FORCE] = creep_force_of(gamma, v, mu0, d, p)
        xp[T_MU] = friction_coefficient(mu0, d, p[P_B], gamma * abs(v))


@njit(cache=True, error_model="numpy", inline="always")
def _turned_stage(a, b, da, db, h, w, c, s):
    """Heun's first stage of a pair (a, b) of states [a, b] with derivative (da, db), the turn
    w J (c, s: cos and sin of w h) taken out of the derivative and applied exactly."""
    va = a + h * (da + w * b)
    vb = b + h * (db - w * a)
    return c * va - s * vb, s * va + c * vb


@njit(cache=True, error_model="numpy", inline="always")
def _turned_end(a, b, da, db, ta, tb, dta, dtb, h, w, c, s):
    """Heun's end of the pair from (a, b) with its stage (ta, tb) and their derivatives
    (_turned_stage): the turned mean of the two slopes without the turn."""
    va = a + 0.5 * h * (da + w * b)
    vb = b + 0.5 * h * (db - w * a)
    return c * va - s * vb + 0.5 * h * (dta + w * tb), s * va + c * vb + 0.5 * h * (dtb - w * ta)


class LaneWork(NamedTuple):
    """Work arrays of :func:`process_lanes` for m sigma points: the plant's states, the stage
    states and derivatives (6, m), per point its parameters (m, N_PARAMS), the point's slow
    states and its slip mode (m each), the points taken (m,), the parameters the rows hold."""

    y: np.ndarray
    yt: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    params: np.ndarray
    mu0: np.ndarray
    d: np.ndarray
    t_load: np.ndarray
    theta: np.ndarray
    w_r0: np.ndarray
    f0: np.ndarray
    u_m: np.ndarray
    u_r: np.ndarray
    lam: np.ndarray
    g1: np.ndarray
    g2: np.ndarray
    s1: np.ndarray
    points: np.ndarray
    base: np.ndarray  # (N_PARAMS,) the parameters the rows of ``params`` were filled from (NaN: none yet)


def propagate(x, uu, dt, n_sub, w_f, p, fp, order: int | None = None) -> np.ndarray:
    """State x after one step of :func:`process` over dt [s] under the step's voltage ``uu``
    (:func:`stage_voltages`), with x's rotor resistance; ``order`` 2 (Heun) or 4 (Runge-Kutta)
    in place of fp's. Makes its own work arrays: for tests and benchmarks, not the filters."""
    if order is not None:
        fp = fp.copy()
        fp[F_ORDER] = order
    stages = np.empty((4 * abs(n_sub), 2))
    stage_voltages(uu, dt, n_sub, fp, stages)
    xp = np.empty_like(x)
    pw = np.empty_like(p)
    process(x, stages, dt, n_sub, w_f, rotor_resistance_into(x, p, fp, pw), fp, xp, *(np.empty(6) for _ in range(5)))
    return xp


def make_lane_work(m: int) -> LaneWork:
    return LaneWork._make(
        [
            *(np.empty((6, m)) for _ in range(4)),
            np.empty((m, N_PARAMS)),
            *(np.empty(m) for _ in range(12)),
            np.zeros(m, dtype=np.int64),
            np.full(N_PARAMS, np.nan),
        ]
    )


@njit(cache=True, error_model="numpy")
def lanes_apply(fp):
    """Whether :func:`process_lanes` propagates this formulation (compact, Heun's order)."""
    return int(fp[F_FORM]) == COMPACT and fp[F_ORDER] < 4


@njit(cache=True, error_model="numpy")
def process_lanes(sig, n_points, us, dt, n_sub, w_f, fp, out, lw):
    """:func:`process` of the sigma points ``sig[lw.points[:n_points]]`` (rows of sig) side by
    side, into the columns of ``out`` (n, 2n+1) of the same points, with the parameters of each
    point in ``lw.params`` (rotor_resistance_onto). The same operations in the same order as
    :func:`process`, so the same numbers; but a point's step is one long chain of dependent
    operations (exp, atan, divisions), and one sub-step stage taken for every point in turn
    gives the processor independent work to overlap: the right-hand side costs about half as
    much a point (benchmarks/bench_lanes.py). Compact formulation, Heun's order (lanes_apply)."""
    exponential = n_sub < 0
    if exponential:
        n_sub = -n_sub
    Y, YT, K1, K2, PL = lw.y, lw.yt, lw.k1, lw.k2, lw.params
    mu0, d, tl, theta, w_r0, f0 = lw.mu0, lw.d, lw.t_load, lw.theta, lw.w_r0, lw.f0
    u_m, u_r, lam, g1, g2, s1 = lw.u_m, lw.u_r, lw.lam, lw.g1, lw.g2, lw.s1
    pts = lw.points
    _load_lanes(sig, n_points, fp, lw)
    h = dt / n_sub
    turn = exponential and w_f != 0.0
    c_f = math.cos(w_f * h) if turn else 1.0
    s_f = math.sin(w_f * h) if turn else 0.0
    for sub in range(n_sub):
        st = 2 * sub
        ua0 = us[st, 0]
        ub0 = us[st, 1]
        ua1 = us[st + 1, 0]
        ub1 = us[st + 1, 1]
        for q in range(n_points):
            w_r0[q] = Y[5, q]
            (K1[0, q], K1[1, q], K1[2, q], K1[3, q], K1[4, q], K1[5, q], f0[q], _, _) = plant_derivatives(
                Y[0, q], Y[1, q], Y[2, q], Y[3, q], Y[4, q], Y[5, q], ua0, ub0, mu0[q], d[q], 0.0, tl[q], 1.0,
                PL[pts[q]])  # fmt: skip
        if exponential:
            for q in range(n_points):
                p = PL[pts[q]]
                u_m[q], u_r[q], lam[q] = _slip_mode(Y[4, q], Y[5, q], f0[q], mu0[q], d[q], p)
                g1[q], g2[q] = _phi_gains(h, lam[q])
                s1[q] = g1[q] * (p[P_RW_GEAR] * K1[4, q] - p[P_R_R] * K1[5, q])
                for i in range(6):
                    YT[i, q] = Y[i, q] + h * K1[i, q]
                if turn:
                    YT[0, q], YT[1, q] = _turned_stage(Y[0, q], Y[1, q], K1[0, q], K1[1, q], h, w_f, c_f, s_f)
                    YT[2, q], YT[3, q] = _turned_stage(Y[2, q], Y[3, q], K1[2, q], K1[3, q], h, w_f, c_f, s_f)
                YT[4, q] += h * s1[q] * u_m[q]
                YT[5, q] += h * s1[q] * u_r[q]
        else:
            for q in range(n_points):
                for i in range(6):
                    YT[i, q] = Y[i, q] + h * K1[i, q]
        for q in range(n_points):
            (K2[0, q], K2[1, q], K2[2, q], K2[3, q], K2[4, q], K2[5, q], _, _, _) = plant_derivatives(
                YT[0, q], YT[1, q], YT[2, q], YT[3, q], YT[4, q], YT[5, q], ua1, ub1, mu0[q], d[q], 0.0, tl[q],
                1.0, PL[pts[q]])  # fmt: skip
        for q in range(n_points):
            if exponential:
                p = PL[pts[q]]
                a_w = p[P_RW_GEAR]
                b_w = p[P_R_R]
                dv = a_w * (YT[4, q] - Y[4, q]) - b_w * (YT[5, q] - Y[5, q])
                s2 = g2[q] * (a_w * (K2[4, q] - K1[4, q]) - b_w * (K2[5, q] - K1[5, q]) - lam[q] * dv) - 0.5 * dv
                if turn:
                    Y[0, q], Y[1, q] = _turned_end(
                        Y[0, q], Y[1, q], K1[0, q], K1[1, q], YT[0, q], YT[1, q], K2[0, q], K2[1, q], h, w_f, c_f, s_f
                    )
                    Y[2, q], Y[3, q] = _turned_end(
                        Y[2, q], Y[3, q], K1[2, q], K1[3, q], YT[2, q], YT[3, q], K2[2, q], K2[3, q], h, w_f, c_f, s_f
                    )
                    for i in range(4, 6):
                        Y[i, q] += 0.5 * h * (K1[i, q] + K2[i, q])
                else:
                    for i in range(6):
                        Y[i, q] += 0.5 * h * (K1[i, q] + K2[i, q])
                Y[4, q] += h * (s1[q] + s2) * u_m[q]
                Y[5, q] += h * (s1[q] + s2) * u_r[q]
                theta[q] += 0.5 * h * (w_r0[q] + Y[5, q])
            else:
                theta[q] += h * (w_r0[q] + 0.5 * h * K1[5, q])
                for i in range(6):
                    Y[i, q] += 0.5 * h * (K1[i, q] + K2[i, q])
    _store_lanes(sig, n_points, out, lw)


@njit(cache=True, error_model="numpy", inline="always")
def _load_lanes(sig, n_points, fp, lw):
    """process_lanes' start: each point's plant states and slow states, as process takes them."""
    mu_min = fp[F_MU_MIN]
    for q in range(n_points):
        x = sig[lw.points[q]]
        lw.d[q] = residual_ratio_of(x, fp)
        m = mu0_of(x, fp)
        lw.mu0[q] = mu_min if m < mu_min else m
        lw.t_load[q] = x[C_T_LOAD]
        for i in range(4):
            lw.y[i, q] = x[i]
        lw.y[4, q] = x[C_W_M]
        lw.y[5, q] = x[C_W_R]
        lw.theta[q] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _store_lanes(sig, n_points, out, lw):
    """process_lanes' end: each point's state after the step into its column of out."""
    for q in range(n_points):
        s = lw.points[q]
        x = sig[s]
        for i in range(4):
            out[i, s] = lw.y[i, q]
        out[C_W_M, s] = lw.y[4, q]
        out[C_W_R, s] = lw.y[5, q]
        out[C_MU0, s] = x[C_MU0]
        out[C_T_LOAD, s] = x[C_T_LOAD]
        out[C_LOGIT_D, s] = x[C_LOGIT_D]
        out[C_LOG_RR, s] = x[C_LOG_RR]
        out[C_THETA_R, s] = x[C_THETA_R] + lw.theta[q]


@njit(cache=True, error_model="numpy")
def derived(x, p, fp, out):
    """Quantities of docs/recording.md's estimates from a state, into ``out``:
    [mu0, mu, creepage, creep_force, t_e, t_load, omega_roller, omega_motor]."""
    form = int(fp[F_FORM])
    w_m = x[ix_w_m(form)]
    w_r = x[ix_w_r(form)]
    mu0 = mu0_of(x, fp)
    d = residual_ratio_of(x, fp)
    gamma = creepage_of(w_m, w_r, p)
    v = rolling_speed(w_m, w_r, p)
    out[0] = mu0
    out[1] = friction_coefficient(mu0, d, p[P_B], gamma * abs(v))
    out[2] = gamma
    out[3] = creep_force_of(gamma, v, mu0, d, p)
    out[4] = electric_torque(x[0], x[1], x[2], x[3], p)
    out[5] = x[ix_t_load(form)]
    out[6] = w_r
    out[7] = w_m


@njit(cache=True, error_model="numpy")
def wheel_speed(x, p, fp):
    return x[ix_w_m(int(fp[F_FORM]))] / p[P_GEAR]
