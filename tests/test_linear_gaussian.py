"""KF, EKF and UKF against the exact Kalman filter on a linear-Gaussian system (after Stone
Soup's closed-form tests).

At a fixed speed the induction motor's electrical states x = [i_as, i_bs, psi_ar, psi_br]
follow a linear system dx/dt = A(w) x + B u (thesis 4-15, 4-16), the very system of the KF of
4.3. Inertias of 1e9 kg m^2 hold the speeds fixed, and the speed, friction and load states
start with (almost) no variance and get no process noise, so the plant filters reduce to that
linear system. One explicit second-order step of it (Heun, the filters' integrator; the KF's
discretisation) is exact as a linear map, so the exact posterior is the textbook recursion;
an unscented transform and a Jacobian of a linear map are exact, so all three must agree
with it to rounding.
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from adhesion.estimators import EstimatorSettings, KalmanEstimator
from adhesion.estimators.kf import MotorKalmanFilter, motor_matrices
from adhesion.estimators.model import CH_I_A, CH_I_B, N_CH, frame_rate, substeps
from adhesion.params import load_rig
from adhesion.plant import plant_parameters

W_M = 60.0  # rad/s, the fixed motor speed
DT = 1e-4
STEPS = 60


@pytest.fixture(scope="module")
def system():
    rig = load_rig(overrides={"mass": {"motor_inertia": 1e9, "wheelset_inertia": 1e9, "roller_inertia": 1e9}})
    rng = np.random.default_rng(7)
    a = rng.normal(size=(4, 4))
    p0 = 0.01 * (a @ a.T + 4 * np.eye(4))  # an SPD prior with correlations
    x0 = np.array([1.0, -0.5, 0.4, 0.3])
    u = np.column_stack([60 * np.cos(np.arange(STEPS) * 0.02), 60 * np.sin(np.arange(STEPS) * 0.02)])
    z = rng.normal(size=(STEPS, 2)) * 0.05 + np.array([1.0, -0.5])
    r = np.array([0.02**2, 0.03**2])
    q = np.array([1e-6, 2e-6, 3e-7, 4e-7])
    return rig, x0, p0, u, z, r, q


def exact_filter(rig, x0, p0, u, z, r, q, n_sub):
    """The textbook Kalman filter of x+ = Ad x + Bd u + w, z = H x + v."""
    ac, bc = motor_matrices(W_M, plant_parameters(rig))
    h = DT / n_sub
    step = np.eye(4) + h * ac + 0.5 * h * h * ac @ ac
    ad = np.linalg.matrix_power(step, n_sub)
    bd = sum(np.linalg.matrix_power(step, k) for k in range(n_sub)) @ ((h * np.eye(4) + 0.5 * h * h * ac) @ bc)
    H = np.eye(4)[:2]
    x, P = x0.copy(), p0.copy()
    for k in range(1, STEPS):
        x = ad @ x + bd @ u[k - 1]
        P = ad @ P @ ad.T + np.diag(q)
        S = H @ P @ H.T + np.diag(r)
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z[k] - H @ x)
        P = (np.eye(4) - K @ H) @ P
    return x, P


def measurement(zk, r):
    zz, rr = np.full(N_CH, np.nan), np.ones(N_CH)
    zz[CH_I_A], zz[CH_I_B] = zk
    rr[CH_I_A], rr[CH_I_B] = r
    return zz, rr


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_plant_filters_are_the_exact_kalman_filter_on_a_linear_system(system, kind):
    rig, x0, p0, u, z, r, q = system
    still = (
        "i_alpha",
        "i_beta",
        "psi_alpha",
        "psi_beta",
        "omega_motor",
        "omega_roller",
        "theta_roller",
        "log_rotor_resistance",
    )
    settings = EstimatorSettings(
        kind=kind,
        measurements="z2",
        use_counts=False,
        residual_ratio_logit_std=1e-9,
        log_mu0_prior_std=1e-9,
        load_prior_std=1e-9,
        log_mu0_rate=0.0,
        load_rate=0.0,
        overrides_q=dict.fromkeys(still, 0.0),
    )
    est = KalmanEstimator(rig, settings, sample_period=DT)
    w_r = rig.geometry.wheel_radius * W_M / (rig.geometry.gear_ratio * rig.geometry.roller_radius)
    est.x[:] = [*x0, W_M, w_r, np.log(0.3), 0.0, 0.0, 0.0, 0.0]
    est.P[:] = np.diag(np.full(est.n, 1e-18))
    est.P[:4, :4] = p0
    est.x_safe[:] = est.x
    est.noise.step[:4] = q  # Q of the electrical states per step, as the exact filter's
    n_sub = substeps(est.x, np.full(4, np.nan), DT, frame_rate(est.x, est.p, est.fp), est.p, est.fp)
    for k in range(1, STEPS):
        zz, rr = measurement(z[k], r)
        nis, rejected, fault = est.step(zz, rr, u[k - 1], DT)
        assert fault == 0 and rejected == 0
    x, P = exact_filter(rig, x0, p0, u, z, r, q, n_sub)
    assert est.x[4] == pytest.approx(W_M, abs=1e-9)  # the speed did stay fixed
    assert_allclose(est.x[:4], x, rtol=1e-7, atol=1e-9)
    assert_allclose(est.P[:4, :4], P, rtol=1e-6, atol=1e-12)


def test_motor_kf_of_4_3_is_the_exact_kalman_filter(system):
    rig, x0, p0, u, z, r, q = system
    kf = MotorKalmanFilter(rig, sample_period=DT)
    kf.x, kf.P, kf.q, kf.w_m = x0.copy(), p0.copy(), np.diag(q), W_M
    for k in range(1, STEPS):
        kf.predict(u[k - 1], DT)
        zz, rr = measurement(z[k], r)
        kf.update(zz, rr)
    x, P = exact_filter(rig, x0, p0, u, z, r, q, 1)
    assert_allclose(kf.x, x, rtol=1e-10, atol=1e-12)
    assert_allclose(kf.P, P, rtol=1e-9, atol=1e-14)
