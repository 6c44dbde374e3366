"""The multi-rate filter: blocks of samples per step, and the exponential slip mode that lets a
step be long. Held to the full-rate filter, to closed forms, and to itself across batch sizes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adhesion.calibration import MISMATCH_SUITE, calibration
from adhesion.detect import low_adhesion_events
from adhesion.estimators import EstimatorSettings, KalmanEstimator, estimate_recording, loops
from adhesion.estimators.model import (
    F_INVERTER_RATE,
    frame_rate,
    process,
    propagate,
    rotor_resistance_into,
    stage_voltages,
    substeps,
)
from adhesion.estimators.online import OnlineEstimator
from adhesion.evaluate import excited_mask
from adhesion.plant import P_R_R, P_RW_GEAR, creepage_of
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


@pytest.fixture(scope="module")
def oil2():
    case = next(c for c in MISMATCH_SUITE if c.label == "oil case 2, 1 % roller pulses lost")
    sc = case.load()
    return sc, simulate(sc)


def _onsets(est):
    return [e.t for e in low_adhesion_events(est["t"], est["condition"]) if e.kind == "onset"]


def test_a_filter_rate_of_the_sample_rate_is_the_full_rate_filter():
    sc = load_scenario("ch4_5_ukf", {"duration": 1.0})
    rec = simulate(sc)
    full, _ = estimate_recording(rec, sc.rig, EstimatorSettings())
    same, _ = estimate_recording(rec, sc.rig, EstimatorSettings(filter_rate=rec.rate))
    for name in ("mu0", "mu0_std", "creepage", "nis"):
        np.testing.assert_array_equal(np.asarray(same[name]), np.asarray(full[name]), err_msg=name)


def test_two_kilohertz_keeps_the_full_rate_accuracy_and_detection(oil2):
    """mu0 over the excited time within 0.002 of the full-rate filter, the same claims, the
    low-adhesion onset within 0.1 s, and one step in five (the rows between hold)."""
    sc, rec = oil2
    excited = excited_mask(rec, sc)
    results = {}
    for rate in (None, 2000.0):
        est, _ = estimate_recording(rec, sc.rig, EstimatorSettings(filter_rate=rate))
        err = (np.asarray(est["mu0"], float) - rec["true_mu0"])[excited]
        results[rate] = (est, math.sqrt(float(np.mean(err * err))), calibration(rec, est, sc))
    (full, rms_full, cal_full), (multi, rms_multi, cal_multi) = results[None], results[2000.0]
    assert excited.mean() > 0.5
    assert abs(rms_multi - rms_full) < 0.002, (rms_full, rms_multi)
    # the same claims, and none wrong: a definite one covers the truth, an uncertain one bounds it
    for share in ("definite_share", "uncertain_share"):
        assert abs(getattr(cal_multi, share) - getattr(cal_full, share)) < 0.02, share
    assert not cal_multi.wrong_definite > 0.0 and cal_multi.uncertain_wrong == 0.0
    on_full, on_multi = _onsets(full), _onsets(multi)
    assert len(on_full) == len(on_multi) >= 1
    assert max(abs(a - b) for a, b in zip(on_full, on_multi, strict=True)) < 0.1
    changes = np.count_nonzero(np.diff(np.asarray(multi["mu0"], float)))
    assert changes <= len(rec) / 5 + 1, "the filter steps at most every 5th sample of 10 kHz"


def test_a_braking_torque_step_inside_long_blocks_is_detected_as_at_every_sample():
    """Braking on low adhesion: the drive's current loop ramps the currents 0.6 -> 2.3 A along a
    near-straight line in 1.6 ms. Each 1.25 kHz block's samples are compared with the cubic
    through the currents before and after the step with the model's slopes; interpolated in
    magnitude and angle instead they were 51 of their sigmas off, the NIS window stayed above
    nis_high for 0.18 s and the onset came 0.18 s late."""
    sc = load_scenario("braking_low")
    rec = simulate(sc)
    full, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements="z2"))
    slow, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements="z2", filter_rate=1250.0))
    on_full, on_slow = _onsets(full), _onsets(slow)
    assert len(on_full) == len(on_slow) == 1
    assert abs(on_slow[0] - on_full[0]) < 0.01, (on_full, on_slow)
    t = np.asarray(rec["t"])
    after = (t > on_full[0]) & (t < on_full[0] + 0.2)
    assert np.asarray(slow["inconsistent"])[after].mean() < 0.05  # was 1.0 through the 0.18 s


def test_a_voltage_dropout_inside_blocks_gives_finite_estimates():
    """The block's currents take the model's slopes under the samples' voltages at its ends:
    through 50 ms without a voltage reading those are the last ones read, as for the predict."""
    sc = load_scenario("ch5_water", {"load": {"case": 3}, "duration": 0.6})
    rec = simulate(sc)
    t = np.asarray(rec["t"])
    for name in ("u_alpha", "u_beta"):
        rec[name][(t > 0.3) & (t < 0.35)] = np.nan
    est, _ = estimate_recording(rec, sc.rig, EstimatorSettings(filter_rate=2000.0))
    for name in ("mu0", "mu0_std", "creepage", "nis"):
        assert np.isfinite(np.asarray(est[name], float)).all(), name


@pytest.mark.parametrize("rate", [None, 2000.0])
def test_a_recording_that_starts_without_voltages_is_estimated_from_its_first_sound_sample(rate):
    """Its first 50 ms carry no voltage: those rows have no estimate (NaN, unknown, no fault),
    the report counts the rest, and every row after has finite estimates. The replay failed
    on such a recording (its books summed the rows it never ran)."""
    sc = load_scenario("ch5_water", {"load": {"case": 3}, "duration": 0.6})
    rec = simulate(sc)
    t = np.asarray(rec["t"])
    for name in ("u_alpha", "u_beta"):
        rec[name][t < 0.05] = np.nan
    est, report = estimate_recording(rec, sc.rig, EstimatorSettings(filter_rate=rate))
    before = t < 0.05 - 1e-9
    mu0 = np.asarray(est["mu0"], float)
    assert np.isnan(mu0[before]).all() and np.isfinite(mu0[~before]).all()
    assert set(np.asarray(est["condition"])[before]) == {"unknown"}
    assert (np.asarray(est["fault"])[before] == 0).all()
    assert report.faults == 0 and report.rejected >= 0


def test_blocks_do_not_depend_on_how_the_samples_are_batched():
    """A block straddles batches: the online filter fed 37 samples at a time gives what the
    replay of the whole recording gives, sample for sample."""
    sc = load_scenario("oil_patch", {"duration": 0.6})
    rec = simulate(sc)
    settings = EstimatorSettings(filter_rate=2000.0, warmup=0.1)
    replayed, _ = estimate_recording(rec, sc.rig, settings)
    online = OnlineEstimator(sc.rig, settings)
    cols = {c: np.asarray(rec[c]) for c in rec.names if not c.startswith("true_")}
    outs = []
    for a in range(0, len(rec), 37):
        outs.append(online.process({k: v[a : a + 37] for k, v in cols.items()}))
    out = np.vstack(outs)
    np.testing.assert_allclose(out[:, 0], np.asarray(replayed["mu0"], float), rtol=1e-12)
    np.testing.assert_allclose(out[:, 2], np.asarray(replayed["creepage"], float), rtol=1e-12, atol=1e-15)


def test_columns_of_any_layout_and_number_type_give_the_same_outputs():
    """A source's columns may be strided views (a simulator's, a table's) or of other number
    types: the compiled passes take them as the contiguous float64 they hold, to the bit."""
    sc = load_scenario("oil_patch", {"duration": 0.3})
    rec = simulate(sc)
    cols = {c: np.asarray(rec[c]) for c in rec.names if not c.startswith("true_")}
    wide = {k: np.repeat(v, 2)[::2] for k, v in cols.items()}  # the same values, every other element
    wide["roller_count"] = wide["roller_count"].astype(np.int32)
    assert not wide["i_alpha"].flags.c_contiguous
    settings = EstimatorSettings(filter_rate=2000.0, warmup=0.1)
    plain, strided = OnlineEstimator(sc.rig, settings), OnlineEstimator(sc.rig, settings)
    for a in range(0, len(rec), 100):
        expected = plain.process({k: v[a : a + 100] for k, v in cols.items()})
        got = strided.process({k: v[a : a + 100] for k, v in wide.items()})
        np.testing.assert_array_equal(got, expected)
    assert plain.latest.condition == strided.latest.condition and np.isfinite(plain.latest.mu0)


def test_the_warm_up_runs_from_the_first_sample_when_no_first_row_is_sound():
    """A first batch whose currents are all missing (a clamp that starts late): the filter
    starts from its first row, and the warm-up runs from that row's time, not the batch's last."""
    sc = load_scenario("ch5_base", {"duration": 0.05})
    rec = simulate(sc)
    cols = {c: np.asarray(rec[c]) for c in rec.names if not c.startswith("true_")}
    first = {k: v[:100].copy() for k, v in cols.items()}
    first["i_alpha"][:] = np.nan
    settings = EstimatorSettings(filter_rate=2000.0)
    est = OnlineEstimator(sc.rig, settings)
    est.process(first)
    assert est._warm_until == pytest.approx(cols["t"][0] + settings.warmup, abs=1e-12)
    out = est.process({k: v[100:200] for k, v in cols.items()})
    assert np.isfinite(out[:, 0]).all()


def test_the_block_voltage_has_the_samples_mean():
    """Samples of a voltage vector turning at 60 Hz, each held for its interval: the turn a step
    integrates with (model.stage_voltages from loops.block_voltages) has their mean."""
    est = KalmanEstimator(load_scenario("ch5_base").rig, EstimatorSettings())
    fs, m, f_e = 10_000.0, 5, 60.0
    angles = 2 * math.pi * f_e * np.arange(m + 1) / fs + 0.3
    u = 300.0 * np.column_stack([np.cos(angles), np.sin(angles)])  # samples 0..m, m is the step's end
    dt = m / fs
    clock = np.zeros(loops.N_CLOCK)
    clock[loops.CLOCK_UA], clock[loops.CLOCK_UB] = u[0]
    clock[loops.CLOCK_SA], clock[loops.CLOCK_SB] = u[:m].sum(axis=0) / fs  # held over each interval
    uu = np.empty(4)
    loops.block_voltages(clock, u[m], dt, est.fp[F_INVERTER_RATE], uu)
    n_sub = 64
    stages = np.empty((4 * n_sub, 2))
    stage_voltages(uu, dt, n_sub, est.fp, stages)
    # Heun's stages at the start and end of each sub-step: their trapezoid is the turn's mean
    turn_mean = 0.5 * (stages[0 : 2 * n_sub : 2] + stages[1 : 2 * n_sub : 2]).mean(axis=0)
    np.testing.assert_allclose(turn_mean, u[:m].mean(axis=0), atol=1e-3)
    assert np.linalg.norm(u[:m].mean(axis=0) - u[0]) > 10.0, "the voltage turns noticeably in the step"


def test_the_slip_mode_decays_as_the_contact_makes_it_in_one_long_step():
    """A wheel slipping 0.2 % faster than it rolls, no torque: over 1 ms (ten times the slip
    mode's time constant) one exponential step leaves what 64 explicit sub-steps leave."""
    sc = load_scenario("ch5_base")
    est = KalmanEstimator(sc.rig, EstimatorSettings())
    names = est.state_names
    x = np.zeros(est.n)
    x[names.index("omega_roller")] = 10.0
    w_rolling = 10.0 * est.p[P_R_R] / est.p[P_RW_GEAR]
    x[names.index("omega_motor")] = w_rolling * 1.002
    x[names.index("log_mu0")] = math.log(0.3)
    x[names.index("logit_residual_ratio")] = 0.0
    dt = 1e-3
    n_sub = substeps(x, np.zeros(4), dt, 0.0, est.p, est.fp)
    assert n_sub < 0, "1 ms is long against the slip mode: the exponential integration"
    us = np.zeros((256, 2))
    work = [np.empty(6) for _ in range(5)]
    pw = np.empty_like(est.p)

    def creepage_after(n):
        xp = np.empty_like(x)
        process(x, us, dt, n, 0.0, rotor_resistance_into(x, est.p, est.fp, pw), est.fp, xp, *work)
        return creepage_of(xp[names.index("omega_motor")], xp[names.index("omega_roller")], est.p)

    start = creepage_of(x[names.index("omega_motor")], x[names.index("omega_roller")], est.p)
    reference = creepage_after(64)
    exponential = creepage_after(n_sub)
    assert abs(reference) < 0.05 * abs(start), "the slip has decayed in the reference"
    assert abs(exponential - reference) < 0.01 * abs(start), (start, reference, exponential)


def test_the_rows_after_the_warm_up_hold_the_restarted_friction_not_the_warm_up_s():
    """At the warm-up's end the friction restarts from its prior; a filter at 1.25 kHz on 10 kHz
    samples is between two steps then (0.2496 and 0.2504 s), and the rows until its next step
    must show the restarted state. They showed the warm-up's last outputs, and on the oil patch
    under re-adhesion control that was mu0 0.047 +- 0.026 at 0.25 s: a false low-adhesion onset."""
    sc = load_scenario("ch5_base", {"duration": 0.3})
    rec = simulate(sc)
    settings = EstimatorSettings(measurements="z2", filter_rate=1250.0)
    est, _ = estimate_recording(rec, sc.rig, settings)
    t, mu0 = np.asarray(est["t"]), np.asarray(est["mu0"])
    start = t[0] + settings.warmup
    between = (t >= start - 1e-9) & (t < start + 3.5e-4)
    assert between.sum() == 4, "the warm-up ends between two steps"
    np.testing.assert_allclose(mu0[between], settings.mu0_initial, rtol=1e-12)
    assert mu0[np.flatnonzero(between)[0] - 1] != pytest.approx(settings.mu0_initial, rel=1e-9), "the warm-up moved it"


def test_the_voltage_between_samples_is_the_mean_of_the_inverter_s_updates():
    """Samples at 2 kHz of a 10 kHz inverter whose voltage turns at 188 rad/s: the mean voltage a
    block takes between two samples is the mean of the inverter's five held updates (a closed
    form), not the first sample held, which lags it by 0.04 rad (a 2 kHz recording filtered in
    blocks of two samples then failed its consistency test 2 634 times in 120 s of the demo)."""
    w, rate, inverter, amplitude = 188.0, 2000.0, 10_000.0, 120.0
    held = 1.0 / rate
    u = [amplitude * np.array([math.cos(w * t), math.sin(w * t)]) for t in (0.0, held)]
    updates = [amplitude * np.array([math.cos(w * j / inverter), math.sin(w * j / inverter)]) for j in range(5)]
    expected = np.mean(updates, axis=0)
    got = np.array(loops.interval_voltage(u[0][0], u[0][1], u[1], held, inverter))
    assert np.linalg.norm(got - expected) < 1e-3 * amplitude, (got, expected)
    assert np.linalg.norm(u[0] - expected) > 30 * np.linalg.norm(got - expected), "holding the first is far off"
    # an inverter at the sample rate holds each sample: the first one's voltage is the mean
    assert loops.interval_voltage(u[0][0], u[0][1], u[1], held, rate) == (u[0][0], u[0][1])


def test_a_long_step_predicts_the_currents_to_within_a_fraction_of_their_noise():
    """After the oil patch's speed step (94 rad/s), one step of a 1.25 kHz filter predicts the
    stator currents as 64 Runge-Kutta sub-steps do, to within 0.15 of the noise of the block's
    mean current: the error of the exponential Heun sub-steps grows as the cube of their length,
    and one sub-step over the whole 0.8 ms in the stator's frame left about a third of that
    noise, on every step (the consistency test then found the innovations too large and
    withheld the condition). In the rotor flux's frame the currents stand nearly still, and
    one sub-step is as accurate as two in the stator's frame were."""
    sc = load_scenario("oil_patch", {"duration": 6.0})
    rec = simulate(sc)
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z2", filter_rate=1250.0))
    online.process({c: np.asarray(v) for c, v in rec.columns.items() if not c.startswith("true_")})
    f = online.filter
    x = f.x.copy()
    assert abs(x[f.state_names.index("omega_motor")]) > 90.0, "after the speed step"
    dt = 8e-4
    k = len(rec) - 1
    # the step's voltage as the filter takes it (loops.block_voltages): the last one, turning as
    # the recording's voltage turned over the step before
    u0 = np.array([rec["u_alpha"][k], rec["u_beta"][k]])
    back = np.array([rec["u_alpha"][k - 8], rec["u_beta"][k - 8]])
    phi = math.atan2(back[0] * u0[1] - back[1] * u0[0], back @ u0)
    uu = np.array([*u0, math.cos(phi) * u0[0] - math.sin(phi) * u0[1], math.sin(phi) * u0[0] + math.cos(phi) * u0[1]])

    def currents_after(n_sub, order, w_f):
        return propagate(x, uu, dt, n_sub, w_f, f.p, f.fp, order)[:2]

    w_f = frame_rate(x, f.p, f.fp)
    assert w_f == pytest.approx(2 * x[f.state_names.index("omega_motor")], rel=0.1), "n_p w_m and the slip"
    n_sub = substeps(x, uu, dt, w_f, f.p, f.fp)
    assert n_sub == -1, "one exponential sub-step in the flux's frame"
    reference = currents_after(64, 4, 0.0)
    block_noise = sc.rig.sensors.current_noise_std / math.sqrt(dt * rec.rate)
    framed = np.abs(currents_after(n_sub, 2, w_f) - reference).max()
    assert framed < 0.15 * block_noise, (framed, block_noise)
    assert np.abs(currents_after(-1, 2, 0.0) - reference).max() > 3 * framed, "one sub-step in the stator's frame"
    assert np.abs(currents_after(-2, 2, 0.0) - reference).max() > framed, "two in the stator's frame"
    # a voltage that moves in that frame (its magnitude 30 % up within the step, as after a
    # torque step) takes more sub-steps, and they keep the currents as close
    uu[2:] *= 1.3
    n_sub = substeps(x, uu, dt, w_f, f.p, f.fp)
    assert n_sub < -1, "more sub-steps for a voltage that moves in the flux's frame"
    reference = currents_after(64, 4, 0.0)
    assert np.abs(currents_after(n_sub, 2, w_f) - reference).max() < 0.15 * block_noise
    assert np.abs(currents_after(-1, 2, w_f) - reference).max() > 0.15 * block_noise, "one is not enough"


@pytest.mark.parametrize("bad", ["nan", "-1", "inf", "fast"])
def test_a_bad_filter_rate_is_refused_by_name(bad, capsys):
    from services.estimator.service import SERVICE_FILTER_RATE, build_parser

    ap = build_parser()
    assert ap.parse_args([]).filter_rate == SERVICE_FILTER_RATE
    assert ap.parse_args(["--filter-rate", "0"]).filter_rate == 0.0  # every sample
    with pytest.raises(SystemExit):
        ap.parse_args(["--filter-rate", bad])
    assert "--filter-rate" in capsys.readouterr().err


def test_a_replay_by_default_gives_the_estimator_service_s_estimates(tmp_path):
    """`adhesion replay` runs the filter at the service's rate unless told otherwise, so the file
    it writes holds, row for row, what the service's filter (OnlineEstimator at that rate, fed
    10 ms batches) publishes; --filter-rate 0 is every sample, and differs."""
    import subprocess
    import sys

    from adhesion.estimators.kinds import SERVICE_FILTER_RATE
    from adhesion.recording import read_recording, write_recording

    sc = load_scenario("ch5_water", {"load": {"case": 4}, "duration": 1.5})
    rec = simulate(sc)
    path = tmp_path / "r.parquet"
    write_recording(path, rec)
    files = {}
    for name, extra in (("default", []), ("every", ["--filter-rate", "0"])):
        files[name] = tmp_path / f"{name}.parquet"
        subprocess.run([sys.executable, "-m", "services", "replay", str(path), "--measurements", "z2", "--quiet",
                        "--out", str(files[name]), *extra], check=True, capture_output=True, timeout=600)  # fmt: skip
    replayed, every = (read_recording(files[k], required=("t", "mu0_low", "creep_force")) for k in ("default", "every"))
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z2", filter_rate=SERVICE_FILTER_RATE))
    samples = {c: v for c, v in rec.columns.items() if not c.startswith("true_")}
    n = int(0.01 * rec.rate)
    rows = np.vstack([online.process({c: v[k : k + n] for c, v in samples.items()}) for k in range(0, len(rec), n)])
    from adhesion.estimators.steps import O_CREEP_FORCE, O_MU0_HIGH, O_MU0_LOW

    for col, name in ((O_MU0_LOW, "mu0_low"), (O_MU0_HIGH, "mu0_high"), (O_CREEP_FORCE, "creep_force")):
        np.testing.assert_allclose(rows[:, col], np.asarray(replayed[name]), rtol=1e-9, atol=1e-12, err_msg=name)
    late = np.asarray(rec["t"]) > 0.5
    assert not np.allclose(np.asarray(every["creep_force"])[late], np.asarray(replayed["creep_force"])[late])


def test_a_block_mean_of_a_count_is_as_certain_as_its_distinct_counts():
    """The roller angle is an encoder count: its quantisation error stands still until the count
    moves. A block of five samples of one count holds one error, so its mean is as uncertain
    as one sample; five distinct counts, five errors. The motor speed's noise is white, so
    its mean of five is five times as certain."""
    from adhesion.estimators import steps
    from adhesion.estimators.filters import channel_map
    from adhesion.estimators.model import CH_THETA_R, CH_W_M, COMPACT, N_CH
    from adhesion.params import load_rig

    f = KalmanEstimator(load_rig(), EstimatorSettings(filter_rate=2000.0), sample_period=1e-4)
    soc = channel_map(COMPACT, f.settings, counts=True)
    n, dt, q = f.n, 5e-4, 2 * np.pi / 4096
    r = np.full(N_CH, 1e-3)
    r[CH_THETA_R] = q * q / 12

    def mean_variances(angles):
        block = steps.make_block(n)
        for b, angle in enumerate(angles[:-1]):
            block.z[b, :] = np.nan
            block.z[b, CH_THETA_R], block.z[b, CH_W_M] = angle, 60.0
            block.t[b] = (b + 1) * 1e-4
        z = np.full(N_CH, np.nan)
        z[CH_THETA_R], z[CH_W_M] = angles[-1], 60.0
        zz, rr = np.full(N_CH, np.nan), np.full(N_CH, np.nan)
        x = np.zeros(n)
        steps._block_means(x, x, np.eye(n), np.zeros((n, steps.N_MEAN)), z, r, dt, block, len(angles) - 1, 0.0,
                           soc, f.fp, zz, rr)  # fmt: skip
        return rr[CH_THETA_R], rr[CH_W_M]

    still, speed = mean_variances([3 * q] * 5)
    assert still == pytest.approx(r[CH_THETA_R]) and speed == pytest.approx(r[CH_W_M] / 5)
    assert mean_variances([3 * q, 3 * q, 4 * q, 4 * q, 4 * q])[0] == pytest.approx(r[CH_THETA_R] / 2)
    assert mean_variances([k * q for k in range(5)])[0] == pytest.approx(r[CH_THETA_R] / 5)
