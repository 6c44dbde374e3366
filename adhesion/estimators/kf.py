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

from adhesion.estimators.filters import GaussianEstimate
from adhesion.estimators.model import CH_I_A, CH_I_B, CH_W_M, N_CH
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


class MotorKalmanFilter(GaussianEstimate):
    """The linear filter of thesis 4.3 behind the interface of the other estimators.

    ``update(z, r)`` takes the channel vector of :mod:`adhesion.estimators.model` (it uses the
    stator currents and remembers the motor speed, which sets the next prediction's matrix),
    ``predict(u, dt)`` propagates with the voltage held. ``mean`` = [i_as, i_bs, psi_ar, psi_br].
    """

    state_names = ("i_alpha", "i_beta", "psi_alpha", "psi_beta")

    def __init__(self, rig: Rig, settings: KFSettings | None = None, sample_period: float = 1e-4):
        self.rig = rig
        self.settings = s = settings or KFSettings()
        self.p = plant_parameters(rig)
        if s.noise == "thesis":
            self.q, self.r = np.eye(4) * 1e-6, np.eye(2) * 1e-4
        else:
            self.q = np.diag([1e-2, 1e-2, 1e-4, 1e-4]) * sample_period
            self.r = np.eye(2) * rig.sensors.current_noise_std**2
        self.h = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        self.x = np.zeros(4)
        self.P = np.diag([0.01, 0.01, 1.0, 1.0])
        self.w_m = 0.0

    def initialise(self, z: np.ndarray) -> None:
        self.x = np.array([z[CH_I_A], z[CH_I_B], 0.0, 0.0])
        self.w_m = float(z[CH_W_M]) if np.isfinite(z[CH_W_M]) else 0.0

    def predict(self, u: np.ndarray, dt: float, u_next=None) -> bool:
        ac, bc = motor_matrices(self.w_m, self.p)
        eye = np.eye(4)
        ad = eye + dt * ac + 0.5 * dt * dt * ac @ ac
        bd = (dt * eye + 0.5 * dt * dt * ac) @ bc
        self.x = ad @ self.x + bd @ np.asarray(u, float)
        self.P = ad @ self.P @ ad.T + self.q
        return True

    def update(self, z: np.ndarray, r: np.ndarray | None = None) -> tuple[float, int]:
        if np.isfinite(z[CH_W_M]):
            self.w_m = float(z[CH_W_M])
        zi = np.array([z[CH_I_A], z[CH_I_B]])
        if not np.all(np.isfinite(zi)):
            return 0.0, 0
        rr = self.r if r is None else np.diag([r[CH_I_A], r[CH_I_B]])
        y = zi - self.h @ self.x
        S = self.h @ self.P @ self.h.T + rr
        K = np.linalg.solve(S, self.h @ self.P).T
        self.x = self.x + K @ y
        self.P = (np.eye(4) - K @ self.h) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        return float(y @ np.linalg.solve(S, y)), 0

    def estimate(self) -> dict[str, float]:
        return {"t_e": float(electric_torque(self.x[0], self.x[1], self.x[2], self.x[3], self.p))}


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
    kf = MotorKalmanFilter(rig, s, sample_period=dt)
    z = np.full((n, N_CH), np.nan)
    z[:, CH_I_A], z[:, CH_I_B], z[:, CH_W_M] = i_meas[:, 0], i_meas[:, 1], w_m
    kf.initialise(z[0])
    psi = np.empty((n, 2))
    for k in range(n):
        if k > 0:
            kf.predict(u[k - 1], t[k] - t[k - 1])
        kf.update(z[k])
        psi[k] = kf.x[2:]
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
