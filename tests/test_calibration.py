"""Calibration as a score (adhesion.calibration): the score itself against a closed form, and
the UKF on plants that are not its rig file, where its sigma must cover its error."""

import math

import numpy as np
import pytest

from adhesion.calibration import (
    MISMATCH_SUITE,
    calibration,
    family_rows,
    reliability,
    run_suite,
    scored_mask,
    true_condition,
)
from adhesion.recording import Recording
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


def synthetic(n=200_000, sigma=0.01, bias=0.0, seed=3):
    """A recording of true mu0 0.3 and an estimate with Gaussian errors of ``sigma`` (+ bias)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-4
    truth = np.full(n, 0.3)
    mu0 = truth + bias + sigma * rng.standard_normal(n)
    rec = Recording({"t": t, "true_mu0": truth}, {})
    est = Recording({"t": t, "mu0": mu0, "mu0_std": np.full(n, sigma), "mu0_low": mu0 - 2 * sigma,
                     "mu0_high": mu0 + 2 * sigma, "condition": np.array(["wet"] * n, object)}, {})  # fmt: skip
    return rec, est


def test_a_calibrated_gaussian_estimate_scores_as_the_normal_law_says():
    sc = load_scenario("ch5_base", {"duration": 20.0})
    rec, est = synthetic()
    c = calibration(rec, est, sc)
    assert c.coverage == pytest.approx(0.9545, abs=0.003)  # P(|z| <= 2)
    assert c.median_z == pytest.approx(0.6745, abs=0.01)  # the median of |z|
    assert c.wrong_definite == 0.0 and c.definite_share == 1.0
    # an over-confident one: the same errors claimed four times too small
    rec, est = synthetic(sigma=0.01)
    est.columns["mu0_std"] = est["mu0_std"] / 4
    est.columns["mu0_low"], est.columns["mu0_high"] = est["mu0"] - 2 * est["mu0_std"], est["mu0"] + 2 * est["mu0_std"]
    c = calibration(rec, est, sc)
    assert c.coverage == pytest.approx(2 * 0.5 * math.erf(0.5 / math.sqrt(2)) + 0.0, abs=0.01)  # P(|z| <= 0.5)
    assert c.median_z == pytest.approx(4 * 0.6745, abs=0.05)


def test_true_condition_follows_the_classifier_thresholds():
    words = true_condition(np.array([0.55, 0.3, 0.06, 0.03]))
    assert list(words) == ["dry", "wet", "low", "very_low"]


def test_the_suite_is_a_dozen_plants_and_more_across_families():
    assert len(MISMATCH_SUITE) >= 12
    assert {c.family for c in MISMATCH_SUITE} >= {"matched", "temperature", "load", "sensors", "curve", "drive"}
    for case in MISMATCH_SUITE:
        sc = case.load()
        assert sc.plant.any == (case.family != "matched"), case.label


@pytest.fixture(scope="module")
def suite():
    return run_suite()


def test_the_unloaded_contact_stays_unknown_even_with_a_hot_rotor(suite):
    results, _ = suite
    by = {r.label: r for r in results}
    for label in ("water case 0, matched", "water case 0, hot rotor (Rr x1.25)"):
        assert by[label].definite_share < 0.1, label  # the thesis's unloaded case: no information


def test_the_innovations_tell_another_motor_and_not_a_hot_one_nor_a_curve(suite):
    results, _ = suite
    by = {r.label: r.nis_window_p99 for r in results}
    matched = max(by[r.label] for r in results if r.family == "matched")
    assert 3.0 < matched < 5.0  # about the four measured channels of z1
    # a hot motor is followed (the rotor resistance is a state): the innovations stay in band
    assert by["base case 3, hot motor (Rs x1.2, Rr x1.3)"] < 1.5 * matched
    # another motor's rig file is not: the model no longer explains the data
    assert by["base case 3, another motor (Rs x2, Rr x2.5, Lm x0.7)"] > 5 * matched
    assert by["water case 4, D x0.5, B 0.8 s/m"] < 1.2 * matched  # the data absorb the curve's shape


def test_sigma_covers_the_error_off_the_model(suite):
    results, pairs = suite
    fam = {row[1]: row for row in family_rows(results)}
    # coverage of 2 sigma over the definite time and wrong definite words, by family: the motor's,
    # the load's, the sensors' and the curve's departures are all covered now that mu0_std carries
    # the curve's slope (remembered from the last excitation) and its shape in gross slip
    for family in ("matched", "temperature", "load", "curve", "sensors", "drive"):
        row = fam[family]
        assert np.isnan(row[3]) or row[3] >= 0.95, (family, row)
        assert np.isnan(row[4]) or row[4] <= 0.05, (family, row)
    # an uncertain word ("low": low or very low) is never said of a contact that is neither
    for row in fam.values():
        assert np.isnan(row[8]) or row[8] <= 0.05, row
    # and the hot rotor with F_N 10 % low on 4.5, and the dead time, now that R_r is a state
    assert fam["drive"][3] >= 0.95 and fam["drive"][4] <= 0.05, fam["drive"]
    # another motor claims nothing definite
    assert fam["motor"][2] < 0.05
    claimed = [p for p, r in zip(pairs, results, strict=True) if r.family in ("matched", "load", "sensors")]
    table = reliability(claimed)
    assert len(table) >= 3 and np.median(table[:, 1] / table[:, 0]) <= 1.0


def test_what_the_data_cannot_tell_is_said_so_until_the_slip_sweeps(suite):
    """Gross slip on a contaminant whose curve is not the table's (D halved, B doubled): at one
    slip velocity mu0 is not told apart from D and B, so no definite word, but the adhesion
    available at the slip is known, and it is low: 'low (uncertain)', an alarm, and right. Once
    the speed step sweeps the slip velocity (1.8 to 2.9 m/s) the episode's fit (Figure 5-5)
    tells the shape apart and the word turns definite, and right."""
    results, pairs = suite
    by = {r.label: (r, p) for r, p in zip(results, pairs, strict=True)}
    r, (rec, est, sc) = by["water case 4, D x0.5, B 0.8 s/m"]
    assert r.uncertain_wrong == 0.0 and r.wrong_definite == 0.0
    m = scored_mask(rec, sc)
    t = np.asarray(rec["t"], float)
    words = np.asarray(est["condition"], object)
    truth = true_condition(np.asarray(rec["true_mu0"], float))
    one_velocity = m & (t < 5.0)
    swept = m & (t > 6.0)
    assert np.all(words[one_velocity] != truth[one_velocity])  # never the band itself: a range
    assert np.all(words[one_velocity] != "unknown")
    assert np.mean(words[swept] == truth[swept]) >= 0.9
    # mu (the friction at the slip velocity) is what the data fix: its sigma covers its error
    err = np.abs(np.asarray(est["mu"]) - np.asarray(rec["true_mu"]))[m]
    assert np.mean(err <= 2 * np.asarray(est["mu_std"])[m]) >= 0.9
    # and mu0's sigma shows the ambiguity: it covers an error the filter alone would not
    err0 = np.abs(np.asarray(est["mu0"]) - np.asarray(rec["true_mu0"]))[m]
    assert np.mean(err0 <= 2 * np.asarray(est["mu0_std"])[m]) >= 0.9
    assert np.median(np.asarray(est["mu0_std"])[m] / np.asarray(est["mu_std"])[m]) > 2.0


def test_another_motor_is_a_detuned_drive_with_a_wide_honest_interval_not_a_mute_one(suite):
    """The rig file of another motor (Rs x2, Rr x2.5, Lm x0.7: its torque 21 % above the model's):
    the currents leave their band, the monitor says the drive is detuned, its torque is trusted
    to detuned_torque_rel_std, and the wider interval holds the truth with a range word most of
    the time (where the speeds misfit too, it is inconsistent and says only what the force in
    use proves). No matched plant is ever either. With the monitor's groups not split (one
    group, as before) the same recording is inconsistent throughout."""
    from adhesion.calibration import interval_score
    from adhesion.estimators import EstimatorSettings, estimate_recording

    results, pairs = suite
    for r, (rec, est, sc) in zip(results, pairs, strict=True):
        settled = slice(len(est) // 10, None)
        if r.family == "matched":
            assert not np.asarray(est["inconsistent"])[settled].any(), r.label
            assert not np.asarray(est["detuned"])[settled].any(), r.label
        if r.label == "base case 3, another motor (Rs x2, Rr x2.5, Lm x0.7)":
            inconsistent = np.asarray(est["inconsistent"])[settled]
            assert np.asarray(est["detuned"])[settled].mean() > 0.9
            assert inconsistent.mean() < 0.5
            words = np.asarray(est["condition"])[settled]
            # where the speeds misfit too, only the bound of use speaks: never a band from above
            assert not set(words[inconsistent == 1]) & {"dry", "wet", "low", "very_low"}
            score = interval_score(rec, est, sc)
            assert score.misses <= 0.02 and score.wrong_word == 0.0 and score.unknown <= 0.5
            wide = math.hypot(EstimatorSettings().detuned_torque_rel_std, EstimatorSettings().normal_force_rel_std)
            used = np.asarray(est["mu_used"])[settled]
            ratio = np.asarray(est["mu_used_std"])[settled][used > 0.05] / used[used > 0.05]
            assert np.median(ratio) == pytest.approx(wide, rel=1e-6)
            one_group, _ = estimate_recording(rec, sc.rig, EstimatorSettings(detuned_torque_rel_std=0.0))
            assert np.asarray(one_group["inconsistent"])[settled].mean() > 0.9


def test_slow_samples_beside_a_fast_inverter_are_no_detuned_drive():
    """At 1 kHz the rig's own drive (its inverter at 10 kHz) leaves the currents' NIS per
    channel about 2, beyond nis_high: the inverter's updates between the samples, which the
    filter does not see, a white excess. It biases no torque: the drive is not detuned, the
    model not inconsistent, and the interval keeps the truth. Another motor at the same rate
    is detuned: its current error stands still in the rotor flux's frame."""
    from adhesion.calibration import interval_score
    from adhesion.estimators import EstimatorSettings, estimate_recording

    for case, detuned in ((MISMATCH_SUITE[2], False), (MISMATCH_SUITE[-1], True)):
        sc = load_scenario(case.scenario, {**case.overrides, "sample_rate": 1000, "duration": 6.0})
        rec = simulate(sc)
        est, _ = estimate_recording(rec, sc.rig, EstimatorSettings())
        settled = slice(len(est) // 5, None)
        share = np.asarray(est["detuned"])[settled].mean()
        if detuned:  # (its speeds misfit too at this rate: inconsistent, and unknown is the word)
            assert share > 0.9, (case.label, share)
            continue
        assert share == 0.0 and not np.asarray(est["inconsistent"])[settled].any()
        score = interval_score(rec, est, sc)
        assert score.misses <= 0.02 and score.wrong_word <= 0.01 and score.unknown <= 0.2, score


def _interval_recordings(n=50_000, seed=5):
    """A recording of true mu0 0.3 (and creepage 1 %: excited) with room for an estimate."""
    t = np.arange(n) * 1e-4
    rec = Recording({"t": t, "true_mu0": np.full(n, 0.3), "true_creepage": np.full(n, 0.01)}, {})
    return rec, t


def test_the_interval_score_fails_a_mute_estimator_and_a_confidently_wrong_one():
    from adhesion.calibration import interval_score

    sc = load_scenario("ch5_base", {"duration": 5.0})
    rec, t = _interval_recordings()
    n = len(t)

    def est(low, high, word, certainty):
        return Recording(
            {
                "t": t,
                "mu0_low": np.full(n, low),
                "mu0_high": np.full(n, high),
                "condition": np.array([word] * n, object),
                "certainty": np.array([certainty] * n, object),
            },
            {},
        )

    honest = interval_score(rec, est(0.2, 0.35, "wet", "definite"), sc)
    assert honest.misses == 0.0 and honest.wrong_word == 0.0 and honest.unknown == 0.0
    assert honest.information == pytest.approx(1 - math.log(0.35 / 0.2) / math.log(100))
    mute = interval_score(rec, est(0.0, np.nan, "unknown", "unknown"), sc)
    assert mute.misses == 0.0 and mute.information == pytest.approx(0.0) and mute.unknown == 1.0
    wrong = interval_score(rec, est(0.45, 0.6, "dry", "definite"), sc)
    assert wrong.misses == 1.0 and wrong.wrong_word == 1.0
    # the thresholds the suite is held to tell all three apart
    ok = [s.misses <= 0.02 and s.wrong_word <= 0.01 and s.unknown <= 0.2 for s in (honest, mute, wrong)]
    assert ok == [True, False, False]


@pytest.fixture(scope="module")
def intervals(suite):
    """The interval scores of the suite's recordings, then of the model programmes."""
    from adhesion.calibration import MODEL_PROGRAMMES, interval_score, run_interval_suite

    results, pairs = suite
    mismatch = [
        interval_score(rec, est, sc, r.label, r.family) for r, (rec, est, sc) in zip(results, pairs, strict=True)
    ]
    return mismatch + run_interval_suite(MODEL_PROGRAMMES)


def test_the_interval_says_what_it_knows_and_is_right(intervals):
    """Interval-first on plants off the model and on the model: the truth inside the published
    interval, no word that excludes the true band, and a word said (not unknown) for most of the
    settled time of every loaded recording whose model is consistent with the data."""
    from adhesion.calibration import detuned_drive, loaded

    for s in intervals:
        # ch4_4 without load: the UKF's update after a 60 ms pulse near the peak (speed step at
        # 2.5 s) overshoots ln mu0 (its sigma points span the curve's bend) and the truth lies
        # above the interval for about 0.3 s; held at what it is (docs/intervals.md)
        allowed = 0.06 if s.label.startswith("ch4_4 programme") else 0.02
        assert s.wrong_word <= 0.01 and s.misses <= allowed, s
        if loaded(s):
            assert s.unknown <= 0.2, s  # a lower bound on what is said: a mute estimator fails here
            assert s.information >= 0.6, s
    # another motor's rig file: a detuned drive, whose interval is wide (its torque trusted less)
    # and right, with a word said most of the time
    by = {s.label: s for s in intervals}
    other = by["base case 3, another motor (Rs x2, Rr x2.5, Lm x0.7)"]
    assert not loaded(other) and detuned_drive(other) and other.unknown <= 0.5
    assert sum(loaded(s) for s in intervals) >= 15
    # on the model plant the excited contact is narrowed to a factor of about 2 or better
    model = [s for s in intervals if s.family == "model" and s.excited_s > 0 and "case 0" not in s.label]
    assert np.median([s.information_excited for s in model]) >= 0.65
