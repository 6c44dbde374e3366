"""The estimators: filterpy as the reference, the thesis's numbers, honesty, bad input."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from adhesion.estimators import EstimatorSettings, KalmanEstimator, estimate_recording
from adhesion.estimators.filters import measurement_variances
from adhesion.estimators.model import (
    frame_rate,
    make_lane_work,
    process,
    process_lanes,
    rotor_resistance_into,
    stage_voltages,
    substeps,
)
from adhesion.estimators.replay import measurement_matrix
from adhesion.evaluate import excited_mask, score
from adhesion.params import ParameterError, load_rig
from adhesion.recording import Recording, RecordingError
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


@pytest.fixture(scope="module")
def ch4_5():
    sc = load_scenario("ch4_5_ukf")
    return sc, simulate(sc)


def run(sc, rec, **kw):
    est, report = estimate_recording(rec, sc.rig, EstimatorSettings(**kw))
    return est, report, score(rec, est, sc)


@pytest.mark.parametrize("formulation, stiff", [("compact", True), ("compact", False), ("thesis", True)])
def test_compiled_ukf_agrees_with_filterpy(ch4_5, formulation, stiff):
    """Both integrations of the slip mode (exponential where it is stiff against the step, and
    explicit sub-steps) step for step as filterpy's UKF on the same process function."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    sc, rec = ch4_5
    # the rotor resistance always corrected (filterpy has no consider state)
    settings = EstimatorSettings(
        formulation=formulation,
        measurements="z1",
        use_counts=formulation == "compact",
        rotor_resistance_torque_share=0.0,
        stiff_integration=stiff,
    )
    est = KalmanEstimator(sc.rig, settings, sample_period=1e-4)
    start = int(4.45 * 10_000)  # into the low-adhesion slip at 4.5 s
    part = rec.slice(start, start + 200)
    z = measurement_matrix(part, sc.rig, settings.use_counts)
    r = measurement_variances(sc.rig, settings, part.columns, len(part), 0.06)
    u = np.column_stack([part["u_alpha"], part["u_beta"]])
    est.initialise(z[0], counts=settings.use_counts)
    rows = np.flatnonzero(est.soc >= 0)
    idx = est.soc[rows]
    work = [np.empty(6) for _ in range(5)]
    p_point = np.empty_like(est.p)
    us = np.empty((256, 2))
    current = {}

    def fx(x, dt):
        xp = np.empty_like(x)
        pw = rotor_resistance_into(x, est.p, est.fp, p_point)
        process(x, us, dt, current["n_sub"], current["w_f"], pw, est.fp, xp, *work)
        return xp

    ukf = UnscentedKalmanFilter(
        dim_x=est.n,
        dim_z=len(idx),
        dt=1e-4,
        hx=lambda x: x[idx],
        fx=fx,
        points=MerweScaledSigmaPoints(est.n, alpha=settings.alpha, beta=settings.beta, kappa=settings.kappa),
    )
    ukf.x, ukf.P = est.x.copy(), est.P.copy()
    q = np.diag(est.noise.step + est.noise.rate * 1e-4 + est.noise.rate2 * 1e-8)
    speeds = [est.state_names.index(name) for name in ("omega_motor", "omega_roller")]
    stiff_steps = 0
    for k in range(1, len(part)):
        dt = part["t"][k] - part["t"][k - 1]
        uu = np.array([u[k - 1, 0], u[k - 1, 1], u[k, 0], u[k, 1]])
        current["w_f"] = frame_rate(ukf.x, est.p, est.fp)  # the mean's, for every point
        current["n_sub"] = substeps(ukf.x, uu, dt, current["w_f"], est.p, est.fp)
        stage_voltages(uu, dt, current["n_sub"], est.fp, us)
        # a step long against the slip mode (n_sub < 0) takes the speeds' noise before it
        ukf.Q = q.copy()
        if current["n_sub"] < 0:
            stiff_steps += 1
            ukf.P[speeds, speeds] += q[speeds, speeds]
            ukf.Q[speeds, speeds] = 0.0
        ukf.predict(dt=dt)
        ukf.update(z[k, rows], R=np.diag(r[k, rows]))
        est.predict(u[k - 1], dt, u_next=u[k])
        est.update(z[k], r[k])
        scale = np.maximum(np.abs(ukf.x), 1.0)
        assert_allclose(est.x, ukf.x, rtol=1e-8, atol=1e-8 * scale.max())
        assert_allclose(est.P, ukf.P, rtol=1e-7, atol=1e-8 * np.abs(ukf.P).max())
    assert stiff_steps == (len(part) - 1 if stiff else 0), "the slip at 4.5 s is stiff against 0.1 ms"


def test_the_sigma_points_take_the_filters_parameters_as_they_are_now(ch4_5):
    """The points' parameter rows are filled once per filter, not at every predict: a filter
    whose parameters change in place (the motor's inertia here) predicts as a filter built
    with them does, and not as it did with the old ones."""
    from adhesion.plant import P_INV_J_EQ

    sc, rec = ch4_5
    part = rec.slice(int(4.5 * 10_000), int(4.5 * 10_000) + 1)
    z = measurement_matrix(part, sc.rig, True)[0]
    u = np.array([part["u_alpha"][0], part["u_beta"][0]])
    changed, fresh = (KalmanEstimator(sc.rig, EstimatorSettings(), sample_period=5e-4) for _ in range(2))
    for est in (changed, fresh):
        est.initialise(z, counts=True)
    changed.predict(u, 5e-4, u_next=u)  # its rows filled with the file's parameters
    changed.initialise(z, counts=True)
    before = changed.x.copy()
    for est in (changed, fresh):
        est.p[P_INV_J_EQ] *= 0.5
    for est in (changed, fresh):
        est.predict(u, 5e-4, u_next=u)
    np.testing.assert_array_equal(changed.x, fresh.x)
    np.testing.assert_array_equal(changed.P, fresh.P)
    assert not np.array_equal(changed.x, before), "the step moved the state"


@pytest.mark.parametrize(("n_sub", "turned"), [(-1, True), (-3, True), (-1, False), (2, True)])
def test_sigma_points_side_by_side_propagate_as_one_by_one(ch4_5, n_sub, turned):
    """process_lanes, which the UKF's predict takes for its sigma points, gives each point the
    very numbers process gives it alone (exponential Heun in one and in three sub-steps, in the
    rotor flux's frame and in the stator's, and plain Heun), with each point's own rotor
    resistance, in the low-adhesion slip at 4.5 s."""
    sc, rec = ch4_5
    est = KalmanEstimator(sc.rig, EstimatorSettings(), sample_period=1e-4)
    part = rec.slice(int(4.5 * 10_000), int(4.5 * 10_000) + 1)
    est.initialise(measurement_matrix(part, sc.rig, True)[0], counts=True)
    m = 2 * est.n + 1
    spread = np.sqrt(np.diag(est.P))
    sig = est.x + np.random.default_rng(7).standard_normal((m, est.n)) * spread
    dt = 8e-4
    uu = np.array([part["u_alpha"][0], part["u_beta"][0], part["u_alpha"][0] * 0.99, part["u_beta"][0] * 1.01])
    us = np.empty((256, 2))
    stage_voltages(uu, dt, n_sub, est.fp, us)
    lw = make_lane_work(m)
    lw.points[:] = np.arange(m)
    for s in range(m):
        rotor_resistance_into(sig[s], est.p, est.fp, lw.params[s])
    out = np.full((est.n, m), np.nan)
    w_f = frame_rate(est.x, est.p, est.fp) if turned else 0.0
    assert w_f > 100.0 or not turned, "the flux turns at about the stator frequency"
    process_lanes(sig, m, us, dt, n_sub, w_f, est.fp, out, lw)
    work = [np.empty(6) for _ in range(5)]
    pw = np.empty_like(est.p)
    alone = np.empty(est.n)
    for s in range(m):
        process(sig[s], us, dt, n_sub, w_f, rotor_resistance_into(sig[s], est.p, est.fp, pw), est.fp, alone, *work)
        np.testing.assert_array_equal(out[:, s], alone, err_msg=f"sigma point {s}")
    assert np.ptp(out[est.state_names.index("omega_motor")]) > 0.0, "the points differ"


def test_stepping_equals_the_batch(ch4_5):
    sc, rec = ch4_5
    part = rec.slice(0, 3000)
    batch, _ = estimate_recording(part, sc.rig, EstimatorSettings(warmup=0.0))
    settings = EstimatorSettings(warmup=0.0)
    est = KalmanEstimator(sc.rig, settings, sample_period=1e-4)
    z = measurement_matrix(part, sc.rig, True)
    r = measurement_variances(sc.rig, settings, part.columns, len(part), 0.06)
    u = np.column_stack([part["u_alpha"], part["u_beta"]])
    est.initialise(z[0], counts=True)
    t = part["t"]
    for k in range(len(part)):
        if k == 0:
            est.step(z[0], r[0], u[0], 0.0, u_next=u[0])
        else:
            est.step(z[k], r[k], u[k - 1], t[k] - t[k - 1], u_next=u[k])
        if k in (10, 999, 2999):
            e = est.estimate()
            assert e["mu0"] == pytest.approx(batch["mu0"][k], rel=1e-12)
            assert e["creep_force"] == pytest.approx(batch["creep_force"][k], rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("measurements", ["z1", "z2"])
def test_ch4_5_accuracy_and_response(ch4_5, measurements):
    sc, rec = ch4_5
    est, report, s = run(sc, rec, measurements=measurements)
    assert s.excited_fraction > 0.02
    assert s.rms_excited <= 0.02
    low = [st for st in s.steps if st.mu0_after == 0.06][0]
    limit = 0.2 if measurements == "z1" else 0.5  # thesis 4.5.2: 0.2 s (z1), 0.5 s (z2)
    assert low.response_from_excitation <= limit
    assert report.faults == 0
    for col in ("mu0", "mu0_std", "creepage", "creep_force", "t_e", "omega_roller"):
        assert np.all(np.isfinite(est[col])), col


def test_z3_gives_the_roller_speed_from_the_motor_and_the_load():
    # thesis 5.4: without the roller speed its z3 filter wanders away; the replay's roller speed
    # comes from the motor's side and the generator's law instead (tests/test_roller_speed.py)
    sc = load_scenario("ch5_base", {"load": {"case": 3}, "duration": 15.0})
    rec = simulate(sc)
    est1, _, s1 = run(sc, rec, measurements="z1")
    est3, _, s3 = run(sc, rec, measurements="z3")
    after = rec["t"] > 0.5
    err1 = (est1["omega_roller"] - rec["true_omega_roller"])[after]
    err3 = (est3["omega_roller"] - rec["true_omega_roller"])[after]
    assert np.sqrt(np.mean(err1**2)) < 0.01  # rad/s
    # within the creepage an adhering wheel may have (its range, not its value, is known)
    assert np.sqrt(np.mean(err3**2)) < 0.025 * np.mean(rec["true_omega_roller"])
    # (case 2 covers less: docs/vehicle.md, "The rig without its roller", benchmarks/z3_eval.py)
    assert np.mean(np.abs(err3) <= 2 * est3["omega_roller_std"][after]) > 0.95
    # mostly adhering: mu0 told only where the wheel slipped, and then rightly
    definite = est3["certainty"] == "definite"
    assert definite.mean() < 0.05
    assert np.all(np.abs(rec["true_creepage"][definite]) > 0.005)
    assert "no roller speed" in est3.metadata["degraded"]


def test_counts_beat_differenced_speed(ch4_5):
    sc, rec = ch4_5
    _, rep_c, with_counts = run(sc, rec, measurements="z1")
    _, rep_s, speed_only = run(sc, rec, measurements="z1", use_counts=False)
    assert rep_c.used_counts and not rep_s.used_counts
    # a 10 ms difference has a quantum of 0.61 rad/s; the angle does not
    assert with_counts.creepage_rms < 0.2 * speed_only.creepage_rms
    assert with_counts.creep_force_rms < speed_only.creep_force_rms


@pytest.mark.parametrize("condition, case", [("base", 3), ("water", 1), ("water", 3), ("oil", 2), ("oil", 4)])
def test_chapter_5_programmes(condition, case):
    sc = load_scenario(f"ch5_{condition}", {"load": {"case": case}, "duration": 15.0})
    rec = simulate(sc)
    for ms in ("z1", "z2"):
        est, report, s = run(sc, rec, measurements=ms)
        assert s.excited_fraction > 0.3
        assert s.rms_excited <= 0.02, (condition, case, ms, s.rms_excited)
        assert report.faults == 0


def test_case_0_is_unknown_not_wrong():
    sc = load_scenario("ch5_base", {"load": {"case": 0}, "duration": 15.0})
    rec = simulate(sc)
    est, _, s = run(sc, rec, measurements="z1")
    assert s.excited_fraction == 0.0
    # mostly unknown; where the speed steps do tell something, what is told is right: the word
    # is the truth's, and the truth lies within the 2 sigma it claims
    assert s.known_fraction < 0.10
    known = np.asarray(est["certainty"]) == "definite"
    assert set(np.asarray(est["condition"])[known]) <= {"wet"}  # rig_base, mu0 0.28
    inside = (est["mu0_low"] <= rec["true_mu0"]) & ~(est["mu0_high"] < rec["true_mu0"])  # high NaN: unbounded
    assert inside[known].mean() >= 0.9 and inside[rec["t"] > 0.5].mean() >= 0.98
    # every word said, one band or a range, admits the truth's band
    from adhesion.detect import word_excludes

    assert not word_excludes(est["condition"], rec["true_mu0"]).any()
    assert np.median(est["mu0_std"]) > 0.05


@pytest.mark.parametrize("rate", [1000.0, 2500.0])
def test_other_sample_rates(rate):
    sc = load_scenario("ch5_base", {"load": {"case": 3}, "duration": 10.0, "sample_rate": rate})
    rec = simulate(sc)
    assert rec.rate == pytest.approx(rate)
    _, _, s = run(sc, rec, measurements="z1")
    assert s.rms_excited <= 0.02


def test_another_rig_file(tmp_path, rig_text):
    # Motor B of thesis Table 3-4 and a heavier wheelset, in a rig file of its own
    text = rig_text.replace("normal_force = 284.45", "normal_force = 350.0")
    (tmp_path / "rig-b.toml").write_text(text)
    over = {"rig": {"file": str(tmp_path / "rig-b.toml"), "motor": "motor_b"}, "load": {"case": 1}, "duration": 15.0}
    sc = load_scenario("ch5_water", over)
    assert sc.rig.motor.rotor_resistance == 9.24 and sc.rig.mass.normal_force == 350.0
    rec = simulate(sc)
    _, _, s = run(sc, rec, measurements="z2")
    assert s.rms_excited <= 0.02
    # the wrong rig (the default one) is worse: the estimator does use the rig it is given
    est_wrong, _ = estimate_recording(rec, load_rig(), EstimatorSettings(measurements="z2"))
    wrong = score(rec, est_wrong, sc)
    assert wrong.rms_excited > s.rms_excited


def test_nan_samples_are_skipped_not_propagated(ch4_5):
    sc, rec = ch4_5
    cols = {k: v.copy() for k, v in rec.columns.items()}
    rng = np.random.default_rng(3)
    for col in ("i_alpha", "omega_motor", "t_load", "u_beta"):
        for start in rng.integers(1000, len(rec) - 200, 5):
            cols[col][start : start + 50] = np.nan
    bad = Recording(cols, rec.metadata)
    est, report = estimate_recording(bad, sc.rig, EstimatorSettings(measurements="z1"))
    assert report.nan_samples >= 5 * 50 * 3 * 0.9
    for col in ("mu0", "mu0_std", "creepage", "creep_force", "t_e", "omega_roller"):
        assert np.all(np.isfinite(est[col])), col
    assert score(rec, est, sc).rms_excited <= 0.02


def test_a_signal_the_set_needs_is_refused(ch4_5):
    sc, rec = ch4_5
    cols = dict(rec.columns)
    cols["t_load"] = np.full(len(rec), np.nan)
    with pytest.raises(ParameterError, match="z1 needs 't_load'"):
        estimate_recording(Recording(cols), sc.rig, EstimatorSettings(measurements="z1"))
    cols = {k: v for k, v in rec.columns.items() if k not in ("omega_roller", "roller_count")}
    with pytest.raises(ParameterError, match=r"z2 needs 'omega_roller'.*\(nor roller_count\)"):
        estimate_recording(Recording(cols), sc.rig, EstimatorSettings(measurements="z2"))
    cols = {k: v for k, v in rec.columns.items() if k != "u_alpha"}
    with pytest.raises(RecordingError, match="no column 'u_alpha'"):
        estimate_recording(Recording(cols), sc.rig, EstimatorSettings())


def test_covariance_stays_sound_and_a_broken_one_is_recovered(ch4_5):
    sc, rec = ch4_5
    settings = EstimatorSettings()
    est = KalmanEstimator(sc.rig, settings, sample_period=1e-4)
    part = rec.slice(20_000, 22_000)
    z = measurement_matrix(part, sc.rig, True)
    r = measurement_variances(sc.rig, settings, part.columns, len(part), 0.06)
    u = np.column_stack([part["u_alpha"], part["u_beta"]])
    est.initialise(z[0], counts=True)
    faults = []
    for k in range(1, len(part)):
        if k == 1000:
            est.P[:] = -np.eye(est.n)  # not positive definite: the factorisation fails
        faults.append(est.step(z[k], r[k], u[k - 1], 1e-4, u_next=u[k])[2])
        assert np.all(np.isfinite(est.x))
    assert faults[999] == 1 and sum(f > 0 for f in faults) == 1
    assert_allclose(est.P, est.P.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(est.P) > 0)
    e = est.estimate()
    assert math.isfinite(e["mu0"]) and 0.005 <= e["mu0"] <= 1.2


def test_excited_mask_definition(ch4_5):
    sc, rec = ch4_5
    m = excited_mask(rec, sc)
    assert np.all(np.abs(rec["true_creepage"][m]) > 0.005)
    t = rec["t"]
    for ts in sc.friction.times[1:]:
        assert not m[(t >= ts) & (t < ts + 0.5)].any()


def test_settings_are_checked():
    with pytest.raises(ParameterError, match="estimator.measurements"):
        EstimatorSettings(measurements="z9")
    with pytest.raises(ParameterError, match="estimator.residual_ratio"):
        EstimatorSettings(residual_ratio=1.5)
    with pytest.raises(ParameterError, match="estimator.encoder_speed_variance: must be positive"):
        EstimatorSettings(encoder_speed_variance=-1.0)
    with pytest.raises(ParameterError, match="estimator.kind: 'pf' is not one of ukf, ekf"):
        EstimatorSettings(kind="pf")


def test_a_filter_made_afresh_takes_the_compiled_entry_point_of_its_numba_types_from_the_cache():
    """filters._numba_form stands in for numba.typeof (2 ms of a fresh filter's first batch):
    forms equal exactly where the types are, over kinds, formulations, filter rates and arrays
    read-only or strided; a second filter of the same settings takes the first's entry point,
    and its outputs are those of one that went through numba.typeof, to the bit."""
    import itertools

    import numba

    from adhesion.estimators import filters
    from adhesion.estimators.online import OnlineEstimator
    from adhesion.scenario import load_scenario
    from adhesion.simulate import simulate

    rig = load_rig()
    rec = simulate(load_scenario("ch5_water", {"duration": 0.05}))
    batch = {c: v[:200] for c, v in rec.columns.items()}
    settings = [
        EstimatorSettings(measurements="z2", filter_rate=1000.0),
        EstimatorSettings(measurements="z2"),
        EstimatorSettings(kind="ekf", measurements="z2"),
        EstimatorSettings(kind="ekf", formulation="thesis", measurements="motor", load_rate=0.0),
    ]
    arguments = []
    for s in settings:
        est = OnlineEstimator(rig, s)
        est.process(batch)
        f = est.filter
        z, r, u = est._matrices(batch)[:3]
        t, out = np.asarray(batch["t"], float), np.empty((200, f.last_row.size))
        args = (f.parts, z, r, u, t, out, f.period, f.clock, f.last_row, f.block)
        frozen = z.copy()
        frozen.flags.writeable = False
        strided = np.repeat(t, 2)[::2]
        arguments += [
            args,
            (*args[:1], frozen, *args[2:]),
            (*args[:4], strided, *args[5:]),
            (*args[:3], np.asfortranarray(u), *args[4:]),
            (*args[:4], t.copy(), *args[5:]),
        ]
        again = OnlineEstimator(rig, s)
        again_out = again.process(batch)
        assert again.filter._run_batch is est.filter._run_batch
        filters._ENTRY_POINTS.clear()  # the next one through numba.typeof, as before the cache
        typed = OnlineEstimator(rig, s)
        np.testing.assert_array_equal(again_out, typed.process(batch))
    types = [tuple(map(numba.typeof, a)) for a in arguments]
    forms = [filters._numba_form(a) for a in arguments]
    for (fa, ta), (fb, tb) in itertools.combinations(zip(forms, types, strict=True), 2):
        assert (fa == fb) == (ta == tb)
    assert len(set(types)) > 2  # read-only and Fortran-ordered arrays are other types


def test_the_filters_tuning_is_in_the_rigs_own_proportion():
    """A rig of a hundred times the power with its own rig file: the load's prior, walk and bound
    scale with its load torque scale (the shipped rig's 5 N m, 25 N^2 m^2/s and 500 N m), and the
    speeds' process noise, an unmodelled torque over the inertia, stays what it is (the same
    accelerations). Held absolute, that rig's load (2600 N m) was clipped at 500 N m."""
    from adhesion.calibration import scaled_rig
    from adhesion.estimators.filters import load_settings, load_torque_scale, process_noise
    from adhesion.estimators.model import COMPACT, STATE_INDEX

    s = EstimatorSettings()
    rig, big = load_rig(), load_rig(overrides=scaled_rig(100.0)["overrides"])
    assert load_torque_scale(rig) == pytest.approx(113.78)
    assert load_settings(rig, s) == pytest.approx((25.0, 5.0, 500.0))
    assert load_settings(big, s) == pytest.approx((25.0e4, 500.0, 5.0e4))
    assert load_settings(big, EstimatorSettings(load_rate=1.0, load_prior_std=2.0, load_max=3.0)) == (1.0, 2.0, 3.0)
    for name in ("load_rate", "load_prior_std", "load_max"):  # None is "from the rig"; infinity is no value
        with pytest.raises(ParameterError, match=f"estimator.{name}: must be finite"):
            EstimatorSettings(**{name: math.inf})
    q, q_big = process_noise(rig, s, COMPACT, 1e-4)[1], process_noise(big, s, COMPACT, 1e-4)[1]
    for name in ("omega_motor", "omega_roller"):
        i = STATE_INDEX[COMPACT][name]
        assert q_big[i] == pytest.approx(q[i], rel=1e-9)
