"""Run an estimator over a recording: docs/recording.md samples in, docs/recording.md estimates out."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from adhesion.contact_state import SlipFrictionSettings
from adhesion.detect import UNKNOWN, UNSURE, ConditionClassifier, ConditionSettings, certainty_words, condition_words
from adhesion.estimators.episode import episode_parameters, narrow_by_episode, new_episode_state
from adhesion.estimators.filters import (
    CHANNEL_COLUMN,
    MEASUREMENT_SETS,
    TIME_TOLERANCE,
    EstimatorSettings,
    KalmanEstimator,
    measurement_variances,
    published_mu0,
)
from adhesion.estimators.model import CH_T_LOAD, CH_THETA_R, CH_W_R, N_CH
from adhesion.estimators.roller_speed import RollerSpeedSettings, adhesion_without_roller
from adhesion.estimators.steps import (
    DERIVED_NAMES,
    N_OUT,
    O_DETUNED,
    O_FAULT,
    O_INCONSISTENT,
    O_LOG_MU0_STD,
    O_MU0_HIGH,
    O_MU0_LOW,
    O_MU0_STD,
    O_MU_STD,
    O_MU_USED,
    O_MU_USED_STD,
    O_NIS,
    O_NIS_WINDOW,
    O_REJECTED,
    O_T_E,
)
from adhesion.params import ParameterError, Rig
from adhesion.recording import REQUIRED_SAMPLE_COLUMNS, Recording, RecordingError
from adhesion.units import check_recording_units


@dataclass
class ReplayReport:
    samples: int = 0
    nan_samples: int = 0  # samples with a missing (NaN) input signal: skipped for that signal
    rejected: int = 0  # measurements refused by the innovation gate
    faults: int = 0  # filter restarts
    used_counts: bool = False
    sample_rate: float = math.nan

    def lines(self) -> list[str]:
        return [
            f"samples             {self.samples} at {self.sample_rate:.0f} Hz",
            f"NaN samples         {self.nan_samples} (skipped, not propagated)",
            f"rejected / faults   {self.rejected} / {self.faults}",
            "roller angle        "
            + ("from encoder counts" if self.used_counts else "speed from the omega_roller column"),
        ]


def _needs(settings: EstimatorSettings) -> list[str]:
    chans = MEASUREMENT_SETS[settings.measurements]
    need = []
    if CH_W_R in chans:
        need.append("omega_roller")
    if CH_T_LOAD in chans:
        need.append("t_load")
    return need


def check_recording_fits(rec: Recording, settings: EstimatorSettings) -> bool:
    """Refuse a recording that lacks a signal of the measurement set; True if counts are usable."""
    for col in REQUIRED_SAMPLE_COLUMNS:
        if col not in rec:
            raise RecordingError(f"recording has no column {col!r}, which every estimator needs")
        if not rec.measured(col):
            raise RecordingError(f"recording column {col!r} holds no finite value; every estimator needs it")
    counts = settings.use_counts and rec.measured("roller_count") and settings.formulation == "compact"
    for col in _needs(settings):
        if col == "omega_roller" and counts:
            continue
        if not rec.measured(col):
            alt = " (nor roller_count)" if col == "omega_roller" else ""
            raise ParameterError(
                f"measurement set {settings.measurements} needs {col!r}, which the recording does not measure{alt}; "
                f"use a set without it (z2 needs no t_load, z3 no omega_roller)"
            )
    return bool(counts)


def encoder_speed_variance(omega_roller: np.ndarray) -> float:
    """Variance of an encoder speed from its quantum (the smallest step between its values)."""
    w = omega_roller[np.isfinite(omega_roller)]
    steps = np.abs(np.diff(w))
    steps = steps[steps > 1e-9]
    if steps.size == 0:
        return 0.25
    quantum = float(np.quantile(steps, 0.05))
    return max(quantum**2 / 6.0, 1e-4)


def measurement_matrix(rec: Recording, rig: Rig, use_counts: bool) -> np.ndarray:
    n = len(rec)
    z = np.full((n, N_CH), np.nan)
    for ch, col in CHANNEL_COLUMN.items():
        if ch == CH_THETA_R or col not in rec:
            continue
        z[:, ch] = np.asarray(rec[col], float)
    if use_counts:
        ppr = rig.sensors.encoder_pulses_per_rev
        # the middle of the pulse the count stands for
        z[:, CH_THETA_R] = (np.asarray(rec["roller_count"], float) + 0.5) * 2 * math.pi / ppr
    return z


def estimate_recording(
    rec: Recording,
    rig: Rig,
    settings: EstimatorSettings | None = None,
    conditions: ConditionSettings | None = None,
    every: int = 1,
    progress: Callable[[int, int], None] | None = None,
    chunk: int = 50_000,
) -> tuple[Recording, ReplayReport]:
    """Estimates (docs/recording.md columns, plus omega_motor, nis, fault) for every ``every``-th sample.

    The filter runs on every sample; ``every`` only thins the output.
    """
    settings = settings or EstimatorSettings()
    if every < 1:
        raise ParameterError(f"every: at least 1, got {every}")
    counts = check_recording_fits(rec, settings)
    check_recording_units(rec, rig)
    t = np.asarray(rec["t"], float)
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0 / rig.sampling.rate
    est = KalmanEstimator(rig, settings, sample_period=dt)
    z = measurement_matrix(rec, rig, counts)
    u = np.column_stack([np.asarray(rec["u_alpha"], float), np.asarray(rec["u_beta"], float)])
    columns = {c: np.asarray(rec[c]) for c in rec.names}
    w_var = settings.encoder_speed_variance
    if w_var is None:
        w_var = encoder_speed_variance(np.asarray(rec["omega_roller"], float)) if rec.measured("omega_roller") else 1.0
    r = measurement_variances(rig, settings, columns, n, w_var)
    report = ReplayReport(samples=n, used_counts=counts, sample_rate=1.0 / dt)
    used_cols = [CHANNEL_COLUMN[c] for c in MEASUREMENT_SETS[settings.measurements] if CHANNEL_COLUMN[c] in rec]
    bad = np.zeros(n, dtype=bool)
    for col in used_cols:
        bad |= ~np.isfinite(np.asarray(rec[col], float))
    report.nan_samples = int(bad.sum())
    out = _run_over(est, z, r, u, t, counts, settings.warmup, settings.mu0_prior_std, progress, chunk)
    # the rows before the first sample with every motor signal were not run (NaN): no books
    report.rejected = int(np.nansum(out[:, O_REJECTED]))
    report.faults = int(np.count_nonzero(np.nan_to_num(out[:, O_FAULT])))
    degraded = CH_W_R not in MEASUREMENT_SETS[settings.measurements]
    ordered = _estimate_columns(t, out, every, ConditionClassifier(conditions), degraded)
    if settings.measurements == "z3":  # (the thesis's motor-only EKF of 4-25 stays as it was)
        load_resistance = recording_load_resistance(rec, settings)
        # the filter's torque from the currents, but during its warm-up (its first estimates
        # are not yet its best) the drive's own command where the recording has it
        torque = out[:, O_T_E].copy()
        if rec.measured("t_e_command"):
            warm = t < t[0] + settings.warmup
            torque[warm] = np.asarray(rec["t_e_command"], float)[warm]
        without = adhesion_without_roller(
            t,
            np.asarray(rec["omega_motor"], float),
            torque,
            np.asarray(rec["t_load"], float) if rec.measured("t_load") else None,
            rig,
            RollerSpeedSettings(load_resistance=load_resistance),
            RIG_SLIP_FRICTION,
            conditions,
        )
        without["slipping"] = held_for(np.asarray(without["slipping"], bool), int(round(SLIP_HOLD / dt)))
        apply_without_roller(ordered, without, every, settings.mu0_prior_std, conditions)
    meta = dict(rec.metadata)
    meta.update(
        {
            "estimator": settings.kind,
            "formulation": settings.formulation,
            "measurements": settings.measurements,
            "roller_angle_from_counts": str(counts),
            "nan_samples": str(report.nan_samples),
            "degraded": WITHOUT_ROLLER if settings.measurements == "z3" else WITHHELD if degraded else "",
        }
    )
    return Recording(ordered, meta), report


WITHHELD = "no roller speed: condition withheld"
WITHOUT_ROLLER = (
    "no roller speed: the roller's from the motor's side and the load (estimators.roller_speed); "
    "mu0 and the condition only where the wheel slips"
)


SLIP_HOLD = 0.02  # s a slip must last to be read (a wheelset's torsion rings at tens of hertz)


def held_for(flag: np.ndarray, samples: int) -> np.ndarray:
    """flag where it has held for at least ``samples`` samples in a row."""
    if samples <= 1 or not flag.any():
        return flag
    run = np.zeros(len(flag), dtype=np.int64)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(np.int8), [0]])))
    for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
        run[i0:i1] = np.arange(1, i1 - i0 + 1)
    return run >= samples


# a rig's normal force is set, not measured: 10 % (as the UKF's mu0_std carries it)
RIG_SLIP_FRICTION = SlipFrictionSettings(load_relative_std=0.10)


def recording_load_resistance(rec: Recording, settings: EstimatorSettings) -> float | None:
    """The generator's load resistance [ohm] of the test: the recording's metadata, else the
    settings' (None: not known)."""
    text = rec.metadata.get("load_resistance")
    if text is None:
        return settings.load_resistance
    try:
        value = float(text)
    except ValueError:
        raise ParameterError(f"metadata load_resistance: a number of ohms (inf: disconnected), got {text!r}") from None
    if not value >= 0.0:
        raise ParameterError(f"metadata load_resistance: at least 0 ohm, got {text!r}")
    return value


def apply_without_roller(
    cols: dict, without: dict, every: int, prior_std: float, conditions: ConditionSettings | None = None
) -> None:
    """Estimate columns of z3 from adhesion_without_roller's: the roller's speed and the creepage
    with their sigmas; the creep force and mu from the motor's side (mu the adhesion used); mu0
    as its interval allows: where the wheel slips, the interval's middle
    (its sigma half the way to the upper end, so 2 sigma spans it) and the condition the whole
    interval lies in; where it adheres, the filter's mu0, as unknown (its sigma at least the prior)."""
    keep = slice(None, None, every)
    slipping = np.asarray(without["slipping"], bool)[keep]
    low, high = without["mu0_low"][keep], without["mu0_high"][keep]
    middle = without["mu0"][keep]
    cols["omega_roller"] = without["omega_roller"][keep]
    cols["creepage"] = without["creepage"][keep]
    # the filter's mu and creep force follow its own creepage, which drifts without the roller:
    # the force from the motor's side instead, and the adhesion it uses
    cols["creep_force"] = without["creep_force"][keep]
    cols["mu"] = np.abs(without["mu_used"][keep])
    cols["mu_std"] = without["mu_used_std"][keep]
    cols["mu0"] = np.where(slipping, middle, cols["mu0"])
    cols["mu0_std"] = np.where(slipping, 0.5 * (high - middle), np.maximum(cols["mu0_std"], prior_std))
    cols["mu0_low"] = low
    cols["mu0_high"] = np.where(slipping, high, np.nan)  # adhering: no upper bound
    cols["mu_used"], cols["mu_used_std"] = np.abs(without["mu_used"][keep]), without["mu_used_std"][keep]
    # the words of the interval: one-sided (the adhesion in use) while adhering, bounded in a slip
    codes, certainty, tested = ConditionClassifier(conditions).judge_codes(low, cols["mu0_high"], None, cols["t"])
    cols["condition"], cols["certainty"] = condition_words(codes), certainty_words(certainty)
    cols["tested_low"], cols["tested_high"], cols["tested_t"] = tested[:, 0], tested[:, 1], tested[:, 2]
    cols["omega_roller_std"] = without["omega_roller_std"][keep]
    cols["creepage_std"] = without["creepage_std"][keep]
    cols["wheel_slipping"] = slipping.astype(np.int64)


def _run_over(
    est: KalmanEstimator, z, r, u, t, counts: bool, warmup: float, prior_std: float, progress, chunk: int
) -> np.ndarray:
    """The filter over the whole recording in chunks (for progress); (n, N_OUT), NaN before the
    first sample with every motor signal."""
    n = len(t)
    first = int(np.argmax(np.all(np.isfinite(z[:, :5]), axis=1)))
    est.initialise(z[first], counts=counts)
    out = np.full((n, N_OUT), np.nan)
    # the friction states restart from their priors at the end of the warm-up
    warm_until = t[first] + warmup
    pending: float | None = warm_until
    for start in range(first, n, chunk):
        stop = min(n, start + chunk)
        rows = slice(start, stop)
        est.run(z[rows], r[rows], u[rows], t[rows], out[rows], continuing=start > first, friction_restart_at=pending)
        if pending is not None and t[stop - 1] >= pending - TIME_TOLERANCE:
            pending = None
        if progress is not None:
            progress(stop, n)
    # during the warm-up the friction is not known, whatever the filter says; nor at the sample
    # that restarts it (its states at their priors: a force of the prior's mu0, a spike)
    warm = min(n, int(np.searchsorted(t, warm_until - TIME_TOLERANCE)) + 1)
    hold_unknown_while_warm(out, slice(first, warm), prior_std)
    # what each slip episode's sweep of slip velocity proves narrows the interval (Figure 5-5)
    narrow_by_episode(
        out[warm:], np.ascontiguousarray(t[warm:]), new_episode_state(), episode_parameters(est.settings, est.rig)
    )
    return out


def hold_unknown_while_warm(out: np.ndarray, rows, prior_std: float) -> None:
    """The ``rows`` (a slice or mask) of ``out`` in the warm-up: the friction not known, whatever
    the filter says."""
    for col in (O_MU0_STD, O_MU_STD):
        out[rows, col] = np.maximum(out[rows, col], prior_std)
    out[rows, O_MU0_LOW] = np.nan  # the word unknown, nothing bounded
    out[rows, O_MU0_HIGH] = np.nan


def _estimate_columns(t, out, every: int, classifier: ConditionClassifier, degraded: bool) -> dict[str, np.ndarray]:
    """docs/recording.md's estimate columns in their order, then the interval of mu0 (mu0_low,
    mu0_high, log_mu0_std), the adhesion in use (mu_used, mu_used_std), the tested friction
    (tested_low, tested_high, tested_t), mu_std, certainty, the innovations' health (nis,
    nis_window, inconsistent, detuned) and fault."""
    keep = slice(None, None, every)
    cols: dict[str, np.ndarray] = {"t": t[keep]}
    for i, name in enumerate(DERIVED_NAMES):
        cols[name] = out[keep, i]
    cols["mu0_std"] = out[keep, O_MU0_STD]
    codes, certainty, tested = judge_row_codes(classifier, out, degraded, t)
    cols["condition"] = condition_words(codes)[keep]
    for name, col in (
        ("mu0_low", O_MU0_LOW),
        ("mu0_high", O_MU0_HIGH),
        ("log_mu0_std", O_LOG_MU0_STD),
        ("mu_used", O_MU_USED),
        ("mu_used_std", O_MU_USED_STD),
    ):
        cols[name] = out[keep, col]
    cols["tested_low"], cols["tested_high"], cols["tested_t"] = (tested[keep, j] for j in range(3))
    cols["mu0"] = published_mu0(cols["mu0"], cols["mu0_low"], cols["mu0_high"])
    cols["mu_std"] = out[keep, O_MU_STD]
    cols["certainty"] = certainty_words(certainty)[keep]
    cols["nis"] = out[keep, O_NIS]
    cols["nis_window"] = out[keep, O_NIS_WINDOW]
    cols["inconsistent"] = np.nan_to_num(out[keep, O_INCONSISTENT]).astype(np.int64)
    cols["detuned"] = np.nan_to_num(out[keep, O_DETUNED]).astype(np.int64)
    cols["fault"] = np.nan_to_num(out[keep, O_FAULT]).astype(np.int64)
    order = ("t", "mu0", "mu0_std", "mu", "creepage", "creep_force", "t_e", "t_load", "omega_roller", "condition")
    ordered = {k: cols[k] for k in order}
    ordered.update({k: v for k, v in cols.items() if k not in ordered})
    return ordered


def judge_rows(classifier: ConditionClassifier, out: np.ndarray, degraded: bool, t=None):
    """Condition and certainty words of filter output rows (replay and online alike)."""
    codes, certainty, _ = judge_row_codes(classifier, out, degraded, t)
    return condition_words(codes), certainty_words(certainty)


def judge_row_codes(classifier: ConditionClassifier, out: np.ndarray, degraded: bool, t=None):
    """judge_rows as codes (detect.CONDITIONS and CERTAINTIES indices), with the tested friction
    (n, 3): what a live filter keeps, turning into words only the rows it publishes."""
    codes, certainty, tested = classifier.judge_codes(out[:, O_MU0_LOW], out[:, O_MU0_HIGH], out[:, O_INCONSISTENT], t)
    if degraded:
        # without the roller speed the creepage rests on the model alone (thesis 5.4: z3 drifts),
        # so no condition is given; the interval is still written, to show what it does
        codes[:] = UNKNOWN
        certainty[:] = UNSURE
        tested[:] = np.nan
    return codes, certainty, tested
