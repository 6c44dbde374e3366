"""The rig without its roller encoder (z3): the roller's speed from the motor's side and the
load (adhesion.estimators.roller_speed), and what the contact can then be said to be."""

import math

import numpy as np
import pytest

from adhesion.calibration import MISMATCH_SUITE, calibration, interval_score
from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.estimators.roller_speed import (
    OUT_NAMES,
    RollerSpeedSettings,
    estimate_roller_speed,
    filter_constants,
    initial_state,
    new_memory,
    prime,
    run_roller_speed,
)
from adhesion.params import ParameterError
from adhesion.recording import Recording
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


@pytest.fixture(scope="module")
def water4():
    """The generator at full load (R_L 1 ohm): the wheel slips grossly from the first sample."""
    sc = load_scenario("ch5_water", {"load": {"case": 4}, "duration": 6.0})
    return sc, simulate(sc)


@pytest.fixture(scope="module")
def oil_patch():
    sc = load_scenario("oil_patch")
    return sc, simulate(sc)


def z3(rec, sc, **kw):
    est, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements="z3", **kw))
    return est


def test_the_load_tells_the_roller_speed_in_gross_slip(water4):
    sc, rec = water4
    assert rec.metadata["load_resistance"] == "1.0"
    est = z3(rec, sc)
    after = rec["t"] > 0.5
    w, w_true = est["omega_roller"][after], rec["true_omega_roller"][after]
    # the roller turns at a third of the wheel's speed: the generator's law says where
    assert np.mean(rec["true_creepage"][after]) > 0.9
    assert np.sqrt(np.mean((w - w_true) ** 2)) < 0.08 * np.mean(w_true)
    assert np.mean(np.abs(w - w_true) <= 2 * est["omega_roller_std"][after]) > 0.95
    gamma_err = np.abs(est["creepage"] - rec["true_creepage"])[after]
    assert np.mean(gamma_err <= 2 * est["creepage_std"][after]) > 0.95
    # gross slip fixes mu(w), not mu0: a range of bands that holds the truth's, with the truth
    # inside the interval
    from adhesion.detect import word_excludes

    assert np.mean(est["wheel_slipping"][after]) > 0.99
    assert np.mean(est["condition"][after] != "unknown") > 0.95
    assert not word_excludes(est["condition"][after], rec["true_mu0"][after]).any()
    mu0 = rec["true_mu0"][after]
    assert np.mean((est["mu0_low"][after] <= mu0) & (mu0 <= est["mu0_high"][after])) > 0.95


def test_without_the_load_law_a_slip_from_the_start_is_not_claimed(water4):
    """No load resistance given: the load no longer tells the speed, the wheel that slipped from
    the first sample on reads as adhering (IDENTIFIABILITY: nothing in the signals separates the
    two); the roller's speed is then wrong, and nothing definite is said. Where the speed step
    makes the wheel run away, the slip shows, and what it says is right."""
    sc, rec = water4
    meta = {k: v for k, v in rec.metadata.items() if k != "load_resistance"}
    est = z3(Recording(rec.columns, meta), sc)
    after = rec["t"] > 0.5
    assert np.median(np.abs(est["creepage"][after])) < 0.05  # the truth: about 1.0
    assert "definite" not in set(est["certainty"][after])
    said = after & (est["condition"] != "unknown")
    assert said.mean() < 0.2 and np.all(rec["true_mu0"][said] < 0.134)
    # the same recording with the law given (settings, as an experimenter would) tells it
    told = z3(Recording(rec.columns, meta), sc, load_resistance=1.0)
    assert np.mean(told["wheel_slipping"][after]) > 0.99


def test_a_slip_without_load_is_caught_by_the_acceleration(oil_patch):
    """The generator disconnected: the wheel's acceleration off the locked pair's refuses the
    adhesion link as the oil patch comes; the roller rests on its balance and its sigma covers."""
    sc, rec = oil_patch
    assert rec.metadata["load_resistance"] == "inf"
    est = z3(rec, sc)
    t = rec["t"]
    w_err = np.abs(est["omega_roller"] - rec["true_omega_roller"])
    assert np.mean(w_err[t > 0.2] <= 2 * est["omega_roller_std"][t > 0.2]) > 0.97
    slip = np.abs(rec["true_creepage"]) > 0.05
    onset = t[np.argmax(slip & (t > 0.1))]
    seen = t[np.argmax((est["wheel_slipping"] == 1) & (t > 0.1))]
    assert onset - 0.01 <= seen <= onset + 0.05


def test_the_mismatch_suite_without_the_roller_is_honest():
    """Definite claims rightly covered; in gross slip low adhesion rather than a mu0 the data
    cannot tell (two plants of each kind that matter here: a hot motor, a curve off the file)."""
    cases = [
        c
        for c in MISMATCH_SUITE
        if c.label in ("base case 3, hot motor (Rs x1.2, Rr x1.3)", "water case 4, D x0.5, B 0.8 s/m")
    ]
    assert len(cases) == 2
    for case in cases:
        sc = case.load()
        rec = simulate(sc)
        est = z3(rec, sc)
        c = calibration(rec, est, sc, case.label, case.family)
        if c.definite_share > 0:
            assert c.coverage >= 0.95 and c.wrong_definite <= 0.05, case.label
        assert not c.uncertain_share or c.uncertain_wrong <= 0.05, case.label
        # and it says something: the adhesion in use bounds mu0 below while the wheel adheres, the
        # slip bounds it on both sides (a mute estimator fails here)
        said = interval_score(rec, est, sc, case.label, case.family)
        assert said.unknown <= 0.05 and said.misses <= 0.02 and said.wrong_word == 0.0, said
        assert said.information >= 0.5, said
        err = np.abs(est["omega_roller"] - rec["true_omega_roller"])[rec["t"] > 0.5]
        assert np.mean(err <= 2 * est["omega_roller_std"][rec["t"] > 0.5]) > 0.95, case.label


def test_compiled_filter_agrees_with_its_plain_python(oil_patch):
    """The kernel against its own Python (run_roller_speed.py_func) over the oil patch's onset."""
    sc, rec = oil_patch
    part = rec.slice(0, 1500)
    args = [np.ascontiguousarray(part[c], float) for c in ("t", "omega_motor", "t_e_command", "t_load")]
    settings = RollerSpeedSettings(load_resistance=math.inf)
    k = filter_constants(sc.rig, settings)
    outs = []
    for fn in (run_roller_speed, run_roller_speed.py_func):
        x, P = initial_state(args[1][0], args[2][0], args[3][0], sc.rig, settings)
        state = new_memory()
        prime(x, P, state, k)
        out = np.empty((len(part), len(OUT_NAMES)))
        fn(*args, x, P, state, k, out)
        outs.append(out)
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-9, atol=1e-9)


def test_bad_input_names_what_is_wrong(oil_patch):
    sc, rec = oil_patch
    with pytest.raises(ValueError, match="t_load"):
        estimate_roller_speed(rec["t"], rec["omega_motor"], rec["t_e_command"], rec["t_load"][:-3], sc.rig)
    meta = dict(rec.metadata, load_resistance="two ohms")
    with pytest.raises(ParameterError, match="load_resistance"):
        z3(Recording(rec.columns, meta), sc)
    with pytest.raises(ParameterError, match="load_resistance"):
        RollerSpeedSettings(load_resistance=-1.0)
