"""Calibration of the friction estimate: does its sigma cover its error, and is a definite
condition right? Scored on recordings whose plant departs from the rig file the estimator is
given (the mismatch suite, :data:`MISMATCH_SUITE`), and on the model-plant programmes.

For one recording, over the scored samples (after 0.5 s, leaving out 0.5 s after each
friction step, where no estimator can know the new contact yet):

- ``definite_share``: share of the scored time with a definite condition (certainty
  ``definite``: one band, not a range such as "at_least_wet", nor ``unknown``)
- ``coverage``: of the definite time, the share in which the true mu0 lies within the published
  2-sigma interval [mu0_low, mu0_high] (goal >= 0.90)
- ``wrong_definite``: of the definite time, the share whose condition word differs from the
  truth's (goal <= 0.05)
- ``median_z``: the median |error| / sigma over the definite time (about 0.67 for a
  calibrated Gaussian)
- ``rms_definite``: mu0 RMS over the definite time
- ``uncertain_share``: share of the scored time with a word of a range of bands ("wet or dry")
- ``uncertain_wrong``: of that time, the share whose range excludes the true band

The interval-first measures (:func:`interval_score`) add how much the interval says
(information), how often it misses the truth, and how often a word is said at all: a test of
calibration must fail for an estimator that always says ``unknown`` as well as for one that is
confidently wrong.
- ``nis_window_p99``: the 99th percentile of the innovations' NIS averaged over 0.2 s (what a
  consistency monitor would see: about the number of measured channels when the model explains
  the data; a motor beyond its rig file's temperatures shows, a curve or a load off it does not)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adhesion.detect import CONDITIONS, ConditionSettings, band_codes
from adhesion.evaluate import AFTER_STEP
from adhesion.recording import Recording
from adhesion.scenario import Scenario

START = 0.5  # s: the filters' start-up is not scored


@dataclass(frozen=True)
class MismatchCase:
    label: str
    family: str  # what departs: "matched", "temperature", "load", "sensors", "curve", "drive", "motor"
    scenario: str
    overrides: dict

    def load(self) -> Scenario:
        from adhesion.scenario import load_scenario

        return load_scenario(self.scenario, self.overrides)


def _case(label, family, scenario, plant=None, **over) -> MismatchCase:
    return MismatchCase(label, family, scenario, {**over, **({"plant": plant} if plant else {})})


_WATER0 = {"load": {"case": 0}, "duration": 10.0}  # the generator disconnected: the contact unexcited
_WATER4 = {"load": {"case": 4}, "duration": 10.0}  # gross slip through the programme
_BASE3 = {"load": {"case": 3}, "duration": 10.0}
_OIL2 = {"load": {"case": 2}, "duration": 10.0}

# Plants that are not the rig file, across the thesis programmes: a dozen and more recordings.
MISMATCH_SUITE: tuple[MismatchCase, ...] = (
    _case("water case 0, matched", "matched", "ch5_water", None, **_WATER0),
    _case("water case 4, matched", "matched", "ch5_water", None, **_WATER4),
    _case("base case 3, matched", "matched", "ch5_base", None, **_BASE3),
    _case(
        "water case 0, hot rotor (Rr x1.25)", "temperature", "ch5_water", {"rotor_resistance_factor": 1.25}, **_WATER0
    ),
    _case(
        "base case 3, hot motor (Rs x1.2, Rr x1.3)",
        "temperature",
        "ch5_base",
        {"stator_resistance_factor": 1.2, "rotor_resistance_factor": 1.3},
        **_BASE3,
    ),
    _case("oil case 2, F_N x0.85", "load", "ch5_oil", {"normal_force_factor": 0.85}, **_OIL2),
    _case("water case 4, F_N x1.15", "load", "ch5_water", {"normal_force_factor": 1.15}, **_WATER4),
    _case("base case 3, bearing drag 0.02 N m s/rad", "load", "ch5_base", {"bearing_drag": 0.02}, **_BASE3),
    _case(
        "water case 4, D x0.5, B 0.8 s/m",
        "curve",
        "ch5_water",
        {"residual_ratio_factor": 0.5, "friction_decay": 0.8},
        **_WATER4,
    ),
    _case(
        "oil case 2, D x2, B 0.2 s/m",
        "curve",
        "ch5_oil",
        {"residual_ratio_factor": 2.0, "friction_decay": 0.2},
        **_OIL2,
    ),
    _case("base case 3, k_A 0.6, k_S 0.2", "curve", "ch5_base", {"k_a": 0.6, "k_s": 0.2}, **_BASE3),
    _case("water case 4, current offset 0.05 A", "sensors", "ch5_water", {"current_offset": 0.05}, **_WATER4),
    _case("base case 3, current gain +3 %", "sensors", "ch5_base", {"current_gain_error": 0.03}, **_BASE3),
    _case("oil case 2, 1 % roller pulses lost", "sensors", "ch5_oil", {"roller_pulse_loss": 0.01}, **_OIL2),
    _case("water case 4, dead time 2 V", "drive", "ch5_water", {"dead_time_voltage": 2.0}, **_WATER4),
    _case(
        "ch4_5 programme, hot rotor and F_N x0.9",
        "drive",
        "ch4_5_ukf",
        {"rotor_resistance_factor": 1.2, "normal_force_factor": 0.9},
    ),
    # a torsionally compliant wheelset (a 50 Hz mode, damping ratio 0.02), which the filters take as rigid
    _case(
        "ch4_5 programme, compliant wheelset (50 Hz)",
        "drive",
        "ch4_5_ukf",
        {"wheelset_torsional_stiffness": 1800.0, "wheelset_torsional_damping": 0.25},
    ),
    # the rig file of another motor: beyond what temperature explains, the model cannot follow
    _case(
        "base case 3, another motor (Rs x2, Rr x2.5, Lm x0.7)",
        "motor",
        "ch5_base",
        {"stator_resistance_factor": 2.0, "rotor_resistance_factor": 2.5, "magnetizing_inductance_factor": 0.7},
        **_BASE3,
    ),
)


@dataclass
class Calibration:
    label: str
    family: str
    definite_share: float
    coverage: float
    wrong_definite: float
    median_z: float
    rms_definite: float
    scored_s: float
    nis_window_p99: float = math.nan
    uncertain_share: float = 0.0
    uncertain_wrong: float = math.nan

    def row(self) -> list:
        return [self.label, self.family, self.definite_share, self.coverage, self.wrong_definite, self.median_z,
                self.rms_definite, self.uncertain_share, self.uncertain_wrong, self.nis_window_p99]  # fmt: skip


HEADER = ["recording", "family", "definite share", "coverage 2 sigma", "wrong definite", "median |err|/sigma",
          "mu0 RMS definite", "uncertain share", "uncertain wrong", "NIS over 0.2 s, p99"]  # fmt: skip
NIS_WINDOW = 0.2  # s


def true_condition(mu0: np.ndarray, settings: ConditionSettings | None = None) -> np.ndarray:
    """The condition word of the true mu0 (the classifier's thresholds, no hysteresis)."""
    return np.asarray(CONDITIONS, dtype=object)[band_codes(mu0, settings)]


def scored_mask(rec: Recording, scenario: Scenario) -> np.ndarray:
    t = np.asarray(rec["t"], float)
    mask = t > START
    for ts in scenario.friction.times[1:]:
        mask &= ~((t >= ts) & (t < ts + AFTER_STEP))
    return mask


def calibration(
    rec: Recording,
    est: Recording,
    scenario: Scenario,
    label: str = "",
    family: str = "",
    settings: ConditionSettings | None = None,
) -> Calibration:
    """The calibration of an estimate recording (one row per sample) against its truth."""
    if len(est) != len(rec):
        raise ValueError("calibration: estimates must not be decimated (one row per sample)")
    scored = scored_mask(rec, scenario)
    words = np.asarray(est["condition"], dtype=object)
    certainty = (
        np.asarray(est["certainty"], dtype=object)
        if "certainty" in est
        else np.where(words == "unknown", "unknown", "definite")
    )
    definite = scored & (certainty == "definite")
    uncertain = scored & (certainty == "uncertain")
    truth = np.asarray(rec["true_mu0"], float)
    mu0 = np.asarray(est["mu0"], float)
    sigma = np.asarray(est["mu0_std"], float)
    err = np.abs(mu0 - truth)
    n_def = int(definite.sum())
    nan = math.nan
    nis_p99 = _nis_window_p99(est, scored, rec.rate)
    n_scored = max(1, int(scored.sum()))
    from adhesion.detect import word_excludes

    bound_wrong = word_excludes(words[uncertain], truth[uncertain], settings)
    u_share = float(uncertain.sum() / n_scored)
    u_wrong = float(np.mean(bound_wrong)) if uncertain.any() else nan
    if n_def == 0:
        return Calibration(
            label, family, 0.0, nan, nan, nan, nan, float(scored.sum() / rec.rate), nis_p99, u_share, u_wrong
        )
    low, high = published_interval(est)
    covered = (truth[definite] >= low[definite]) & (truth[definite] <= high[definite])
    wrong = words[definite] != true_condition(truth[definite], settings)
    z = err[definite] / np.maximum(sigma[definite], 1e-12)
    return Calibration(
        label=label,
        family=family,
        definite_share=float(n_def / n_scored),
        coverage=float(np.mean(covered)),
        wrong_definite=float(np.mean(wrong)),
        median_z=float(np.median(z)),
        rms_definite=float(np.sqrt(np.mean(err[definite] ** 2))),
        scored_s=float(scored.sum() / rec.rate),
        nis_window_p99=nis_p99,
        uncertain_share=u_share,
        uncertain_wrong=u_wrong,
    )


def _nis_window_p99(est: Recording, scored: np.ndarray, rate: float) -> float:
    if "nis" not in est:
        return math.nan
    nis = np.asarray(est["nis"], float)[scored]
    nis = nis[np.isfinite(nis)]
    w = max(1, int(round(NIS_WINDOW * rate)))
    if nis.size < w:
        return math.nan
    rolling = np.convolve(nis, np.ones(w) / w, mode="valid")
    return float(np.percentile(rolling, 99))


def family_rows(results: list[Calibration]) -> list[list]:
    """One row per family: shares weighted by the definite time of each recording."""
    rows = []
    for family in dict.fromkeys(r.family for r in results):
        group = [r for r in results if r.family == family]
        weights = np.array([r.definite_share * r.scored_s for r in group])
        w = weights / weights.sum() if weights.sum() > 0 else np.full(len(group), math.nan)

        def avg(name, group=group, w=w):
            vals = np.array([getattr(r, name) for r in group], float)
            ok = np.isfinite(vals) & np.isfinite(w)
            return float(np.sum(vals[ok] * w[ok]) / np.sum(w[ok])) if ok.any() and np.sum(w[ok]) > 0 else math.nan

        share = float(np.mean([r.definite_share for r in group]))
        u_share = float(np.mean([r.uncertain_share for r in group]))
        u_w = np.array([r.uncertain_share * r.scored_s for r in group])
        u_vals = np.array([r.uncertain_wrong for r in group], float)
        ok = np.isfinite(u_vals) & (u_w > 0)
        u_wrong = float(np.sum(u_vals[ok] * u_w[ok]) / np.sum(u_w[ok])) if ok.any() else math.nan
        nis = max((r.nis_window_p99 for r in group if math.isfinite(r.nis_window_p99)), default=math.nan)
        rows.append([f"{family} ({len(group)})", family, share, avg("coverage"), avg("wrong_definite"),
                     avg("median_z"), avg("rms_definite"), u_share, u_wrong, nis])  # fmt: skip
    return rows


def reliability(pairs: list[tuple[Recording, Recording, Scenario]], bins: int = 10):
    """(claimed sigma, RMS of the actual error, samples) per bin of claimed sigma, over the
    definite scored samples of all recordings."""
    sig_parts: list[np.ndarray] = []
    err_parts: list[np.ndarray] = []
    for rec, est, sc in pairs:
        definite = (
            (np.asarray(est["certainty"], dtype=object) == "definite")
            if "certainty" in est
            else (np.asarray(est["condition"], dtype=object) != "unknown")
        )
        m = scored_mask(rec, sc) & definite
        sig_parts.append(np.asarray(est["mu0_std"], float)[m])
        err_parts.append(np.abs(np.asarray(est["mu0"], float) - np.asarray(rec["true_mu0"], float))[m])
    sig, err = np.concatenate(sig_parts), np.concatenate(err_parts)
    ok = np.isfinite(sig) & np.isfinite(err) & (sig > 0)
    sig, err = sig[ok], err[ok]
    if sig.size == 0:
        return np.zeros((0, 3))
    edges = np.quantile(sig, np.linspace(0, 1, bins + 1))
    rows = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m = (sig >= a) & (sig <= b)
        if m.sum() > 10:
            rows.append((float(np.sqrt(np.mean(sig[m] ** 2))), float(np.sqrt(np.mean(err[m] ** 2))), int(m.sum())))
    return np.array(rows)


def reliability_figure(table: np.ndarray, title: str = "reliability of mu0_std"):
    """Claimed sigma against the RMS of the actual error (calibrated: on the diagonal)."""
    from adhesion.plotting import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 5), constrained_layout=True)
    if len(table):
        top = float(max(table[:, 0].max(), table[:, 1].max())) * 1.2
        ax.plot([0, top], [0, top], "k--", lw=1, label="calibrated")
        ax.plot(table[:, 0], table[:, 1], "o-", label="estimate (bins of claimed sigma)")
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
    ax.set_xlabel("claimed mu0 sigma (RMS in bin)")
    ax.set_ylabel("actual |mu0 error| (RMS in bin)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def run_suite(cases=MISMATCH_SUITE, estimator=None, progress=None):
    """Simulate each case, replay the UKF with the **rig file** (not the plant's), score its
    calibration. Returns (results, pairs) with pairs (recording, estimates, scenario)."""
    from adhesion.estimators import EstimatorSettings, estimate_recording
    from adhesion.simulate import simulate

    results, pairs = [], []
    for case in cases:
        sc = case.load()
        rec = simulate(sc)
        est, _ = estimate_recording(rec, sc.rig, estimator or EstimatorSettings())
        results.append(calibration(rec, est, sc, case.label, case.family))
        pairs.append((rec, est, sc))
        if progress is not None:
            progress(case.label)
    return results, pairs


# --- interval-first measures: what the published interval of mu0 says, and whether it is right
INFO_FLOOR, INFO_CEILING = 0.01, 1.0  # the range of mu0 an interval is clipped to before its width is scored
MISS_TOLERANCE = 0.005  # the truth within [low - this, high + this] is inside
EXCITED_CREEPAGE = 0.005  # |creepage| above this ...
EXCITED_HOLD = 0.2  # s ... held this long: the contact works towards its peak


def published_interval(est: Recording) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of mu0's published 2-sigma interval: the columns mu0_low and mu0_high where the
    estimate has them (high NaN or inf: nothing bounds it above), else the log-normal interval
    mu0 e^(+-2 s) that a mu0_std of (e^(2 s) - 1) mu0 / 2 stands for (the form before them)."""
    if "mu0_low" in est and "mu0_high" in est:
        low = np.asarray(est["mu0_low"], float)
        high = np.asarray(est["mu0_high"], float)
        return low, np.where(np.isfinite(high), high, np.inf)
    mu0 = np.asarray(est["mu0"], float)
    high = mu0 + 2.0 * np.asarray(est["mu0_std"], float)
    return mu0 * mu0 / high, high


def information(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """1 - ln(high / low) / ln(100) of intervals clipped to [0.01, 1]: 0 says nothing, 1 is exact
    (NaN ends: the range's own)."""
    lo = np.clip(np.nan_to_num(low, nan=INFO_FLOOR), INFO_FLOOR, INFO_CEILING)
    hi = np.clip(np.nan_to_num(high, nan=INFO_CEILING, posinf=INFO_CEILING), INFO_FLOOR, INFO_CEILING)
    return 1.0 - np.log(np.maximum(hi, lo) / lo) / math.log(INFO_CEILING / INFO_FLOOR)


def excited(rec: Recording) -> np.ndarray:
    """Samples where the contact is excited: |true creepage| beyond 0.5 % in a run of at least
    0.2 s (slips included)."""
    from adhesion.evaluate import runs_at_least

    gamma = np.abs(np.asarray(rec["true_creepage"], float))
    return runs_at_least(gamma > EXCITED_CREEPAGE, max(1, int(round(EXCITED_HOLD * rec.rate))))


@dataclass
class IntervalScore:
    """What one recording's published interval and words say over its scored (settled) time."""

    label: str
    family: str
    information: float  # mean over the scored time
    information_excited: float  # mean over its excited part (NaN: none)
    misses: float  # share of the scored time with the truth outside the interval
    definite: float  # share with a one-band word
    bounded: float  # share with a word of two or three bands (one-sided or between)
    unknown: float
    wrong_word: float  # share whose word excludes the true band
    excited_s: float
    inconsistent: float = 0.0  # share the filter said its model does not explain the data (unknown, no interval)
    detuned: float = 0.0  # share the currents misfit the motor model (the torque trusted less, a wider interval)

    def row(self) -> list:
        return [self.label, self.family, self.information, self.information_excited, self.misses, self.definite,
                self.bounded, self.unknown, self.wrong_word]  # fmt: skip


INTERVAL_HEADER = ["recording", "family", "information", "information excited", "misses", "definite",
                   "one-sided", "unknown", "wrong word"]  # fmt: skip


def interval_score(
    rec: Recording,
    est: Recording,
    scenario: Scenario,
    label: str = "",
    family: str = "",
    settings: ConditionSettings | None = None,
) -> IntervalScore:
    """The interval measures of an estimate recording (one row per sample) against its truth."""
    from adhesion.detect import word_excludes

    scored = scored_mask(rec, scenario)
    low, high = published_interval(est)
    truth = np.asarray(rec["true_mu0"], float)
    info = information(low, high)
    hot = scored & excited(rec)
    inside = (truth >= np.nan_to_num(low, nan=0.0) - MISS_TOLERANCE) & (truth <= high + MISS_TOLERANCE)
    words = np.asarray(est["condition"], dtype=object)
    certainty = (
        np.asarray(est["certainty"], dtype=object)
        if "certainty" in est
        else np.where(words == "unknown", "unknown", "definite")
    )
    wrong = word_excludes(words, truth, settings)
    n = max(1, int(scored.sum()))

    def share(mask):
        return float(np.sum(mask & scored) / n)

    return IntervalScore(
        label,
        family,
        float(np.mean(info[scored])) if scored.any() else math.nan,
        float(np.mean(info[hot])) if hot.any() else math.nan,
        share(~inside),
        share(certainty == "definite"),
        share(certainty == "uncertain"),
        share(words == "unknown"),
        share(wrong),
        float(hot.sum() / rec.rate),
        share(np.asarray(est["inconsistent"]) > 0) if "inconsistent" in est else 0.0,
        share(np.asarray(est["detuned"]) > 0) if "detuned" in est else 0.0,
    )


# the thesis programmes on the plant of the rig file itself (scored with the mismatch suite)
def scaled_rig(power_factor: float) -> dict:
    """The [rig] overrides of a rig of ``power_factor`` times the shipped one's power at the same
    voltage and speeds: impedances over it; torques, inertias, normal force and current noise
    times it; the generator's flux constant times its root (so the load torque scales alike).
    The contact (Hertz, Kalker) follows from the normal force. A plant and its own rig file both
    built from it test that nothing of the filter is tuned in the shipped rig's absolute units."""
    from adhesion.params import default_rig_path, read_toml

    k = float(power_factor)
    rig = read_toml(default_rig_path())

    def scaled(table: str, names: tuple[str, ...], factor: float) -> dict:
        return {name: float(rig[table][name]) * factor for name in names}

    impedances = ("stator_resistance", "rotor_resistance", "stator_leakage_inductance", "rotor_leakage_inductance",
                  "magnetizing_inductance")  # fmt: skip
    return {
        "overrides": {
            "motor": scaled("motor", impedances, 1.0 / k)
            | scaled("motor", ("rated_power", "rated_torque", "torque_limit"), k),
            "mass": scaled("mass", ("normal_force", "motor_inertia", "wheelset_inertia", "roller_inertia"), k),
            "load": scaled("load", ("flux_constant",), math.sqrt(k)),
            "sensors": scaled("sensors", ("current_noise_std",), k),
        }
    }


MODEL_PROGRAMMES: tuple[MismatchCase, ...] = tuple(
    MismatchCase(f"{c} case {k}, model plant", "model", f"ch5_{c}", {"load": {"case": k}, "duration": 10.0})
    for c in ("base", "water", "oil")
    for k in (0, 2, 4)
) + (
    MismatchCase("ch4_5 programme, model plant", "model", "ch4_5_ukf", {}),
    # no generator load: the contact is worked only by the drive's speed steps and slips, and
    # the friction changes while it is not worked (a test's bound must not outlive it)
    MismatchCase("ch4_4 programme (no load), model plant", "model", "ch4_4_ekf", {}),
    MismatchCase("oil patch, full torque (no load), model plant", "model", "oil_patch", {}),
    MismatchCase("braking on low adhesion (no load), model plant", "model", "braking_low", {}),
    # other motors with their own rig file: a third and a hundred times the shipped one's power
    MismatchCase(
        "base case 3, rig of 100x the power, model plant",
        "model",
        "ch5_base",
        {"load": {"case": 3}, "duration": 10.0, "rig": scaled_rig(100.0)},
    ),  # fmt: skip
    MismatchCase(
        "braking on low adhesion (no load), rig of 0.3x the power, model plant",
        "model",
        "braking_low",
        {"rig": scaled_rig(0.3)},
    ),  # fmt: skip
)


def run_interval_suite(cases=MISMATCH_SUITE + MODEL_PROGRAMMES, estimator=None, progress=None) -> list[IntervalScore]:
    """Simulate each case, replay the UKF with the rig file, score its published interval and words."""
    from adhesion.estimators import EstimatorSettings, estimate_recording
    from adhesion.simulate import simulate

    scores = []
    for case in cases:
        sc = case.load()
        rec = simulate(sc)
        est, _ = estimate_recording(rec, sc.rig, estimator or EstimatorSettings())
        scores.append(interval_score(rec, est, sc, case.label, case.family))
        if progress is not None:
            progress(case.label)
    return scores


def loaded(score: IntervalScore) -> bool:
    """A recording whose contact carries a load (not the generator disconnected: case 0) and
    whose model the filter found consistent with the data most of the time: where it did not,
    unknown is the honest word, and where the drive's currents misfit the motor model (detuned)
    the torque is trusted too little for a narrow interval (:func:`detuned_drive`)."""
    return not _unloaded(score) and score.inconsistent < 0.5 and score.detuned < 0.5


def detuned_drive(score: IntervalScore) -> bool:
    """A loaded recording of a drive the motor model does not explain (its currents misfit most
    of the time) whose speeds it still explains: a wide interval and a range word, not unknown."""
    return not _unloaded(score) and score.inconsistent < 0.5 and score.detuned >= 0.5


def _unloaded(score: IntervalScore) -> bool:
    """A recording whose roller carries no generator load (load case 0, the no-load programmes)."""
    return "case 0" in score.label or "no load" in score.label
