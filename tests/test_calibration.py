"""Calibration as a score (adhesion.calibration): the score itself against a closed form, and
the UKF on plants that are not its rig file, where its sigma must cover its error."""

import math

import numpy as np
import pytest

from adhesion.calibration import MISMATCH_SUITE, calibration, family_rows, reliability, run_suite, true_condition
from adhesion.recording import Recording
from adhesion.scenario import load_scenario


def synthetic(n=200_000, sigma=0.01, bias=0.0, seed=3):
    """A recording of true mu0 0.3 and an estimate with Gaussian errors of ``sigma`` (+ bias)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-4
    truth = np.full(n, 0.3)
    mu0 = truth + bias + sigma * rng.standard_normal(n)
    rec = Recording({"t": t, "true_mu0": truth}, {})
    est = Recording({"t": t, "mu0": mu0, "mu0_std": np.full(n, sigma), "condition": np.array(["wet"] * n, object)}, {})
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


def test_the_innovations_tell_a_motor_off_its_rig_file_and_not_a_curve(suite):
    results, _ = suite
    by = {r.label: r.nis_window_p99 for r in results}
    matched = max(by[r.label] for r in results if r.family == "matched")
    assert 3.0 < matched < 5.0  # about the four measured channels of z1
    assert by["base case 3, hot motor (Rs x1.2, Rr x1.3)"] > 3 * matched  # the model no longer explains the data
    assert by["water case 4, D x0.5, B 0.8 s/m"] < 1.2 * matched  # the data absorb the curve's shape


def test_sigma_covers_the_error_off_the_model(suite):
    results, pairs = suite
    fam = {row[1]: row for row in family_rows(results)}
    # the motor's and the sensors' departures (temperature, offsets, gain, lost pulses): covered
    for family in ("matched", "temperature", "sensors"):
        assert fam[family][3] >= 0.95, (family, fam[family])
        assert fam[family][4] <= 0.05, (family, fam[family])
    assert fam["drive"][3] >= 0.85  # dead time and a hot rotor with F_N 10 % low (0.83 before)
    # and over those, in the typical bin of claimed sigma the actual error is of that size (the
    # tails are not: one bin in ten has errors three times its sigma, the README's reliability
    # plot shows it). The curve's shape in gross slip (family "curve") is not carried yet
    claimed = [p for p, r in zip(pairs, results, strict=True) if r.family in ("matched", "temperature", "sensors")]
    table = reliability(claimed)
    assert len(table) >= 5 and np.median(table[:, 1] / table[:, 0]) <= 1.5
