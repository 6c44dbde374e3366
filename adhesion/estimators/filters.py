"""The estimators behind one interface: settings, noise covariances, and the stepping filter.

>>> est = KalmanEstimator(rig, EstimatorSettings(kind="ukf", measurements="z2"))
>>> est.initialise(first_measurement)
>>> est.predict(u_alpha, u_beta, dt); est.update(z)      # or est.step(z, u, dt)
>>> est.mean, est.covariance, est.estimate()

``estimate_recording`` runs a whole recording in one compiled loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from adhesion.estimators import kernels
from adhesion.estimators.kernels import (
    EKF,
    K_ALPHA,
    K_BETA,
    K_GATE,
    K_KAPPA,
    N_K,
    N_OUT,
    O_FAULT,
    O_MU0_STD,
    O_NIS,
    O_REJECTED,
    UKF,
    make_workspace,
    merwe_weights,
)
from adhesion.estimators.model import (
    CH_I_A,
    CH_I_B,
    CH_T_LOAD,
    CH_THETA_R,
    CH_U_A,
    CH_U_B,
    CH_W_M,
    CH_W_R,
    COMPACT,
    F_D,
    F_FORM,
    F_INVERTER_RATE,
    F_MU_MAX,
    F_MU_MIN,
    F_MU_VAR_MAX,
    F_ORDER,
    F_TL_MAX,
    FORMULATIONS,
    N_CH,
    N_F,
    N_STATE,
    STATE_NAMES,
    STATE_OF_CHANNEL,
    derived,
)
from adhesion.params import ParameterError, Rig
from adhesion.plant import plant_parameters

MEASUREMENT_SETS = {
    # thesis 5-3..5-5 (the voltage is an input of the compact formulation, a measured state of the thesis one)
    "z1": (CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B, CH_W_R, CH_T_LOAD),
    "z2": (CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B, CH_W_R),
    "z3": (CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B, CH_T_LOAD),
    # thesis 4-25, the EKF of 4.4: the motor's signals only
    "motor": (CH_I_A, CH_I_B, CH_W_M, CH_U_A, CH_U_B),
}
CHANNEL_COLUMN = {
    CH_I_A: "i_alpha",
    CH_I_B: "i_beta",
    CH_W_M: "omega_motor",
    CH_U_A: "u_alpha",
    CH_U_B: "u_beta",
    CH_W_R: "omega_roller",
    CH_T_LOAD: "t_load",
    CH_THETA_R: "roller_count",
}
DERIVED = ("mu0", "mu", "creepage", "creep_force", "t_e", "t_load", "omega_roller", "omega_motor")


@dataclass(frozen=True)
class EstimatorSettings:
    """How a filter is built. Every field can come from a configuration file."""

    kind: str = "ukf"  # "ukf" or "ekf" (the "kf" of thesis 4.3 is adhesion.estimators.kf)
    formulation: str = "compact"  # "compact" (9 states) or "thesis" (13 states of 4-26)
    measurements: str = "z1"  # "z1", "z2" or "z3" (thesis 5-3..5-5)
    use_counts: bool = True  # roller encoder counts as an angle measurement where recorded
    noise: str = "sensors"  # "sensors" (from the rig's sensor specification) or "thesis" (its Q and R)
    residual_ratio: float = 0.35  # prior mean (compact) or fixed value (thesis) of D [-]
    residual_ratio_logit_std: float = 0.5  # prior standard deviation of logit D (compact) [-]
    residual_ratio_logit_rate: float = 0.0  # random walk of logit D [1/s]
    log_mu0_rate: float = (
        0.1  # random walk of log mu0 (compact) [1/s]: slow enough that D is learnt across operating points
    )
    log_mu0_prior_std: float = 1.0  # prior (and largest) standard deviation of log mu0 [-]
    warmup: float = 0.25  # s: the first estimates are "unknown" and mu0 restarts from its prior after
    mu0_initial: float = 0.3  # prior mean of mu0 [-]
    mu0_prior_std: float = 0.3  # prior (and largest) standard deviation of mu0 [-]
    mu0_rate: float = 0.05  # random walk of mu0 [1/s]: variance added per second
    load_rate: float = 25.0  # random walk of the load torque [N^2 m^2 / s]
    load_prior_std: float = 5.0  # N m, prior standard deviation of the load (0+: a known zero load)
    mu0_min: float = 0.005
    mu0_max: float = 1.2
    load_max: float = 500.0  # N m, bound of the load estimate
    inverter_rate: float = 10_000.0  # Hz: voltage updates of the inverter (the voltage holds between them)
    integrator_order: int = 2  # 2: Heun, 4: classical Runge-Kutta (sub-steps sized to the contact either way)
    alpha: float = 0.1  # sigma-point spread
    beta: float = 2.0
    kappa: float = 0.0
    gate: float = 0.0  # reject innovations beyond gate standard deviations (0: never)
    encoder_speed_variance: float | None = None  # (rad/s)^2; None: from the recording's quantum
    overrides_q: dict = field(default_factory=dict)  # state name -> process noise rate [unit^2/s]
    overrides_r: dict = field(default_factory=dict)  # column name -> measurement variance [unit^2]

    def __post_init__(self):
        checks = {
            "kind": self.kind in ("ukf", "ekf"),
            "formulation": self.formulation in FORMULATIONS,
            "measurements": self.measurements in MEASUREMENT_SETS,
            "noise": self.noise in ("sensors", "thesis"),
            "residual_ratio": 0.0 < self.residual_ratio < 1.0,
            "mu0_initial": self.mu0_min <= self.mu0_initial <= self.mu0_max,
            "mu0_prior_std": self.mu0_prior_std > 0,
            "mu0_rate": self.mu0_rate >= 0,
            "load_rate": self.load_rate >= 0,
            "mu0_min": 0 < self.mu0_min < self.mu0_max,
            "alpha": 0 < self.alpha <= 1,
            "gate": self.gate >= 0,
            "integrator_order": self.integrator_order in (2, 4),
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ParameterError(f"estimator.{bad[0]}: value {getattr(self, bad[0])!r} is not allowed")

    @property
    def n_states(self) -> int:
        return N_STATE[FORMULATIONS[self.formulation]]


class GaussianEstimate:
    """The explicit state every estimator shows: a mean ``x`` and its covariance ``P``."""

    x: np.ndarray
    P: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        return self.x

    @property
    def covariance(self) -> np.ndarray:
        return self.P


class KalmanEstimator(GaussianEstimate):
    """An unscented or extended Kalman filter of one axle, stepping sample by sample."""

    def __init__(self, rig: Rig, settings: EstimatorSettings | None = None, sample_period: float | None = None):
        self.rig = rig
        self.settings = s = settings or EstimatorSettings()
        self.form = FORMULATIONS[s.formulation]
        self.kind = UKF if s.kind == "ukf" else EKF
        self.n = N_STATE[self.form]
        self.p = plant_parameters(rig)
        fp = np.zeros(N_F)
        fp[F_FORM] = self.form
        fp[F_D] = s.residual_ratio
        fp[F_MU_MIN] = s.mu0_min
        fp[F_MU_MAX] = s.mu0_max
        fp[F_MU_VAR_MAX] = (s.log_mu0_prior_std if self.form == COMPACT else s.mu0_prior_std) ** 2
        fp[F_TL_MAX] = s.load_max
        fp[F_ORDER] = s.integrator_order
        fp[F_INVERTER_RATE] = s.inverter_rate
        self.fp = fp
        kp = np.zeros(N_K)
        kp[K_ALPHA], kp[K_BETA], kp[K_KAPPA], kp[K_GATE] = s.alpha, s.beta, s.kappa, s.gate
        self.kp = kp
        self.wm = np.empty(2 * self.n + 1)
        self.wc = np.empty(2 * self.n + 1)
        self.lam = merwe_weights(self.n, s.alpha, s.beta, s.kappa, self.wm, self.wc)
        self.ws, self.uw = make_workspace(self.n)
        dt = sample_period if sample_period is not None else 1.0 / rig.sampling.rate
        self.q_step, self.q_rate, self.q_rate2 = process_noise(rig, s, self.form, dt)
        self.P0 = initial_covariance(rig, s, self.form)
        self.x = np.zeros(self.n)
        self.P = self.P0.copy()
        self.x_safe = self.x.copy()
        self.soc = channel_map(self.form, s, counts=False)
        self.faults = 0
        self.rejected = 0

    # --- the explicit interface -------------------------------------------------------------

    @property
    def state_names(self) -> tuple[str, ...]:
        return STATE_NAMES[self.form]

    def initialise(self, z: np.ndarray, counts: bool = False) -> None:
        """Start from a measurement vector (N_CH, NaN where not measured)."""
        self.soc = channel_map(self.form, self.settings, counts=counts)
        self.x = initial_state(self.rig, self.settings, self.form, z)
        self.P = self.P0.copy()
        self.x_safe = self.x.copy()

    def restart_friction(self) -> None:
        """Forget what was learnt of mu0 (and D): back to their priors, uncorrelated with the rest.

        Used after the warm-up, when the start-up transient may have taught the filter nonsense."""
        s = self.settings
        prior = {
            "mu0": s.mu0_initial,
            "mu": s.mu0_initial,
            "log_mu0": math.log(s.mu0_initial),
            "logit_residual_ratio": math.log(s.residual_ratio / (1.0 - s.residual_ratio)),
        }
        for name, value in prior.items():
            if name in self.state_names:
                i = self.state_names.index(name)
                self.x[i] = value
                self.P[i, :] = 0.0
                self.P[:, i] = 0.0
                self.P[i, i] = self.P0[i, i]
        self.x_safe[:] = self.x

    def predict(self, u: np.ndarray, dt: float, u_next: np.ndarray | None = None) -> bool:
        """Propagate mean and covariance over dt [s] from the stator voltage u = (u_a, u_b) [V]
        at the start of the step (and u_next at its end, where known: see stage_voltages)."""
        uu = _voltages(u, u_next)
        if self.kind == UKF:
            return kernels.ukf_predict(
                self.x, self.P, uu, dt, self.q_step, self.q_rate, self.q_rate2,
                self.wm, self.wc, self.lam, self.p, self.fp, self.ws,
            )  # fmt: skip
        return kernels.ekf_predict(
            self.x, self.P, uu, dt, self.q_step, self.q_rate, self.q_rate2, self.p, self.fp, self.ws
        )

    def update(self, z: np.ndarray, r: np.ndarray) -> tuple[float, int]:
        """Correct with measurement vector z and variances r (both N_CH; NaN in z = absent)."""
        return kernels.linear_update(self.x, self.P, z, r, self.soc, self.kp[K_GATE], self.uw)

    def step(self, z: np.ndarray, r: np.ndarray, u: np.ndarray, dt: float, u_next=None) -> tuple[float, int, int]:
        """Predict from the voltage u over dt, update with z (variances r), guard; in one compiled
        call. Returns (nis, rejected, fault)."""
        uu = _voltages(u, u_next)
        nis, rej, fault = kernels.filter_step(
            self.kind, self.x, self.P, self.x_safe, self.P0, z, r, uu, dt, self.q_step, self.q_rate,
            self.q_rate2, self.wm, self.wc, self.lam, self.kp, self.p, self.fp, self.soc, self.ws, self.uw,
        )  # fmt: skip
        self.faults += fault > 0
        self.rejected += rej
        return nis, rej, fault

    def estimate(self) -> dict[str, float]:
        """The quantities of RECORDING.md's estimates at the present state."""
        out = np.empty(8)
        derived(self.x, self.p, self.fp, out)
        d = dict(zip(DERIVED, map(float, out), strict=True))
        d["mu0_std"] = float(kernels.mu0_std_of(self.x, self.P, self.fp))
        return d


def _voltages(u, u_next) -> np.ndarray:
    uu = np.full(4, np.nan)
    uu[0], uu[1] = float(u[0]), float(u[1])
    if u_next is not None:
        uu[2], uu[3] = float(u_next[0]), float(u_next[1])
    return uu


# --- noise covariances --------------------------------------------------------------------------


def _state_index(form: int, name: str) -> int:
    return STATE_NAMES[form].index(name)


def process_noise(rig: Rig, s: EstimatorSettings, form: int, dt: float):
    """(q_step, q_rate, q_rate2): Q = q_step + q_rate dt + q_rate2 dt^2, diagonal.

    "sensors": the voltage noise of the inverter enters the currents through 1/(sigma Ls)
    (q_rate2); unmodelled torques of 0.2 N m over 1 ms move the speeds; mu0 and the load are
    random walks of the settings' rates. "thesis": the per-step Q of thesis 4.5.2 / 5.1.
    """
    n = N_STATE[form]
    q_step, q_rate, q_rate2 = np.zeros(n), np.zeros(n), np.zeros(n)
    names = STATE_NAMES[form]
    m = rig.motor
    if s.noise == "thesis":
        # thesis 5.1: diag[1e-6 x 7, 1e-2 x 5, 1e-6] in the order of 4-26
        order_4_26 = ("i_alpha", "i_beta", "psi_alpha", "psi_beta", "omega_motor", "u_alpha", "u_beta",
                      "creepage", "creep_force", "omega_roller", "mu", "mu0", "t_load")  # fmt: skip
        thesis13 = [1e-6] * 7 + [1e-2] * 5 + [1e-6]
        by_name = dict(zip(order_4_26, thesis13, strict=True))
        by_name["theta_roller"] = 1e-8
        by_name["logit_residual_ratio"] = 1e-8
        by_name["log_mu0"] = 1e-2 / 0.09  # the thesis's 1e-2 on mu0, relative at mu0 = 0.3
        for i, name in enumerate(names):
            q_step[i] = by_name[name]
    else:
        sigma_ls = m.leakage_coefficient * m.stator_inductance
        torque_noise = 0.2**2 * 1e-3  # N^2 m^2 s
        rates = {
            "i_alpha": 1e-2,
            "i_beta": 1e-2,
            "psi_alpha": 1e-4,
            "psi_beta": 1e-4,
            "omega_motor": torque_noise / rig.equivalent_inertia**2,
            "omega_roller": torque_noise / rig.mass.roller_inertia**2,
            "mu0": s.mu0_rate,
            "t_load": s.load_rate,
            "theta_roller": 1e-10,
            "logit_residual_ratio": s.residual_ratio_logit_rate,
            "log_mu0": s.log_mu0_rate,
            # the thesis formulation's extra states: the voltage turns at the stator frequency,
            # gamma, F and mu are recomputed each step and need only a little spread
            "u_alpha": 2.0e5,
            "u_beta": 2.0e5,
            "creepage": 1e-6,
            "creep_force": 1.0,
            "mu": 1e-4,
        }
        for i, name in enumerate(names):
            q_rate[i] = rates[name]
        if form == COMPACT:
            v2 = (rig.sensors.voltage_noise_std / sigma_ls) ** 2
            q_rate2[_state_index(form, "i_alpha")] = v2
            q_rate2[_state_index(form, "i_beta")] = v2
    for name, value in s.overrides_q.items():
        if name not in names:
            raise ParameterError(f"estimator.overrides_q.{name}: not a state of the {s.formulation} formulation")
        q_step[names.index(name)] = 0.0
        q_rate[names.index(name)] = float(value)
        q_rate2[names.index(name)] = 0.0
    return q_step, q_rate, q_rate2


def initial_covariance(rig: Rig, s: EstimatorSettings, form: int) -> np.ndarray:
    sd = {
        "i_alpha": 0.1,
        "i_beta": 0.1,
        "psi_alpha": 0.5,
        "psi_beta": 0.5,
        "omega_motor": 0.5,
        "omega_roller": 0.5,
        "mu0": s.mu0_prior_std,
        "t_load": s.load_prior_std,
        "theta_roller": 0.01,
        "logit_residual_ratio": s.residual_ratio_logit_std,
        "log_mu0": s.log_mu0_prior_std,
        "u_alpha": 5.0,
        "u_beta": 5.0,
        "creepage": 0.01,
        "creep_force": 10.0,
        "mu": s.mu0_prior_std,
    }
    return np.diag([sd[name] ** 2 for name in STATE_NAMES[form]])


def channel_map(form: int, s: EstimatorSettings, counts: bool) -> np.ndarray:
    """State index of each measurement channel the settings use (-1 for the others)."""
    soc = np.array(STATE_OF_CHANNEL[form], dtype=np.int64)
    used = set(MEASUREMENT_SETS[s.measurements])
    if counts and CH_W_R in used and soc[CH_THETA_R] >= 0:
        used.discard(CH_W_R)
        used.add(CH_THETA_R)
    for c in range(N_CH):
        if c not in used:
            soc[c] = -1
    return soc


def initial_state(rig: Rig, s: EstimatorSettings, form: int, z: np.ndarray) -> np.ndarray:
    """A first state from the first measurements: currents and speeds as measured, the rotor
    flux from the current (a magnetised machine at low load), the roller in rolling contact
    where not measured, mu0 at its prior."""
    names = STATE_NAMES[form]
    x = np.zeros(len(names))
    g = rig.geometry
    lm = rig.motor.magnetizing_inductance

    def val(ch, default=0.0):
        v = z[ch]
        return float(v) if np.isfinite(v) else default

    w_m = val(CH_W_M)
    w_r = val(CH_W_R, g.wheel_radius * w_m / (g.gear_ratio * g.roller_radius))
    values = {
        "i_alpha": val(CH_I_A),
        "i_beta": val(CH_I_B),
        "psi_alpha": lm * val(CH_I_A),
        "psi_beta": lm * val(CH_I_B),
        "omega_motor": w_m,
        "omega_roller": w_r,
        "mu0": s.mu0_initial,
        "t_load": val(CH_T_LOAD),
        "theta_roller": val(CH_THETA_R),
        "logit_residual_ratio": math.log(s.residual_ratio / (1.0 - s.residual_ratio)),
        "log_mu0": math.log(s.mu0_initial),
        "u_alpha": val(CH_U_A),
        "u_beta": val(CH_U_B),
        "creepage": 0.0,
        "creep_force": 0.0,
        "mu": s.mu0_initial,
    }
    for i, name in enumerate(names):
        x[i] = values[name]
    return x


def measurement_variances(rig: Rig, s: EstimatorSettings, columns: dict, n: int, encoder_window_speed_var: float):
    """Variance of each channel per sample (n, N_CH) from the sensor specification."""
    sens = rig.sensors
    r = np.zeros((n, N_CH))
    if s.noise == "thesis":
        r[:] = 1e-6
    else:
        r[:, CH_I_A] = r[:, CH_I_B] = sens.current_noise_std**2
        r[:, CH_W_M] = sens.motor_speed_noise_std**2
        r[:, CH_U_A] = r[:, CH_U_B] = sens.voltage_noise_std**2
        r[:, CH_W_R] = encoder_window_speed_var
        tpa = rig.load.torque_per_amp
        rel, absolute = sens.hall_clamp_accuracy
        t_load = np.nan_to_num(np.asarray(columns.get("t_load", np.zeros(n)), float))
        r[:, CH_T_LOAD] = (tpa * absolute) ** 2 + (rel * t_load) ** 2
    # the count is an angle: quantisation of one pulse, uniform
    r[:, CH_THETA_R] = (2 * math.pi / sens.encoder_pulses_per_rev) ** 2 / 12.0
    for name, value in s.overrides_r.items():
        chans = [c for c, col in CHANNEL_COLUMN.items() if col == name]
        if not chans:
            raise ParameterError(f"estimator.overrides_r.{name}: not a measured column")
        r[:, chans[0]] = float(value)
    return r


__all__ = [
    "EstimatorSettings",
    "KalmanEstimator",
    "MEASUREMENT_SETS",
    "N_OUT",
    "O_FAULT",
    "O_MU0_STD",
    "O_NIS",
    "O_REJECTED",
]
