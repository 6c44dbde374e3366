"""The linear Kalman filter of thesis 4.3: stator current and rotor flux from voltage, current
and motor speed; torque, creep force and creepage from the dynamics; mu0 by fitting the curve.

The filter is linear in x = [i_as, i_bs, psi_ar, psi_br] for a known motor speed (4-15, 4-16).
Its matrices are taken from the plant's own motor equations (evaluated on unit vectors, so
there is no second copy of them) and discretised to second order. The creep force follows
from the motor's torque balance, F = i (T_e - J_eq dw_m/dt) / (n_c R_w), the creepage from the
roller speed (measured, or integrated from J_r dw_r/dt = n_c R_r F - T_load without it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from adhesion.identify import PolachFit, fit_polach
from adhesion.params import Rig
from adhesion.plant import electric_torque, motor_derivatives, plant_parameters
from adhesion.recording import Recording


@dataclass(frozen=True)
class KFSettings:
    noise: str = "thesis"  # "thesis": Q = 1e-6 I, R = 1e-4 I (4.3.2); "sensors": from the rig
    derivative_window: float = 0.005  # s, Savitzky-Golay window of dw_m/dt
    min_creepage: float = 0.01  # points below this creepage do not enter the fit [-]: the
    # creepage from a differenced encoder speed is good to a few 0.1 %
    min_force_ratio: float = 0.02  # points with |F| below this fraction of F_N carry no contact


def motor_matrices(w_m: float, p: np.ndarray):
    """Continuous-time A (4x4) and B (4x2) of the motor at motor speed w_m, from the plant."""
    a = np.empty((4, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = 1.0
        a[:, j] = motor_derivatives(e[0], e[1], e[2], e[3], w_m, 0.0, 0.0, p)
    b = np.empty((4, 2))
    b[:, 0] = motor_derivatives(0.0, 0.0, 0.0, 0.0, w_m, 1.0, 0.0, p)
    b[:, 1] = motor_derivatives(0.0, 0.0, 0.0, 0.0, w_m, 0.0, 1.0, p)
    return a, b


def run_kf(rec: Recording, rig: Rig, settings: KFSettings | None = None) -> tuple[Recording, PolachFit | None]:
    """Estimates of the 4.3 method; the fit is None when no point reaches ``min_creepage``."""
    s = settings or KFSettings()
    p = plant_parameters(rig)
    t = np.asarray(rec["t"], float)
    n = len(t)
    dt = float(np.median(np.diff(t)))
    i_meas = np.column_stack([rec["i_alpha"], rec["i_beta"]]).astype(float)
    u = np.column_stack([rec["u_alpha"], rec["u_beta"]]).astype(float)
    w_m = np.asarray(rec["omega_motor"], float)
    if s.noise == "thesis":
        q, r = np.eye(4) * 1e-6, np.eye(2) * 1e-4
    else:
        sens = rig.sensors
        q = np.diag([1e-2 * dt, 1e-2 * dt, 1e-4 * dt, 1e-4 * dt])
        r = np.eye(2) * sens.current_noise_std**2
    h = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    x = np.array([i_meas[0, 0], i_meas[0, 1], 0.0, 0.0])
    P = np.diag([0.01, 0.01, 1.0, 1.0])
    psi = np.empty((n, 2))
    eye = np.eye(4)
    for k in range(n):
        if k > 0:
            ac, bc = motor_matrices(w_m[k - 1], p)
            ad = eye + dt * ac + 0.5 * dt * dt * ac @ ac
            bd = (dt * eye + 0.5 * dt * dt * ac) @ bc
            x = ad @ x + bd @ u[k - 1]
            P = ad @ P @ ad.T + q
        if np.all(np.isfinite(i_meas[k])):
            y = i_meas[k] - h @ x
            S = h @ P @ h.T + r
            K = np.linalg.solve(S, h @ P).T
            x = x + K @ y
            P = (eye - K @ h) @ P
            P = 0.5 * (P + P.T)
        psi[k] = x[2:]
    t_e = np.array([electric_torque(i_meas[k, 0], i_meas[k, 1], psi[k, 0], psi[k, 1], p) for k in range(n)])
    g = rig.geometry
    win = max(5, int(round(s.derivative_window / dt)) | 1)
    dw = savgol_filter(np.nan_to_num(w_m), win, 2, deriv=1, delta=dt) if n > win else np.gradient(w_m, dt)
    force = g.gear_ratio * (t_e - rig.equivalent_inertia * dw) / (g.contacts * g.wheel_radius)
    if rec.measured("omega_roller"):
        w_r = np.asarray(rec["omega_roller"], float)
        w_r = savgol_filter(w_r, win, 2) if n > win else w_r
    else:
        t_load = np.nan_to_num(np.asarray(rec["t_load"], float)) if "t_load" in rec else np.zeros(n)
        w_r = np.empty(n)
        w_r[0] = g.wheel_radius * w_m[0] / (g.gear_ratio * g.roller_radius)
        for k in range(1, n):
            w_r[k] = (
                w_r[k - 1]
                + dt * (g.contacts * g.roller_radius * force[k - 1] - t_load[k - 1]) / rig.mass.roller_inertia
            )
    v_w = g.wheel_radius * w_m / g.gear_ratio
    v_r = g.roller_radius * w_r
    speed = 0.5 * (v_w + v_r)
    creepage = (v_w - v_r) / np.maximum(np.abs(speed), 0.01)
    # a wheel in slip that carries no force is off the roller (thesis 4.3: lowered at 1 s)
    use = (np.abs(creepage) > s.min_creepage) & (np.abs(force) > s.min_force_ratio * rig.mass.normal_force)
    fit = None
    if use.sum() >= 20:
        fit = fit_polach(creepage[use], force[use], speed[use], rig)
    mu0 = fit.mu0 if fit else np.nan
    mu0_std = fit.mu0_half_width / 1.96 if fit and fit.identifiable else np.inf
    cols = {
        "t": t,
        "mu0": np.full(n, mu0),
        "mu0_std": np.full(n, mu0_std),
        "mu": np.full(n, np.nan),
        "creepage": creepage,
        "creep_force": force,
        "t_e": t_e,
        "t_load": np.asarray(rec["t_load"], float) if "t_load" in rec else np.full(n, np.nan),
        "omega_roller": w_r,
        "condition": np.full(n, "unknown", dtype=object),
        "omega_motor": w_m,
    }
    return Recording(cols, {**rec.metadata, "estimator": "kf"}), fit
