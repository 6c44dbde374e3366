"""The wheelset-roller plant: one right-hand side for the simulator and the estimators.

States (continuous time), in this order:

    x = [i_as, i_bs, psi_ar, psi_br, w_m, w_r]
        stator current [A] and rotor flux [Wb] in the stationary alpha-beta frame
        (amplitude-invariant Clarke transform), motor speed [rad/s], roller speed [rad/s].

Model: thesis 4-5..4-8 for the motor (torque with the 1.5 factor), corrected 4-1 and 4-3 for
the mechanics, Polach's creep force with falling friction.
All functions are numba-compiled and take the packed parameter vector of
:func:`plant_parameters`, so that a filter's process model calls the very same code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from adhesion.contact import creep_stiffness, optimum_creepage_scalar, polach_creep_force
from adhesion.params import Rig

N_STATES = 6
I_A, I_B, PSI_A, PSI_B, W_M, W_R = range(N_STATES)

# indices into the packed parameter vector
(
    P_RS,
    P_RR,
    P_LS,
    P_LR,
    P_LM,
    P_NP,
    P_SIGMA,
    P_TAU_R,
    P_J_EQ,
    P_J_R,
    P_R_W,
    P_R_R,
    P_GEAR,
    P_NC,
    P_FN,
    P_STIFF,
    P_KA,
    P_KS,
    P_B,
    P_V_FLOOR,
    P_LAMBDA_MECH,
    # coefficients precomputed from the above, so the compiled right-hand side multiplies only
    P_INV_SIGMA_LS,
    P_K_I,
    P_K_PSI,
    P_K_PSI_TAU,
    P_LM_TAU,
    P_INV_TAU,
    P_K_TORQUE,
    P_RW_GEAR,
    P_INV_J_EQ,
    P_INV_J_R,
    P_LAMBDA_E,
    P_LAMBDA_M0,
    N_PARAMS,
) = range(34)

# Below this rolling speed the creepage is taken against V_FLOOR: the creep law stays finite
# at standstill and the contact behaves as a very stiff viscous coupling there.
SPEED_FLOOR = 0.01  # m/s


def plant_parameters(rig: Rig, normal_force: float | None = None) -> np.ndarray:
    """Pack a rig into the float vector the compiled plant functions read."""
    m = rig.motor
    g = rig.geometry
    c = rig.contact
    fn = rig.mass.normal_force if normal_force is None else normal_force
    p = np.zeros(N_PARAMS)
    p[P_RS] = m.stator_resistance
    p[P_RR] = m.rotor_resistance
    p[P_LS] = m.stator_inductance
    p[P_LR] = m.rotor_inductance
    p[P_LM] = m.magnetizing_inductance
    p[P_NP] = m.pole_pairs
    p[P_SIGMA] = m.leakage_coefficient
    p[P_TAU_R] = m.rotor_time_constant
    p[P_J_EQ] = rig.equivalent_inertia
    p[P_J_R] = rig.mass.roller_inertia
    p[P_R_W] = g.wheel_radius
    p[P_R_R] = g.roller_radius
    p[P_GEAR] = g.gear_ratio
    p[P_NC] = g.contacts
    p[P_FN] = fn
    p[P_STIFF] = creep_stiffness(c.a, c.b, c.c11, rig.material.shear_modulus)
    p[P_KA] = rig.creep.k_a
    p[P_KS] = rig.creep.k_s
    p[P_B] = rig.creep.friction_decay
    p[P_V_FLOOR] = SPEED_FLOOR
    # eigenvalue of the slip-velocity dynamics per unit contact stiffness dF/dw [1/s per N s/m]
    p[P_LAMBDA_MECH] = g.contacts * (
        (g.wheel_radius / g.gear_ratio) ** 2 / rig.equivalent_inertia + g.roller_radius**2 / rig.mass.roller_inertia
    )
    sigma, ls, lr, lm, tau_r = p[P_SIGMA], p[P_LS], p[P_LR], p[P_LM], p[P_TAU_R]
    p[P_INV_SIGMA_LS] = 1.0 / (sigma * ls)
    p[P_K_I] = p[P_RS] / (sigma * ls) + (1.0 - sigma) / (sigma * tau_r)
    p[P_K_PSI] = lm / (sigma * ls * lr)
    p[P_K_PSI_TAU] = lm / (sigma * ls * lr) / tau_r
    p[P_LM_TAU] = lm / tau_r
    p[P_INV_TAU] = 1.0 / tau_r
    p[P_K_TORQUE] = 1.5 * p[P_NP] * lm / lr
    p[P_RW_GEAR] = g.wheel_radius / g.gear_ratio
    p[P_INV_J_EQ] = 1.0 / rig.equivalent_inertia
    p[P_INV_J_R] = 1.0 / rig.mass.roller_inertia
    p[P_LAMBDA_E] = p[P_K_I]
    p[P_LAMBDA_M0] = p[P_LAMBDA_MECH] * 2.0 * (p[P_KA] + p[P_KS]) * p[P_STIFF] / math.pi
    return p


@njit(cache=True, error_model="numpy")
def motor_derivatives(i_a, i_b, psi_a, psi_b, w_m, u_a, u_b, p):
    """d/dt of (i_as, i_bs, psi_ar, psi_br) [A/s, Wb/s], thesis 4-5..4-8 with w_e = n_p w_m."""
    w_e = p[P_NP] * w_m
    k_i = p[P_K_I]
    k_psi_tau = p[P_K_PSI_TAU]
    k_psi_w = p[P_K_PSI] * w_e
    inv_sls = p[P_INV_SIGMA_LS]
    lm_tau = p[P_LM_TAU]
    inv_tau = p[P_INV_TAU]
    di_a = -k_i * i_a + k_psi_tau * psi_a + k_psi_w * psi_b + u_a * inv_sls
    di_b = -k_i * i_b - k_psi_w * psi_a + k_psi_tau * psi_b + u_b * inv_sls
    dpsi_a = lm_tau * i_a - psi_a * inv_tau - w_e * psi_b
    dpsi_b = lm_tau * i_b + w_e * psi_a - psi_b * inv_tau
    return di_a, di_b, dpsi_a, dpsi_b


@njit(cache=True, error_model="numpy")
def electric_torque(i_a, i_b, psi_a, psi_b, p):
    """T_e = 1.5 n_p (Lm/Lr) (psi_ar i_bs - psi_br i_as) [N m] (thesis 4-4 with the 1.5 factor)."""
    return p[P_K_TORQUE] * (psi_a * i_b - psi_b * i_a)


@njit(cache=True, error_model="numpy")
def rolling_speed(w_m, w_r, p):
    """Mean surface speed V = (R_w w_w + R_r w_r) / 2 [m/s]."""
    return 0.5 * (p[P_RW_GEAR] * w_m + p[P_R_R] * w_r)


@njit(cache=True, error_model="numpy")
def creepage_of(w_m, w_r, p):
    """Longitudinal creepage (R_w w_w - R_r w_r) / V, positive in traction [-].

    V is taken as at least SPEED_FLOOR so the creepage stays finite at standstill.
    """
    v = abs(rolling_speed(w_m, w_r, p))
    if v < p[P_V_FLOOR]:
        v = p[P_V_FLOOR]
    return (p[P_RW_GEAR] * w_m - p[P_R_R] * w_r) / v


@njit(cache=True, error_model="numpy")
def creep_force_of(creepage, speed, mu0, residual_ratio, p):
    """Polach creep force of one contact [N] (thesis 4-17..4-19) for the packed rig."""
    v = abs(speed)
    if v < p[P_V_FLOOR]:
        v = p[P_V_FLOOR]
    return polach_creep_force(creepage, v, mu0, residual_ratio, p[P_FN], p[P_STIFF], p[P_KA], p[P_KS], p[P_B])


@njit(cache=True, error_model="numpy")
def mechanics_derivatives(t_e, creep_force, t_load, p):
    """(dw_m/dt, dw_r/dt) [rad/s^2] from the electric torque [N m], the creep force of one
    contact [N] and the load torque on the roller [N m] (corrected thesis 4-1, 4-3)."""
    nc = p[P_NC]
    dw_m = (t_e - nc * p[P_RW_GEAR] * creep_force) * p[P_INV_J_EQ]
    dw_r = (nc * p[P_R_R] * creep_force - t_load) * p[P_INV_J_R]
    return dw_m, dw_r


@njit(cache=True, error_model="numpy")
def plant_rhs(x, u_a, u_b, mu0, residual_ratio, load_coeff, load_torque, in_contact, p, dx):
    """dx/dt of the plant into ``dx``; returns (creep force [N], electric torque [N m], load [N m]).

    u_a, u_b : stator voltage [V]
    mu0, residual_ratio : the contact condition [-]
    load_coeff : generator load T_load / w_r [N m s/rad]; load_torque : a further constant
        load on the roller (a gradient) [N m]; T_load = load_coeff w_r + load_torque
    in_contact : 1.0 with the wheel on the roller, 0.0 lifted off
    """
    (dx[I_A], dx[I_B], dx[PSI_A], dx[PSI_B], dx[W_M], dx[W_R], f, t_e, t_load) = plant_derivatives(
        x[I_A], x[I_B], x[PSI_A], x[PSI_B], x[W_M], x[W_R], u_a, u_b, mu0, residual_ratio, load_coeff, load_torque,
        in_contact, p)  # fmt: skip
    return f, t_e, t_load


@njit(cache=True, error_model="numpy")
def plant_derivatives(
    i_a, i_b, psi_a, psi_b, w_m, w_r, u_a, u_b, mu0, residual_ratio, load_coeff, load_torque, in_contact, p
):
    """:func:`plant_rhs` on the states one by one: (di_a, di_b, dpsi_a, dpsi_b, dw_m, dw_r, creep
    force, electric torque, load), for callers that hold many plants' states side by side."""
    di_a, di_b, dpsi_a, dpsi_b = motor_derivatives(i_a, i_b, psi_a, psi_b, w_m, u_a, u_b, p)
    t_e = electric_torque(i_a, i_b, psi_a, psi_b, p)
    f = 0.0
    if in_contact > 0.0:
        f = creep_force_of(creepage_of(w_m, w_r, p), rolling_speed(w_m, w_r, p), mu0, residual_ratio, p)
    t_load = load_coeff * w_r + load_torque
    dw_m, dw_r = mechanics_derivatives(t_e, f, t_load, p)
    return di_a, di_b, dpsi_a, dpsi_b, dw_m, dw_r, f, t_e, t_load


@njit(cache=True, error_model="numpy")
def stiffness_rate(x, in_contact, p):
    """An upper bound of the plant's fastest eigenvalue at x [1/s], to size explicit steps
    (:func:`stiffness_rate_at` of its speeds)."""
    return stiffness_rate_at(x[W_M], x[W_R], in_contact, p)


@njit(cache=True, error_model="numpy")
def stiffness_rate_at(w_m, w_r, in_contact, p):
    """An upper bound of the plant's fastest eigenvalue [1/s] at the speeds w_m, w_r [rad/s].

    The slip-velocity dynamics have the rate n_c (R_w^2/(i^2 J_eq) + R_r^2/J_r) dF/dw with
    dF/dw <= 2 (k_a + k_s) stiffness / (pi V), the slope of the creep curve at zero creepage;
    the electrical part decays at about Rs/(sigma Ls) + (1-sigma)/(sigma tau_r) and rotates
    at n_p w_m.
    """
    lam_e = p[P_LAMBDA_E] + abs(p[P_NP] * w_m)
    lam_m = 0.0
    if in_contact > 0.0:
        v = abs(rolling_speed(w_m, w_r, p))
        if v < p[P_V_FLOOR]:
            v = p[P_V_FLOOR]
        lam_m = p[P_LAMBDA_M0] / v
    return max(lam_e, lam_m)


@njit(cache=True, error_model="numpy")
def power_terms(x, u_a, u_b, creep_force, t_load, p, out):
    """Power flows at x [W] into ``out``: input, stator copper, rotor copper, generator, slip.

    Electrical input 1.5 (u . i) (amplitude-invariant frame); slip power n_c F (R_w w_w - R_r w_r).
    """
    i_a = x[I_A]
    i_b = x[I_B]
    lm = p[P_LM]
    lr = p[P_LR]
    ir_a = (x[PSI_A] - lm * i_a) / lr
    ir_b = (x[PSI_B] - lm * i_b) / lr
    out[0] = 1.5 * (u_a * i_a + u_b * i_b)
    out[1] = 1.5 * p[P_RS] * (i_a * i_a + i_b * i_b)
    out[2] = 1.5 * p[P_RR] * (ir_a * ir_a + ir_b * ir_b)
    out[3] = t_load * x[W_R]
    out[4] = p[P_NC] * creep_force * (p[P_R_W] * x[W_M] / p[P_GEAR] - p[P_R_R] * x[W_R])


def stored_energy(x: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """(kinetic energy [J], magnetic energy [J]) of the plant at state x."""
    i = x[I_A : I_B + 1]
    psi = x[PSI_A : PSI_B + 1]
    ls, lr, lm = p[P_LS], p[P_LR], p[P_LM]
    i_r = (psi - lm * i) / lr
    kinetic = 0.5 * p[P_J_EQ] * x[W_M] ** 2 + 0.5 * p[P_J_R] * x[W_R] ** 2
    magnetic = 0.75 * (ls * i @ i + 2.0 * lm * i @ i_r + lr * i_r @ i_r)
    return float(kinetic), float(magnetic)


@njit(cache=True, error_model="numpy")
def creep_optimum(speed, mu0, residual_ratio, p):
    """(optimum creepage [-], peak creep force of one contact [N]) of a condition at rolling
    speed [m/s], by maximising the creep curve (golden section; compiled for controllers)."""
    v = abs(speed)
    if v < p[P_V_FLOOR]:
        v = p[P_V_FLOOR]
    g = optimum_creepage_scalar(v, mu0, residual_ratio, p[P_FN], p[P_STIFF], p[P_KA], p[P_KS], p[P_B])
    return g, polach_creep_force(g, v, mu0, residual_ratio, p[P_FN], p[P_STIFF], p[P_KA], p[P_KS], p[P_B])
