"""The filters' process and measurement models, built from :mod:`adhesion.plant`.

Two state layouts ("formulations") share one process function:

``compact`` (the default):
    x = [i_as, i_bs, psi_ar, psi_br, w_m, w_r, log mu0, T_load, theta_r, logit D]
    The stator voltage is an input (it is measured at the inverter); creepage, creep force and
    mu are functions of the state, reported with every estimate. theta_r, the roller angle,
    lets encoder counts be used as an angle measurement. The friction enters as log mu0 and
    logit D (D the residual ratio of the friction law, a slow state with a prior that matters,
    and becomes observable, only in gross slip): both stay in range without clipping, and the
    log of the gross-slip force is nearly additive in them, so the unscented transform does
    not drift along the valley mu0 (a + b D) = const where only their product is observed.
``thesis``: x = [i_as, i_bs, psi_ar, psi_br, w_m, u_as, u_bs, gamma, F, w_r, mu, mu0, T_load]
    thesis 4-26 / 5-2: the voltage is a state that is measured, gamma, F and mu are states
    recomputed from the propagated speeds at each step.

mu0 and T_load are random walks. In the thesis formulation D is a setting of the filter.
"""

from __future__ import annotations

import math

from numba import njit

from adhesion.contact import friction_coefficient
from adhesion.plant import (
    P_B,
    P_GEAR,
    creep_force_of,
    creepage_of,
    electric_torque,
    plant_rhs,
    rolling_speed,
    stiffness_rate,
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
        "theta_roller",
        "logit_residual_ratio",
    ),
    THESIS: (
        "i_alpha",
        "i_beta",
        "psi_alpha",
        "psi_beta",
        "omega_motor",
        "u_alpha",
        "u_beta",
        "creepage",
        "creep_force",
        "omega_roller",
        "mu",
        "mu0",
        "t_load",
    ),
}
N_STATE = {COMPACT: 10, THESIS: 13}

# measurement channels, in the order of the measurement vector the filters take
CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B, CH_W_R, CH_T_LOAD, CH_THETA_R, N_CH = range(9)
CHANNEL_NAMES = ("i_alpha", "i_beta", "omega_motor", "u_alpha", "u_beta", "omega_roller", "t_load", "theta_roller")

# where each channel sits in the state (-1: not a state of that formulation)
STATE_OF_CHANNEL = {
    COMPACT: (0, 1, 4, -1, -1, 5, 7, 8),
    THESIS: (0, 1, 4, 5, 6, 9, 12, -1),
}

# filter settings vector
F_FORM, F_D, F_MU_MIN, F_MU_MAX, F_MU_VAR_MAX, F_TL_MAX, N_F = range(7)

MAX_SUBSTEPS = 64


@njit(cache=True)
def _index(form, name_id):
    """State indices by formulation: (w_m, w_r, mu0, t_load)."""
    if form == COMPACT:
        if name_id == 0:
            return 4
        if name_id == 1:
            return 5
        if name_id == 2:
            return 6
        return 7
    if name_id == 0:
        return 4
    if name_id == 1:
        return 9
    if name_id == 2:
        return 11
    return 12


@njit(cache=True)
def residual_ratio_of(x, fp):
    """D of the friction law: from logit D in the compact formulation, else the setting."""
    if int(fp[F_FORM]) == COMPACT:
        return 1.0 / (1.0 + math.exp(-x[9]))
    return fp[F_D]


@njit(cache=True)
def mu0_of(x, fp):
    """mu0 from the state (exp of log mu0 in the compact formulation)."""
    if int(fp[F_FORM]) == COMPACT:
        return math.exp(x[6])
    return x[11]


@njit(cache=True)
def process(x, u_a, u_b, dt, p, fp, xp, dx, k1, k2, k3, k4):
    """Propagate state x over dt [s] into ``xp`` with classical Runge-Kutta on the plant's
    right-hand side, in as many sub-steps as the contact's stiffness asks.

    u_a, u_b : stator voltage held over the step [V] (compact formulation; the thesis
        formulation takes its own voltage states). Work arrays: dx, k1..k4 of length 6.
    """
    form = int(fp[F_FORM])
    d = residual_ratio_of(x, fp)
    i_wm = _index(form, 0)
    i_wr = _index(form, 1)
    mu0 = mu0_of(x, fp)
    t_load = x[_index(form, 3)]
    if form == THESIS:
        u_a = x[5]
        u_b = x[6]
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
    lam = stiffness_rate(y, 1.0, p)
    n_sub = int(math.ceil(dt * lam / 2.0))
    if n_sub < 1:
        n_sub = 1
    elif n_sub > MAX_SUBSTEPS:
        n_sub = MAX_SUBSTEPS
    h = dt / n_sub
    theta = 0.0
    yt = xp  # use the output as scratch for the stage state (first 6 entries)
    for _ in range(n_sub):
        w_r0 = y[5]
        plant_rhs(y, u_a, u_b, mu0, d, 0.0, t_load, 1.0, p, k1)
        for i in range(6):
            yt[i] = y[i] + 0.5 * h * k1[i]
        plant_rhs(yt, u_a, u_b, mu0, d, 0.0, t_load, 1.0, p, k2)
        for i in range(6):
            yt[i] = y[i] + 0.5 * h * k2[i]
        plant_rhs(yt, u_a, u_b, mu0, d, 0.0, t_load, 1.0, p, k3)
        for i in range(6):
            yt[i] = y[i] + h * k3[i]
        plant_rhs(yt, u_a, u_b, mu0, d, 0.0, t_load, 1.0, p, k4)
        # the roller angle advances by the RK4 quadrature of w_r
        theta += h / 6.0 * (w_r0 + 2.0 * (y[5] + 0.5 * h * k1[5]) + 2.0 * (y[5] + 0.5 * h * k2[5]) + y[5] + h * k3[5])
        for i in range(6):
            y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    w_m = y[4]
    w_r = y[5]
    if form == COMPACT:
        xp[0] = y[0]
        xp[1] = y[1]
        xp[2] = y[2]
        xp[3] = y[3]
        xp[4] = w_m
        xp[5] = w_r
        xp[6] = x[6]
        xp[7] = x[7]
        xp[8] = x[8] + theta
        xp[9] = x[9]
    else:
        a0, a1, a2, a3 = y[0], y[1], y[2], y[3]
        gamma = creepage_of(w_m, w_r, p)
        v = rolling_speed(w_m, w_r, p)
        xp[0] = a0
        xp[1] = a1
        xp[2] = a2
        xp[3] = a3
        xp[4] = w_m
        xp[5] = x[5]
        xp[6] = x[6]
        xp[7] = gamma
        xp[8] = creep_force_of(gamma, v, mu0, d, p)
        xp[9] = w_r
        xp[10] = friction_coefficient(mu0, d, p[P_B], gamma * abs(v))
        xp[11] = x[11]
        xp[12] = x[12]


@njit(cache=True)
def derived(x, p, fp, out):
    """Quantities of RECORDING.md's estimates from a state, into ``out``:
    [mu0, mu, creepage, creep_force, t_e, t_load, omega_roller, omega_motor]."""
    form = int(fp[F_FORM])
    w_m = x[_index(form, 0)]
    w_r = x[_index(form, 1)]
    mu0 = mu0_of(x, fp)
    d = residual_ratio_of(x, fp)
    gamma = creepage_of(w_m, w_r, p)
    v = rolling_speed(w_m, w_r, p)
    out[0] = mu0
    out[1] = friction_coefficient(mu0, d, p[P_B], gamma * abs(v))
    out[2] = gamma
    out[3] = creep_force_of(gamma, v, mu0, d, p)
    out[4] = electric_torque(x[0], x[1], x[2], x[3], p)
    out[5] = x[_index(form, 3)]
    out[6] = w_r
    out[7] = w_m


@njit(cache=True)
def wheel_speed(x, p, fp):
    return x[_index(int(fp[F_FORM]), 0)] / p[P_GEAR]
