import numpy as np
import pytest

from adhesion.contact import CreepModel
from adhesion.detect import ConditionSettings, classify, low_adhesion_events
from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.estimators.kf import motor_matrices, run_kf
from adhesion.evaluate import score
from adhesion.identify import fit_polach, rolling_speed_of
from adhesion.params import ParameterError
from adhesion.plant import motor_derivatives, plant_parameters
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


def test_kf_reproduces_the_thesis_0_27():
    sc = load_scenario("ch4_3_vhz")
    rec = simulate(sc)
    est, fit = run_kf(rec, sc.rig)
    assert fit.identifiable
    assert fit.mu0 == pytest.approx(0.27, abs=0.01)
    assert fit.mu0_low <= 0.27 <= fit.mu0_high
    # the points lie on the filter's own curve: the scatter alone says nothing of the scale they
    # share (normal force 10 %, torque constant 5 %), which the interval holds at least
    assert fit.mu0_high - fit.mu0_low >= 2 * 1.96 * 0.112 * fit.mu0 * (1 - 1e-9)
    t = rec["t"]
    m = t > 1.05
    assert np.sqrt(np.mean((est["t_e"][m] - rec["true_t_e"][m]) ** 2)) < 0.05  # N m


def test_kf_matrices_are_the_plant():
    sc = load_scenario("ch4_5_ukf")
    p = plant_parameters(sc.rig)
    a, b = motor_matrices(60.0, p)
    x = np.array([1.2, -0.4, 0.8, 0.3])
    u = np.array([120.0, -40.0])
    assert np.allclose(a @ x + b @ u, motor_derivatives(*x, 60.0, *u, p), rtol=1e-12)


def test_ekf_tracks_the_4_4_programme_from_motor_signals():
    sc = load_scenario("ch4_4_ekf")
    rec = simulate(sc)
    ekf = EstimatorSettings(kind="ekf", formulation="thesis", measurements="motor", load_rate=0.0, load_prior_std=1e-3)
    est, report = estimate_recording(rec, sc.rig, ekf)
    s = score(rec, est, sc)
    assert report.faults == 0
    assert s.creepage_rms < 0.003
    assert s.creep_force_rms < 2.0
    assert s.t_e_rms < 0.02
    # the roller is estimated from the dynamics alone (4-25 has no roller speed)
    assert np.sqrt(np.mean((est["omega_roller"] - rec["true_omega_roller"]) ** 2)) < 0.05


def test_fit_recovers_a_known_curve(rig):
    model = CreepModel(rig)
    rng = np.random.default_rng(0)
    g = np.concatenate([rng.uniform(0.001, 0.02, 3000), rng.uniform(0.05, 1.0, 3000)])
    v = rng.uniform(1.5, 3.0, g.size)
    f = model.force(g, v, 0.12, 0.4) + rng.normal(0, 0.5, g.size)
    fit = fit_polach(g, f, v, rig)
    assert fit.identifiable and fit.residual_ratio_fitted
    assert fit.mu0 == pytest.approx(0.12, abs=0.005)
    assert fit.mu0_low < 0.12 < fit.mu0_high
    assert fit.residual_ratio == pytest.approx(0.4, abs=0.1)
    # braking points fold onto traction: the same curve
    fit_b = fit_polach(-g, -f, v, rig)
    assert fit_b.mu0 == pytest.approx(fit.mu0, rel=1e-6)


def test_fit_in_the_linear_region_says_not_identifiable(rig):
    model = CreepModel(rig)
    g = np.linspace(1e-5, 2e-4, 2000)
    v = np.full(g.size, 2.0)
    fit = fit_polach(g, model.force(g, v, 0.3, 0.6), v, rig)
    assert not fit.identifiable
    assert fit.mu0_high - fit.mu0_low > 1.0


def test_fit_needs_points(rig):
    with pytest.raises(ParameterError, match="usable points"):
        fit_polach(np.zeros(10), np.zeros(10), np.ones(10), rig)


@pytest.mark.parametrize("condition, case, true_mu0", [("water", 3, 0.08), ("oil", 2, 0.04)])
def test_identify_from_ukf_estimates(condition, case, true_mu0):
    sc = load_scenario(f"ch5_{condition}", {"load": {"case": case}, "duration": 15.0})
    rec = simulate(sc)
    est, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements="z1"))
    m = est["t"] > 0.5
    fit = fit_polach(est["creepage"][m], est["creep_force"][m], rolling_speed_of(est, sc.rig)[m], sc.rig)
    assert fit.mu0 == pytest.approx(true_mu0, abs=0.02)


def test_condition_words_of_intervals():
    s = ConditionSettings()
    words = classify([0.45, 0.2, 0.05, 0.01, 0.2], [0.6, 0.3, 0.1, 0.03, 0.5], s)
    assert list(words) == ["dry", "wet", "low", "very_low", "at_least_wet"]
    # an interval that crosses the wet/low threshold (0.134) says both, not a flickering one of them
    assert list(classify([0.12], [0.15], s)) == ["wet_or_low"]
    with pytest.raises(ParameterError):
        ConditionSettings(dry_above=0.1, wet_above=0.2)


def test_low_adhesion_events():
    t = np.arange(9) * 0.1
    words = ["dry", "wet", "low", "wet_or_low", "unknown", "very_low", "at_least_wet", "wet", "low_or_very_low"]
    ev = low_adhesion_events(t, words)
    # an onset where every band the word admits is low adhesion, a clearance where none is; an
    # interval across the threshold, or unknown, holds the alarm
    assert [(e.kind, round(e.t, 1), e.condition) for e in ev] == [
        ("onset", 0.2, "low"),
        ("clearance", 0.6, "at_least_wet"),
        ("onset", 0.8, "low_or_very_low"),
    ]


@pytest.mark.parametrize("kind", ["kf", "ekf", "ukf"])
def test_one_interface_for_the_three(kind):
    from adhesion.estimators import KalmanEstimator
    from adhesion.estimators.filters import measurement_variances
    from adhesion.estimators.kf import MotorKalmanFilter
    from adhesion.estimators.replay import measurement_matrix

    sc = load_scenario("ch4_4_ekf", {"duration": 0.6})
    rec = simulate(sc)
    settings = EstimatorSettings(kind="ekf" if kind == "ekf" else "ukf", measurements="z2")
    est = MotorKalmanFilter(sc.rig) if kind == "kf" else KalmanEstimator(sc.rig, settings)
    z = measurement_matrix(rec, sc.rig, use_counts=False)
    r = measurement_variances(sc.rig, settings, rec.columns, len(rec), 0.06)
    u = np.column_stack([rec["u_alpha"], rec["u_beta"]])
    est.initialise(z[0])
    for k in range(1, len(rec)):
        est.predict(u[k - 1], 1e-4, u_next=u[k])
        est.update(z[k], r[k])
    n = len(est.mean)
    assert est.covariance.shape == (n, n)
    assert np.allclose(est.covariance, est.covariance.T)
    assert np.all(np.linalg.eigvalsh(est.covariance) > 0)
    # every one of them has the electric torque right after 0.6 s
    assert est.estimate()["t_e"] == pytest.approx(rec["true_t_e"][-1], abs=0.05)
