"""The compiled plant against RIG.md's equations written out plainly, and its power balance."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from adhesion import plant
from adhesion.contact import CreepModel
from adhesion.plant import plant_parameters, plant_rhs, power_terms, stored_energy


def reference_rhs(x, u, mu0, d, load_coeff, load_torque, rig):
    """RIG.md, line by line, in plain numpy (an independent copy, for the test only)."""
    m, g = rig.motor, rig.geometry
    i_a, i_b, psi_a, psi_b, w_m, w_r = x
    ls, lr, lm = m.stator_inductance, m.rotor_inductance, m.magnetizing_inductance
    sigma = 1 - lm**2 / (ls * lr)
    tau_r = lr / m.rotor_resistance
    w_e = m.pole_pairs * w_m
    a = m.stator_resistance / (sigma * ls) + (1 - sigma) / (sigma * tau_r)
    di_a = (
        -a * i_a + lm / (sigma * ls * lr * tau_r) * psi_a + lm / (sigma * ls * lr) * w_e * psi_b + u[0] / (sigma * ls)
    )
    di_b = (
        -a * i_b - lm / (sigma * ls * lr) * w_e * psi_a + lm / (sigma * ls * lr * tau_r) * psi_b + u[1] / (sigma * ls)
    )
    dpsi_a = lm / tau_r * i_a - psi_a / tau_r - w_e * psi_b
    dpsi_b = lm / tau_r * i_b + w_e * psi_a - psi_b / tau_r
    t_e = 1.5 * m.pole_pairs * lm / lr * (psi_a * i_b - psi_b * i_a)
    w_w = w_m / g.gear_ratio
    v = (g.wheel_radius * w_w + g.roller_radius * w_r) / 2
    gamma = (g.wheel_radius * w_w - g.roller_radius * w_r) / v
    f = CreepModel(rig).force(gamma, v, mu0, d)
    t_load = load_coeff * w_r + load_torque
    j_eq = rig.mass.motor_inertia + rig.mass.wheelset_inertia / g.gear_ratio**2
    dw_m = (t_e - g.contacts * g.wheel_radius * f / g.gear_ratio) / j_eq
    dw_r = (g.contacts * g.roller_radius * f - t_load) / rig.mass.roller_inertia
    return np.array([di_a, di_b, dpsi_a, dpsi_b, dw_m, dw_r]), f, t_e


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.array([*rng.normal(0, 2, 2), *rng.normal(0, 0.8, 2), rng.uniform(20, 100), rng.uniform(5, 17)])
        u = rng.normal(0, 150, 2)
        yield x, u, rng.uniform(0.03, 0.6), rng.uniform(0.1, 0.6), rng.uniform(0, 2), rng.uniform(-3, 3)


def test_compiled_rhs_matches_rig_md(rig):
    p = plant_parameters(rig)
    dx = np.empty(6)
    for x, u, mu0, d, lc, lt in random_states(50):
        f, t_e, t_load = plant_rhs(x, u[0], u[1], mu0, d, lc, lt, 1.0, p, dx)
        ref, f_ref, te_ref = reference_rhs(x, u, mu0, d, lc, lt, rig)
        assert_allclose(dx, ref, rtol=1e-12, atol=1e-9)
        assert_allclose((f, t_e, t_load), (f_ref, te_ref, lc * x[5] + lt), rtol=1e-12, atol=1e-12)
        # the interpreted source gives the same numbers as the compiled kernel
        dx2 = np.empty(6)
        plant_rhs.py_func(x, u[0], u[1], mu0, d, lc, lt, 1.0, p, dx2)
        assert_allclose(dx2, dx, rtol=1e-13, atol=1e-12)


def test_instantaneous_power_balance(rig):
    """Electrical input = copper losses + rate of magnetic energy + T_e w_m, and
    T_e w_m = rate of kinetic energy + slip power + generator power."""
    p = plant_parameters(rig)
    dx = np.empty(6)
    pw = np.empty(5)
    for x, u, mu0, d, lc, lt in random_states(50, seed=1):
        f, t_e, t_load = plant_rhs(x, u[0], u[1], mu0, d, lc, lt, 1.0, p, dx)
        power_terms(x, u[0], u[1], f, t_load, p, pw)
        p_in, cu_s, cu_r, gen, slip = pw
        h = 1e-7
        ke1, wm1 = stored_energy(x + h * dx, p)
        ke0, wm0 = stored_energy(x - h * dx, p)
        dke, dwm = (ke1 - ke0) / (2 * h), (wm1 - wm0) / (2 * h)
        assert_allclose(p_in, cu_s + cu_r + dwm + t_e * x[4], rtol=1e-6, atol=1e-4)
        assert_allclose(t_e * x[4], dke + slip + gen, rtol=1e-6, atol=1e-4)
        assert slip >= 0  # slip power is dissipated, never gained
        assert cu_s >= 0 and cu_r >= 0


def test_lifted_wheel_carries_no_force(rig):
    p = plant_parameters(rig)
    dx = np.empty(6)
    x = np.array([1.0, 0.5, 0.9, 0.1, 60.0, 0.0])
    f, _, _ = plant_rhs(x, 0.0, 0.0, 0.5, 0.6, 0.0, 0.0, 0.0, p, dx)
    assert f == 0.0 and dx[5] == 0.0


def test_creepage_finite_at_standstill(rig):
    p = plant_parameters(rig)
    assert plant.creepage_of(0.0, 0.0, p) == 0.0
    g = plant.creepage_of(1e-4, 0.0, p)
    assert np.isfinite(g) and g > 0
    assert plant.creepage_of(-60.0, -10.0, p) == pytest.approx(plant.creepage_of(60.0, 10.0, p) * -1)
