"""Sensor faults and filter divergence, injected into the closed loop of simulator, UKF and
re-adhesion controller: each is noticed, flagged, kept out of the estimate, and recovered from."""

import math

import numpy as np
import pytest

from adhesion.estimators import EstimatorSettings
from adhesion.estimators.online import OnlineEstimator
from adhesion.estimators.steps import O_MU0_STD
from adhesion.faults import FaultInjector, FaultSettings, SignalMonitor
from adhesion.params import ParameterError
from adhesion.readhesion import STATUS_CODE, STATUSES, ReadhesionSettings, run_closed_loop
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from adhesion.slip import SlipLoopSettings

SAFE_DEGRADED = STATUS_CODE["fallback: degraded"]


@pytest.fixture(scope="module")
def base_run():
    """ch5 base, case 3 (excited, settled at 20 pi), 4 s: the samples every fault below corrupts."""
    sc = load_scenario("ch5_base", {"load": {"case": 3}, "duration": 4.0})
    return sc, Simulator(sc).run()


def feed(rec, online, inject=None, batch=0.01):
    """Batch a recording through an online estimator; per batch: (t_end, latest, events)."""
    n = int(round(batch * rec.rate))
    out = []
    for k in range(0, len(rec), n):
        b = {c: v[k : k + n] for c, v in rec.columns.items() if not c.startswith("true_")}
        rows = online.process(inject(b) if inject else b)
        assert np.all(np.isfinite(rows[:, 0])), "an estimate went NaN"
        out.append((float(b["t"][-1]), online.latest, online.pop_events()))
    return out


def uneven_batches(rec, inject, seed: int, largest: int):
    """The recording's samples (not its truth) in batches of 1 to ``largest`` rows, through ``inject``."""
    sizes = np.random.default_rng(seed).integers(1, largest, 200)
    edges = np.concatenate([[0], np.cumsum(sizes)])
    edges = edges[edges < len(rec)].tolist() + [len(rec)]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        yield inject({c: v[a:b] for c, v in rec.columns.items() if not c.startswith("true_")})


def first_time(history, predicate):
    return next((t for t, latest, _ in history if predicate(latest)), math.nan)


def events_of(history):
    return [e for _, _, evs in history for e in evs]


def test_roller_encoder_lost_mid_run_closed_loop():
    """The roller encoder stops for 1 s under a full-torque oil patch: within 0.1 s the axle is
    degraded and the command falls back (the drive's slip loop on its own set point); after the
    encoder returns the estimate comes back, and the controller with it."""
    sc = load_scenario("oil_patch", {"duration": 8.0})
    lost_at, back_at = 4.0, 5.0
    rec = run_closed_loop(sc, sample_fault=FaultInjector("encoder_loss", lost_at, back_at))
    t, degraded, status = rec["t"], rec["est_degraded"].astype(bool), rec["control_status"]
    noticed = t[np.argmax(degraded & (t >= lost_at))]
    assert lost_at <= noticed <= lost_at + 0.1
    assert not degraded[t < lost_at].any(), "flagged before the fault"
    during = (t > noticed + 0.02) & (t < back_at)
    assert np.all(status[during] == SAFE_DEGRADED)
    assert np.all(rec["creepage_setpoint"][during] == SlipLoopSettings().fallback_creepage)
    assert np.max(np.abs(rec["true_creepage"][during])) < 0.05  # the loop holds the wheel meanwhile
    assert ReadhesionSettings().safe_mu0 < 0.1
    assert np.all(np.isfinite(rec["est_mu0"]))
    # back: degraded clears within clear_after of the encoder's return, control resumes
    cleared = t[np.argmax(~degraded & (t >= back_at))]
    assert back_at <= cleared <= back_at + FaultSettings().clear_after + 0.02
    after = t > cleared + 0.5
    assert after.any() and not np.any(status[after] == SAFE_DEGRADED)
    assert {STATUSES[c] for c in np.unique(status[after])} <= {"estimate", "fallback: unexcited"}


def test_roller_encoder_lost_in_the_estimator(base_run):
    sc, rec = base_run
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    hist = feed(rec, online, FaultInjector("encoder_loss", 2.0, 3.0))
    noticed = first_time(hist, lambda e: "roller_encoder" in e.faults)
    assert 2.0 <= noticed <= 2.1
    during = [e for t, e, _ in hist if noticed < t < 3.0]
    assert all(e.degraded and e.condition == "unknown" for e in during)
    evs = events_of(hist)
    kinds = [(e.event, e.detail) for e in evs]
    assert ("onset", "roller_encoder") in kinds and ("clearance", "roller_encoder") in kinds
    assert ("reinitialised", "roller encoder back") in kinds
    # recovered: the last estimates say again what they said before the fault, a second after
    # the filter restarted: an interval that holds the truth and the one said before it (near a
    # band's edge the word may be one-sided, never unknown), near the truth
    before = [e for t, e, _ in hist if 1.5 < t < 2.0][-1]
    end = hist[-1][1]
    truth = rec["true_mu0"][-1]
    assert not end.degraded and end.faults == ()
    assert end.condition != "unknown" and end.mu0_low <= truth <= end.mu0_high
    assert before.mu0_low <= truth <= before.mu0_high
    assert end.mu0_low < before.mu0_high and before.mu0_low < end.mu0_high
    assert end.mu0 == pytest.approx(truth, abs=0.03)


@pytest.mark.parametrize("column", ["i_alpha", "u_beta", "omega_motor"])
def test_frozen_signal_is_flagged_and_blanked(base_run, column):
    sc, rec = base_run
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    hist = feed(rec, online, FaultInjector("frozen", 2.0, 2.5, column=column))
    name = f"frozen:{column}"
    noticed = first_time(hist, lambda e: name in e.faults)
    assert 2.0 <= noticed <= 2.0 + FaultSettings().frozen_after + 0.011
    cleared = next(t for t, e, _ in hist if t > noticed and name not in e.faults)
    assert 2.5 <= cleared <= 2.5 + FaultSettings().clear_after + 0.011
    assert all(e.condition == "unknown" for t, e, _ in hist if noticed < t < 2.5)
    assert not any(e.faults for t, e, _ in hist if t < 2.0)


def test_nan_burst_flagged_no_nan_out(base_run):
    sc, rec = base_run
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    hist = feed(rec, online, FaultInjector("nan", 2.0, 2.05, column="i_beta"))
    assert 2.0 <= first_time(hist, lambda e: "nan:i_beta" in e.faults) <= 2.011
    end = hist[-1][1]
    assert end.faults == () and math.isfinite(end.mu0)
    assert end.mu0 == pytest.approx(rec["true_mu0"][-1], abs=0.03)


def test_current_gain_step_detected(base_run):
    """One current sensor's gain steps by 50 %: the alpha and beta currents no longer have the
    same RMS. Noticed within imbalance_windows + 1 comparison windows; the healthy run is never flagged."""
    sc, rec = base_run
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    hist = feed(rec, online, FaultInjector("gain", 2.0, column="i_alpha", gain=1.5))
    noticed = first_time(hist, lambda e: "current_gain" in e.faults)
    s = FaultSettings()
    assert 2.0 < noticed <= 2.0 + (s.imbalance_windows + 1) * s.imbalance_window + 0.011
    assert all(e.condition == "unknown" for t, e, _ in hist if t > noticed)
    assert online.monitor._last_ratio == pytest.approx(1.5, rel=0.08)
    healthy = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    assert not any(e.faults for _, e, _ in feed(rec, healthy))


def test_forced_divergence_reinitialises(base_run):
    """The filter is made to believe, with a tiny covariance, a motor speed 300 rad/s wrong:
    its innovations run far beyond their covariance, it is started again from the latest
    measurements within the divergence window, an event says so, and it converges again."""
    sc, rec = base_run
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    n = int(0.01 * rec.rate)
    names = online.filter.state_names
    forced = False
    hist = []
    for k in range(0, len(rec), n):
        b = {c: v[k : k + n] for c, v in rec.columns.items() if not c.startswith("true_")}
        if not forced and b["t"][0] >= 2.0:
            f = online.filter
            f.x[names.index("omega_motor")] += 300.0
            f.P[:] = np.eye(len(names)) * 1e-12
            forced, t_forced = True, float(b["t"][0])
        rows = online.process(b)
        assert np.all(np.isfinite(rows[:, [0, O_MU0_STD]]))
        hist.append((float(b["t"][-1]), online.latest, online.pop_events()))
    reinit = [e for e in events_of(hist) if e.event == "reinitialised"]
    assert reinit, "divergence went unnoticed"
    assert t_forced <= reinit[0].t <= t_forced + 0.1
    assert "NIS" in reinit[0].detail
    assert online.reinitialisations == len(reinit) <= 2
    end = hist[-1][1]
    assert end.omega_motor == pytest.approx(rec["omega_motor"][-1], abs=1.0)
    assert end.mu0 == pytest.approx(rec["true_mu0"][-1], abs=0.03)


def test_broken_covariance_restarts_with_event(base_run):
    sc, rec = base_run
    online = OnlineEstimator(sc.rig, EstimatorSettings(measurements="z1"))
    n = int(0.01 * rec.rate)
    evs = []
    for k in range(0, int(2.5 * rec.rate), n):
        b = {c: v[k : k + n] for c, v in rec.columns.items() if not c.startswith("true_")}
        if abs(b["t"][0] - 2.0) < 1e-6:
            online.filter.P[:] = -np.eye(len(online.filter.state_names))
        online.process(b)
        evs += online.pop_events()
    restarts = [e for e in evs if e.event == "covariance_restart"]
    assert len(restarts) >= 1 and restarts[0].t == pytest.approx(2.0, abs=2e-4)
    assert math.isfinite(online.latest.mu0)


def test_monitor_settings_and_injector_checked():
    with pytest.raises(ParameterError, match="faults.clear_after"):
        FaultSettings(clear_after=0)
    with pytest.raises(ParameterError, match="fault kind 'melt'"):
        FaultInjector("melt", 1.0)
    with pytest.raises(ParameterError, match="end"):
        FaultInjector("nan", 2.0, 1.0)


def test_monitor_quiet_at_standstill_and_on_steady_counts():
    """A roller count that does not move is no fault while the motor stands still."""
    m = SignalMonitor()
    t = np.arange(2000) * 1e-4
    rng = np.random.default_rng(1)
    batch = {
        "t": t,
        "i_alpha": rng.normal(0, 0.05, t.size),
        "i_beta": rng.normal(0, 0.05, t.size),
        "u_alpha": rng.normal(0, 0.5, t.size),
        "u_beta": rng.normal(0, 0.5, t.size),
        "omega_motor": rng.normal(0, 0.02, t.size),
        "omega_roller": np.zeros(t.size),
        "roller_count": np.zeros(t.size, np.int64),
    }
    m.check(batch)
    assert m.active == {} and m.events == []
    batch["omega_motor"] = batch["omega_motor"] + 30.0  # now turning: the still count is a loss
    m.check({**batch, "t": t + 0.2})
    assert "roller_encoder" in m.active
    assert m.active["roller_encoder"] == pytest.approx(0.2 + FaultSettings().encoder_timeout, abs=2e-4)


# one of each kind, the counts made floats by a NaN too; the gain's runs to the end
FAULTS = [
    FaultInjector("encoder_loss", 1.0, 1.6),
    FaultInjector("frozen", 1.0, 1.3, column="u_alpha"),
    FaultInjector("nan", 1.0, 1.02, column="i_beta"),
    FaultInjector("nan", 1.0, 1.02, column="roller_count"),
    FaultInjector("gain", 1.5, column="i_alpha", gain=1.5),
]


# NaN counts alone raise no fault (the encoder's clock restarts at each), so give no events to compare
@pytest.mark.parametrize("inject", [f for f in FAULTS if f.column != "roller_count"], ids=lambda f: f.kind)
def test_compiled_monitor_equals_the_reference(base_run, inject):
    """The compiled pass and the plain numpy rules see the same faults at the same samples,
    over batches of uneven size."""
    _, rec = base_run
    fast, plain = SignalMonitor(), SignalMonitor(compiled=False)
    for batch in uneven_batches(rec, inject, seed=5, largest=400):
        out_fast, out_plain = fast.check(batch), plain.check(batch)
        for col in out_plain:
            np.testing.assert_array_equal(
                np.isnan(np.asarray(out_fast[col], float)), np.isnan(np.asarray(out_plain[col], float)), err_msg=col
            )
        assert fast.active == plain.active
    assert fast.pop_events() == plain.pop_events() != []
    if inject.kind == "gain":
        assert fast._last_ratio == pytest.approx(plain._last_ratio, rel=1e-12)


@pytest.mark.parametrize("filter_rate", [None, 2000.0], ids=["every-sample", "2kHz"])
@pytest.mark.parametrize("inject", FAULTS, ids=lambda f: f"{f.kind}-{f.column}")
def test_the_one_compiled_pass_of_a_batch_equals_the_general_way(base_run, inject, filter_rate):
    """OnlineEstimator.process takes a warm filter's batch with no fault active through one
    compiled call (online._one_pass): its outputs, condition codes, latest estimate, events and
    books equal those of the general way to the bit, through a fault's onset and clearance and
    over batches of uneven size; a fault active, or counts that became floats, take the general way."""
    sc, rec = base_run
    settings = EstimatorSettings(filter_rate=filter_rate)
    one, general = OnlineEstimator(sc.rig, settings), OnlineEstimator(sc.rig, settings)
    general._in_one_pass = lambda batch, t: False
    in_one_pass = batches = 0
    for batch in uneven_batches(rec, inject, seed=7, largest=300):
        batches += 1
        taken = one._in_one_pass(batch, np.asarray(batch["t"], float))
        assert not (taken and one.monitor.active)
        in_one_pass += taken
        np.testing.assert_array_equal(one.process(batch), general.process(batch))
        np.testing.assert_array_equal(one._codes, general._codes)
        np.testing.assert_array_equal(one._certainty_codes, general._certainty_codes)
        np.testing.assert_equal(vars(one.latest), vars(general.latest))  # NaN equal to NaN
        assert one.pop_events() == general.pop_events()
    assert in_one_pass > batches // 4  # outside the warm-up and the faults' spans (the gain's runs on)
    for name in ("nan_samples", "samples", "faults", "rejected", "reinitialisations"):
        assert getattr(one, name) == getattr(general, name), name
    assert one.monitor._last_ratio == general.monitor._last_ratio
    np.testing.assert_array_equal(one.filter.P, general.filter.P)


def test_a_malformed_batch_names_its_column_either_way_and_changes_nothing(base_run):
    sc, rec = base_run
    one, general = OnlineEstimator(sc.rig), OnlineEstimator(sc.rig)
    general._in_one_pass = lambda batch, t: False
    columns = {c: v for c, v in rec.columns.items() if not c.startswith("true_")}
    for k in range(0, 5000, 100):  # past the warm-up
        batch = {c: v[k : k + 100] for c, v in columns.items()}
        one.process(batch)
        general.process(batch)
    batch = {c: v[5000:5100] for c, v in columns.items()}
    assert one._in_one_pass(batch, batch["t"])
    for est in (one, general):  # one check, one message, on either way
        for name, short in (
            ("i_beta", batch["i_beta"][:99]),
            ("roller_count", batch["roller_count"][:-1]),
            ("t_load", batch["t_load"][:99, None]),
        ):
            shape = "\\(99,\\)" if short.ndim == 1 else "\\(99, 1\\)"
            with pytest.raises(ValueError, match=f"column '{name}': {shape} values in a batch of 100 times"):
                est.process({**batch, name: short})
        with pytest.raises(ValueError, match="column 'u_alpha'"):
            est.process({c: v for c, v in batch.items() if c != "u_alpha"})
    np.testing.assert_array_equal(one.process(batch), general.process(batch))
    np.testing.assert_equal(vars(one.latest), vars(general.latest))
