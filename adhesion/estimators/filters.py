"""The estimators behind one interface: settings, noise covariances, and the stepping filter.

>>> est = KalmanEstimator(rig, EstimatorSettings(kind="ukf", measurements="z2"))
>>> est.initialise(first_measurement)
>>> est.predict(u_alpha, u_beta, dt); est.update(z)      # or est.step(z, u, dt)
>>> est.mean, est.covariance, est.estimate()

``estimate_recording`` runs a whole recording in one compiled loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from adhesion.estimators import loops, steps
from adhesion.estimators.linalg import merwe_weights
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
    F_B_SPREAD,
    F_D,
    F_D_HIGH,
    F_D_LOW,
    F_DETUNED_STD,
    F_FN_STD,
    F_FORM,
    F_INFLATE,
    F_INVERTER_RATE,
    F_MEMORY_RATE,
    F_MU_MAX,
    F_MU_MIN,
    F_MU_VAR_MAX,
    F_MU_WALK,
    F_NIS_HIGH,
    F_NIS_LOW,
    F_NIS_WINDOW,
    F_ORDER,
    F_RR_TORQUE,
    F_SLOPE_STD,
    F_STIFF,
    F_TL_MAX,
    F_TORQUE_STD,
    F_UNTOLD_RATE,
    FORMULATIONS,
    N_CH,
    N_F,
    N_STATE,
    STATE_INDEX,
    STATE_NAMES,
    STATE_OF_CHANNEL,
    derived,
    ix_mu0,
)
from adhesion.estimators.steps import (
    DERIVED_NAMES,
    ESTIMATOR_KINDS,
    K_ALPHA,
    K_BETA,
    K_GATE,
    K_KAPPA,
    N_DERIVED,
    N_K,
    N_OUT,
    O_FAULT,
    O_MU0_STD,
    O_NIS,
    O_REJECTED,
    FilterParts,
    ProcessNoise,
    SigmaWeights,
    make_workspace,
)
from adhesion.params import ParameterError, Rig
from adhesion.plant import plant_parameters
from adhesion.tables import FieldError, check_fields, spec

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
TIME_TOLERANCE = 1e-9  # s: sample times carry rounding


@dataclass(frozen=True)
class EstimatorSettings:
    """How a filter is built. Every field can come from a configuration file ([estimator])."""

    kind: str = spec("ukf", choices=tuple(ESTIMATOR_KINDS))  # a registered kind (the thesis 4.3 "kf" is estimators.kf)
    formulation: str = spec("compact", choices=tuple(FORMULATIONS))  # compact (11 states) or thesis (13 of 4-26)
    measurements: str = spec("z1", choices=("z1", "z2", "z3", "motor"))  # thesis 5-3..5-5, motor: 4-25
    use_counts: bool = True  # roller encoder counts as an angle measurement where recorded
    noise: str = spec("sensors", choices=("sensors", "thesis"))  # Q and R from the rig's sensors, or the thesis's
    residual_ratio: float = spec(0.35, unit="-", gt=0.0, lt=1.0)  # prior mean (compact) or fixed value (thesis) of D
    residual_ratio_logit_std: float = spec(0.5, unit="-", gt=0.0)  # prior standard deviation of logit D (compact)
    residual_ratio_logit_rate: float = spec(0.0, unit="1/s", ge=0.0)  # random walk of logit D
    # the rotor resistance (compact): its log against the rig file's, a slow random walk. Copper
    # gains 0.39 %/K, so a motor 75 K above the file's temperature has R_r 30 % up: 2 sigma
    rotor_resistance_log_std: float = spec(0.15, unit="-", gt=0.0)
    rotor_resistance_log_rate: float = spec(1e-3, unit="1/s", ge=0.0)
    # ... corrected only while the motor's torque is above this share of its rated torque (below, held)
    rotor_resistance_torque_share: float = spec(0.1, unit="-", ge=0.0, le=1.0)
    # random walk of log mu0 (compact): slow enough that D is learnt across operating points
    log_mu0_rate: float = spec(0.1, unit="1/s", ge=0.0)
    log_mu0_prior_std: float = spec(1.0, unit="-", gt=0.0)  # prior (and largest) standard deviation of log mu0
    warmup: float = spec(0.25, unit="s", ge=0.0)  # the first estimates are "unknown"; mu0 restarts after
    mu0_initial: float = spec(0.3, unit="-", gt=0.0)  # prior mean of mu0
    mu0_prior_std: float = spec(0.3, unit="-", gt=0.0)  # prior (and largest) standard deviation of mu0
    mu0_rate: float = spec(0.05, unit="1/s", ge=0.0)  # random walk of mu0: variance added per second
    # random walk of the load torque; None: in proportion to the rig's load scale L (contacts x
    # F_N x roller radius), as 25 N^2 m^2/s is to the shipped rig's L of 113.78 N m
    load_rate: float | None = spec(None, unit="N^2 m^2/s", ge=0.0)
    # prior standard deviation of the load (0+: known zero); None: 5 N m in the shipped rig's proportion
    load_prior_std: float | None = spec(None, unit="N m", gt=0.0)
    mu0_min: float = spec(0.005, unit="-", gt=0.0)
    mu0_max: float = spec(1.2, unit="-", gt=0.0)
    # bound of the load estimate; None: 500 N m in the shipped rig's proportion
    load_max: float | None = spec(None, unit="N m", gt=0.0)
    # the generator's load resistance where the test set it and the recording does not say
    # (metadata load_resistance); z3 then tells the roller's speed from the load read by its law
    load_resistance: float | None = spec(None, unit="ohm", ge=0.0, finite=False)
    inverter_rate: float = spec(10_000.0, unit="Hz", gt=0.0)  # voltage updates of the inverter (held between)
    # steps of the filter: at most this often, each taking the samples since the last as a block
    # (loops.run_batch, steps.block_measurement); the rows between hold its outputs (None: every sample)
    filter_rate: float | None = spec(None, unit="Hz", gt=0.0)
    integrator_order: int = spec(2, choices=(2, 4))  # 2: Heun, 4: classical Runge-Kutta (sub-steps from the contact)
    # Heun: where the contact's slip mode is too stiff for one explicit sub-step, that mode is
    # integrated exponentially (model.process) and the sub-steps set by the electrical part alone
    stiff_integration: bool = True
    alpha: float = spec(0.1, unit="-", gt=0.0, le=1.0)  # sigma-point spread
    beta: float = spec(2.0, unit="-", ge=0.0)
    kappa: float = spec(0.0, unit="-")
    gate: float = spec(0.0, unit="-", ge=0.0)  # reject innovations beyond gate standard deviations (0: never)
    # what the rig file does not know, carried into the interval of mu0 (not into the filter's
    # state): see steps.model_variance and docs/estimation.md. The creep force per creepage
    # known to this (Polach's k_A 0.6..1 and k_S 0.2..0.4 of contaminants):
    model_slope_rel_std: float = spec(0.25, unit="-", ge=0.0, le=1.0)
    normal_force_rel_std: float = spec(0.1, unit="-", ge=0.0, le=1.0)  # the normal force not what was set
    torque_scale_rel_std: float = spec(0.05, unit="-", ge=0.0, le=1.0)  # the drive's torque constant
    # the torque constant trusted only to this while the currents misfit the motor model (the
    # monitor's electrical group: an error standing in the flux's frame, another motor) and the speeds
    # still fit; 0: one monitor of every channel, a misfit anywhere unknown
    detuned_torque_rel_std: float = spec(0.25, unit="-", ge=0.0, le=1.0)
    # how fast what an excitation taught of the model term is forgotten beyond the filter's own
    # random walk of ln mu0, which already forgets it (0: not counted twice)
    model_memory_rate: float = spec(0.0, unit="1/s", ge=0.0)
    # the published interval of ln mu0 widens at this rate (variance per second) for as long as the
    # data have not told mu0 (no update took half of what the filter's random walk added): a
    # contaminant that begins or ends while the contact is not worked changes mu0 unseen
    untold_log_mu0_rate: float = spec(0.5, unit="1/s", ge=0.0)
    # the curve's shape in gross slip: the D a contaminant may have (thesis Table 2-1: 0.1..0.6;
    # None: the filter's own D) and B within [B / s, B s] (s = 1: B known)
    residual_ratio_range: tuple[float, float] | None = spec((0.1, 0.6), unit="-")
    friction_decay_spread: float = spec(2.0, unit="-", ge=1.0, le=10.0)
    # the consistency monitor (steps.watch): the NIS per measured channel averaged over the
    # window; inconsistent beyond nis_high until below nis_low, the variance of ln mu0 growing
    # at inconsistent_inflation meanwhile
    nis_window: float = spec(0.2, unit="s", gt=0.0)
    nis_high: float = spec(1.6, unit="-", gt=0.0)
    nis_low: float = spec(1.2, unit="-", gt=0.0)
    inconsistent_inflation: float = spec(1.0, unit="1/s", ge=0.0)
    encoder_speed_variance: float | None = spec(None, unit="(rad/s)^2", gt=0.0)  # None: from the recording's quantum
    overrides_q: dict[str, float] = field(default_factory=dict)  # state name -> process noise rate [unit^2/s]
    overrides_r: dict[str, float] = field(default_factory=dict)  # column name -> measurement variance [unit^2]

    def __post_init__(self):
        check_fields(self, "estimator")
        if not self.mu0_min < self.mu0_max:
            raise FieldError("mu0_min", f"{self.mu0_min} must be below mu0_max {self.mu0_max}", "estimator")
        if self.residual_ratio_range is not None:
            lo, hi = self.residual_ratio_range
            if not 0.0 <= lo < hi <= 1.0:
                raise FieldError(
                    "residual_ratio_range", f"need 0 <= low < high <= 1, got {self.residual_ratio_range}", "estimator"
                )
        if not self.nis_low <= self.nis_high:
            raise FieldError("nis_low", f"{self.nis_low} must not exceed nis_high {self.nis_high}", "estimator")
        if not self.mu0_min <= self.mu0_initial <= self.mu0_max:
            raise FieldError("mu0_initial", f"{self.mu0_initial} must lie in [mu0_min, mu0_max]", "estimator")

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


@numba.njit(cache=True)
def output_tallies(out):
    """(rows with a fault code, NaN counting, and the measurements the gate refused) of a run's
    outputs, in one pass: two numpy reductions over a column cost more than the pass."""
    faults = 0
    rejected = 0.0
    for k in range(out.shape[0]):
        if out[k, O_FAULT] != 0.0:
            faults += 1
        rejected += out[k, O_REJECTED]
    return faults, rejected


class KalmanEstimator(GaussianEstimate):
    """A Kalman filter of one axle of a registered kind (steps.ESTIMATOR_KINDS: unscented or
    extended), stepping sample by sample or running over a batch in one compiled call."""

    def __init__(self, rig: Rig, settings: EstimatorSettings | None = None, sample_period: float | None = None):
        self.rig = rig
        self.settings = s = settings or EstimatorSettings()
        self.form = FORMULATIONS[s.formulation]
        self.kind = ESTIMATOR_KINDS[s.kind].code
        self.n = N_STATE[self.form]
        self.p = plant_parameters(rig)
        fp = np.zeros(N_F)
        fp[F_FORM] = self.form
        fp[F_D] = s.residual_ratio
        fp[F_MU_MIN] = s.mu0_min
        fp[F_MU_MAX] = s.mu0_max
        fp[F_MU_VAR_MAX] = (s.log_mu0_prior_std if self.form == COMPACT else s.mu0_prior_std) ** 2
        fp[F_TL_MAX] = load_settings(rig, s)[2]
        fp[F_ORDER] = s.integrator_order
        fp[F_INVERTER_RATE] = s.inverter_rate
        fp[F_STIFF] = 1.0 if s.stiff_integration else 0.0
        fp[F_SLOPE_STD] = s.model_slope_rel_std
        fp[F_FN_STD] = s.normal_force_rel_std
        fp[F_TORQUE_STD] = s.torque_scale_rel_std
        fp[F_DETUNED_STD] = s.detuned_torque_rel_std
        # no range: D as the filter has it (the spread term then comes from B alone)
        fp[F_D_LOW], fp[F_D_HIGH] = s.residual_ratio_range or (-1.0, -1.0)
        fp[F_B_SPREAD] = s.friction_decay_spread
        fp[F_NIS_WINDOW], fp[F_NIS_HIGH], fp[F_NIS_LOW] = s.nis_window, s.nis_high, s.nis_low
        fp[F_INFLATE] = s.inconsistent_inflation
        fp[F_RR_TORQUE] = s.rotor_resistance_torque_share * rig.motor.rated_torque
        # the excitation memory: the filter's own variance of ln mu0 grows by its random walk
        # after an excitation, and that is summed with this term, so the term itself is held
        fp[F_MEMORY_RATE] = s.model_memory_rate
        self.fp = fp
        self.mon = steps.new_monitor(fp)
        kp = np.zeros(N_K)
        kp[K_ALPHA], kp[K_BETA], kp[K_KAPPA], kp[K_GATE] = s.alpha, s.beta, s.kappa, s.gate
        self.kp = kp
        wm, wc = np.empty(2 * self.n + 1), np.empty(2 * self.n + 1)
        self.weights = SigmaWeights(wm, wc, float(merwe_weights(self.n, s.alpha, s.beta, s.kappa, wm, wc)))
        self.ws, self.uw = make_workspace(self.n)
        dt = sample_period if sample_period is not None else 1.0 / rig.sampling.rate
        self.noise = ProcessNoise(*process_noise(rig, s, self.form, dt))
        # the random walk of mu0 (its variance per second, as P has it) and the published interval's
        # own growth while the data do not tell mu0 (steps.watch, steps.untold_variance)
        fp[F_MU_WALK] = self.noise.rate[ix_mu0(self.form)]
        fp[F_UNTOLD_RATE] = s.untold_log_mu0_rate
        self.P0 = initial_covariance(rig, s, self.form)
        self.x = np.zeros(self.n)
        self.P = self.P0.copy()
        self.x_safe = self.x.copy()
        self.soc = channel_map(self.form, s, counts=False)
        self.faults = 0
        self.rejected = 0
        # the least time between steps (0: every sample), and the time of the state and the
        # voltage held from it, then the last step's outputs, carried from batch to batch
        self.period = 0.0 if s.filter_rate is None else 1.0 / s.filter_rate
        self.clock = np.full(loops.N_CLOCK, np.nan)
        self.last_row = np.full(N_OUT, np.nan)
        self.block = steps.make_block(self.n)
        self._run_batch: Callable | None = None  # loops.run_batch's compiled entry point for this filter's types

    @property
    def parts(self) -> FilterParts:
        """The filter as the compiled steps take it (its arrays, not copies)."""
        return FilterParts(self.kind, self.x, self.P, self.x_safe, self.P0, self.noise, self.weights, self.kp,
                           self.p, self.fp, self.soc, self.mon, self.ws, self.uw)  # fmt: skip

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
        steps.reset_monitor(self.mon, self.fp, quiet=self.settings.warmup)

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
        index = STATE_INDEX[self.form]
        for name, value in prior.items():
            if name in index:
                i = index[name]
                self.x[i] = value
                self.P[i, :] = 0.0
                self.P[:, i] = 0.0
                self.P[i, i] = self.P0[i, i]
        self.x_safe[:] = self.x
        steps.reset_monitor(self.mon, self.fp, memory_only=True)
        if np.isfinite(self.last_row[0]):
            # a multi-rate filter's rows until its next step hold its last outputs: they are the
            # restarted state's now, not what the warm-up had taught (a false claim otherwise)
            steps.write_output(self.last_row, self.x, self.P, float(self.last_row[O_NIS]), 0, 0, self.p, self.fp,
                               np.empty(N_DERIVED), self.mon)  # fmt: skip

    def predict(self, u: np.ndarray, dt: float, u_next: np.ndarray | None = None) -> bool:
        """Propagate mean and covariance over dt [s] from the stator voltage u = (u_a, u_b) [V]
        at the start of the step (and u_next at its end, where known: see stage_voltages)."""
        return steps.predict(
            self.kind, self.x, self.P, _voltages(u, u_next), dt, self.noise, self.weights, self.p, self.fp, self.ws
        )

    def update(self, z: np.ndarray, r: np.ndarray) -> tuple[float, int]:
        """Correct with measurement vector z and variances r (both N_CH; NaN in z = absent)."""
        b = self.block
        b.aux_of[:] = -1
        return steps.linear_update(
            self.x, self.P, z, r, self.soc, self.kp[K_GATE], self.uw, -1, b.aux_of, b.aux_rows, b.aux_means, b.aux_cov
        )

    def step(self, z: np.ndarray, r: np.ndarray, u: np.ndarray, dt: float, u_next=None) -> tuple[float, int, int]:
        """Predict from the voltage u over dt, update with z (variances r), guard; in one compiled
        call. Returns (nis, rejected, fault)."""
        nis, rej, fault = steps.filter_step(self.parts, z, r, _voltages(u, u_next), dt, self.block)
        self.faults += fault > 0
        self.rejected += rej
        return nis, rej, fault

    def run(
        self,
        z: np.ndarray,
        r: np.ndarray,
        u: np.ndarray,
        t: np.ndarray,
        out: np.ndarray | None = None,
        continuing: bool = True,
        friction_restart_at: float | None = None,
    ) -> np.ndarray:
        """Run over a batch of samples in compiled calls; returns ``out`` (len(t), N_OUT).

        z, r : (N, N_CH) measurements (NaN = none) and their variances; u : (N, 2) stator
        voltages [V]; t : (N,) times [s].
        continuing : the first sample follows the filter's previous batch: the filter predicts
            from its last step (:attr:`clock`). Without it the first sample is the filter's
            first (no prediction into it).
        friction_restart_at : a time [s] (the end of the warm-up): the friction states restart
            from their priors at the first sample at or after it (:meth:`restart_friction`),
            if that sample is in this batch. Batches of any size and rate restart alike.

        With a filter rate (EstimatorSettings.filter_rate) the filter steps at most that often,
        and the rows between its steps hold its last outputs (loops.run_batch).
        """
        z, r, u, t = _floats(z, 2, "z"), _floats(r, 2, "r"), _floats(u, 2, "u"), _floats(t, 1, "t")
        n = len(t)
        out = np.empty((n, N_OUT)) if out is None else out
        if out.dtype != np.float64 or out.ndim != 2 or not (out.flags.c_contiguous and out.flags.writeable):
            raise ValueError("out: a writable C-contiguous (N, N_OUT) array of float64")
        if not continuing:
            self.clock[:] = np.nan
        elif not math.isfinite(self.clock[loops.CLOCK_T]):
            raise ValueError("a continuing run needs a filter that has run before")
        split = n if friction_restart_at is None else int(np.searchsorted(t, friction_restart_at - TIME_TOLERANCE))
        if split >= n:  # no restart in this batch
            self._run_span(z, r, u, t, out)
            return out
        if split > 0:
            self._run_span(z[:split], r[:split], u[:split], t[:split], out[:split])
        self.restart_friction()
        self._run_span(z[split:], r[split:], u[split:], t[split:], out[split:])
        return out

    def _run_span(self, z, r, u, t, out) -> None:
        if len(t) == 0:
            return
        args = (self.parts, z, r, u, t, out, self.period, self.clock, self.last_row, self.block)
        if self._run_batch is None:
            self._run_batch = entry_point(loops.run_batch, args)
        # the compiled entry point itself: numba's dispatcher would match the types of the
        # filter's nested tuples of arrays on every call (15 us a batch, against 5 us); they are
        # the same by construction (float64 arrays of fixed ranks), and run() coerces the rest
        self._run_batch(*args)
        faults, rejected = output_tallies(out)
        self.faults += faults
        self.rejected += int(rejected)

    def estimate(self) -> dict[str, float]:
        """The quantities of docs/recording.md's estimates at the present state, as a replay writes
        them: the published interval, the adhesion in use, and mu0 the interval's middle where
        both ends exist (else the filter's mean)."""
        row = np.full(steps.N_OUT, np.nan)
        derived(self.x, self.p, self.fp, row)
        model_var = steps.published_model_variance(self.fp, self.mon)
        log_var = steps.log_mu0_variance(self.x, self.P, self.fp, self.p, model_var)
        steps.write_interval(row, self.x, self.fp, self.p, log_var, steps.torque_std_of(self.fp, self.mon))
        steps.publish_interval(row, self.mon)  # (the state's bound is the last step's: the window holds)
        d = dict(zip(DERIVED_NAMES, map(float, row[:N_DERIVED]), strict=True))
        d.update(
            mu0_low=float(row[steps.O_MU0_LOW]),
            mu0_high=float(row[steps.O_MU0_HIGH]),
            log_mu0_std=float(row[steps.O_LOG_MU0_STD]),
            mu_used=float(row[steps.O_MU_USED]),
            mu_used_std=float(row[steps.O_MU_USED_STD]),
        )
        d["mu0"] = float(published_mu0(d["mu0"], d["mu0_low"], d["mu0_high"]))
        d["mu0_std"] = float(steps.mu0_std_of(self.x, self.P, self.fp, self.p, model_var))
        d["mu_std"] = float(steps.mu_std_of(self.x, self.P, self.fp, self.p, model_var))
        return d


def published_mu0(mean, low, high):
    """The best single value of mu0: the interval's geometric middle where both ends exist (the
    adhesion in use may have raised the low end above the filter's own mean), else the mean."""
    mean, low, high = np.asarray(mean, float), np.asarray(low, float), np.asarray(high, float)
    both = (low > 0.0) & np.isfinite(high)
    return np.where(both, np.sqrt(np.where(both, low * high, 1.0)), mean)


def _numba_form(value):
    """What numba's type of an argument depends on: an array's dtype, rank, layout, whether it
    is writable and aligned; a tuple's class and its items'; a scalar's type (and an int's size).
    numba.typeof of a filter's nested tuples of arrays takes about 2 ms, this about 0.1 ms."""
    if isinstance(value, np.ndarray):
        f = value.flags
        return (value.dtype.str, value.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    if isinstance(value, tuple):
        return (type(value), tuple(map(_numba_form, value)))
    if isinstance(value, int):
        return (type(value), value.bit_length() > 63)
    return type(value)


# compiled entry points by kernel and the numba form of their arguments: a filter made afresh
# (a source that restarts, an axle admitted again or resumed after shedding) would pay
# numba.typeof of its nested tuples each time
_ENTRY_POINTS: dict = {}


def entry_point(kernel, args: tuple):
    """The compiled entry point of the numba function ``kernel`` for arguments of the types of
    ``args``: called directly, it skips the dispatcher's matching of their types (15 us for a
    filter's nested tuples, against 5 us for the call). The caller keeps the types of later
    arguments those of ``args`` (dtypes above all: the entry point does not check them)."""
    key = (kernel, _numba_form(args))
    entry = _ENTRY_POINTS.get(key)
    if entry is None:
        entry = _ENTRY_POINTS[key] = kernel.compile(tuple(map(numba.typeof, args)))
    return entry


def _floats(a, ndim: int, name: str) -> np.ndarray:
    """An argument of the compiled run as a C-contiguous float64 array of its rank (a copy only
    where it is not one already)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != ndim:
        raise ValueError(f"{name}: an array of {ndim} dimension(s), got {a.ndim}")
    return a


def _voltages(u, u_next) -> np.ndarray:
    uu = np.full(4, np.nan)
    uu[0], uu[1] = float(u[0]), float(u[1])
    if u_next is not None:
        uu[2], uu[3] = float(u_next[0]), float(u_next[1])
    return uu


# --- noise covariances --------------------------------------------------------------------------


def _state_index(form: int, name: str) -> int:
    return STATE_INDEX[form][name]


# the load's prior standard deviation (and its random walk's per root second) and its bound, as
# shares of load_torque_scale: 5 N m and 500 N m on the shipped rig (L = 113.78 N m), whose
# generator loads reach 26 N m. Held absolute, a rig of a hundred times its power (loads of
# 2600 N m) had its load clipped and its model called inconsistent all of the time
LOAD_REL_STD = 5.0 / 113.78
LOAD_REL_MAX = 500.0 / 113.78
# the unmodelled torque on the shafts (the speeds' process noise), as a share of the motor's rated
# torque: 0.2 N m over 1 ms on the shipped rig's 4.78 N m. Held absolute, a motor of a third of
# its power followed its speed sensors' noise as torque and took its creepage for mu0 (braking_low
# missed 15 % of the time), and one a hundred times it trusted its speeds too much
TORQUE_NOISE_REL = 0.2 / 4.78


def load_torque_scale(rig: Rig) -> float:
    """L [N m]: the roller's torque at a friction of 1, contacts x F_N x roller radius (what a
    load torque is in proportion to: the contacts carry it)."""
    return rig.geometry.contacts * rig.mass.normal_force * rig.geometry.roller_radius


def load_settings(rig: Rig, s: EstimatorSettings) -> tuple[float, float, float]:
    """(random walk [N^2 m^2/s], prior standard deviation [N m], bound [N m]) of the load torque:
    the settings where given, else in proportion to the rig's load scale."""
    scale = load_torque_scale(rig)
    rate = (LOAD_REL_STD * scale) ** 2 if s.load_rate is None else s.load_rate
    prior = LOAD_REL_STD * scale if s.load_prior_std is None else s.load_prior_std
    bound = LOAD_REL_MAX * scale if s.load_max is None else s.load_max
    return rate, prior, bound


def process_noise(rig: Rig, s: EstimatorSettings, form: int, dt: float):
    """(q_step, q_rate, q_rate2): Q = q_step + q_rate dt + q_rate2 dt^2, diagonal.

    "sensors": the voltage noise of the inverter enters the currents through 1/(sigma Ls)
    (q_rate2); unmodelled torques of TORQUE_NOISE_REL of the rated torque over 1 ms move the
    speeds (0.2 N m on the shipped rig); mu0 and the load are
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
        by_name["log_rotor_resistance"] = 1e-8
        by_name["log_mu0"] = 1e-2 / 0.09  # the thesis's 1e-2 on mu0, relative at mu0 = 0.3
        for i, name in enumerate(names):
            q_step[i] = by_name[name]
    else:
        sigma_ls = m.leakage_coefficient * m.stator_inductance
        torque_noise = (TORQUE_NOISE_REL * rig.motor.rated_torque) ** 2 * 1e-3  # N^2 m^2 s
        rates = {
            "i_alpha": 1e-2,
            "i_beta": 1e-2,
            "psi_alpha": 1e-4,
            "psi_beta": 1e-4,
            "omega_motor": torque_noise / rig.equivalent_inertia**2,
            "omega_roller": torque_noise / rig.mass.roller_inertia**2,
            "mu0": s.mu0_rate,
            "t_load": load_settings(rig, s)[0],
            "theta_roller": 1e-10,
            "logit_residual_ratio": s.residual_ratio_logit_rate,
            "log_rotor_resistance": s.rotor_resistance_log_rate,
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
        "t_load": load_settings(rig, s)[1],
        "theta_roller": 0.01,
        "logit_residual_ratio": s.residual_ratio_logit_std,
        "log_rotor_resistance": s.rotor_resistance_log_std,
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
        "log_rotor_resistance": 0.0,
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


def load_variance_terms(rig: Rig) -> tuple[float, float]:
    """(floor [N^2 m^2], rel): the variance of the load torque the Hall clamp gives is
    floor + (rel t_load)^2, an absolute and a relative part (:func:`load_variance`)."""
    rel, absolute = rig.sensors.hall_clamp_accuracy
    return (rig.load.torque_per_amp * absolute) ** 2, rel


def load_variance(rig: Rig, t_load) -> np.ndarray:
    """Variance [N^2 m^2] of the load torque the Hall clamp gives (NaN loads: the floor)."""
    floor, rel = load_variance_terms(rig)
    t_load = np.asarray(t_load, float)
    t_load = np.where(np.isfinite(t_load), t_load, 0.0)  # (nan_to_num costs several times more)
    return floor + (rel * t_load) ** 2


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
        # a source that knows its "roller" speed's own uncertainty (a vehicle's speed estimate) gives it
        given = np.asarray(columns.get("omega_roller_variance", ()), float)
        if given.shape == (n,):
            r[:, CH_W_R] = np.where(np.isfinite(given) & (given > 0), given, encoder_window_speed_var)
        r[:, CH_T_LOAD] = load_variance(rig, columns.get("t_load", np.zeros(n)))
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
