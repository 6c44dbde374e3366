"""What the estimate claims (issue 13): the certainty of a condition word, the curve's log-slope
behind the model term of mu0_std, the memory of an excitation and the consistency monitor."""

import math

import numpy as np
import pytest

from adhesion.detect import ConditionClassifier, shown
from adhesion.estimators import EstimatorSettings, steps
from adhesion.estimators.filters import KalmanEstimator
from adhesion.estimators.model import F_FN_STD, F_MEMORY_RATE, F_SLOPE_STD, ix_w_m, ix_w_r
from adhesion.params import load_rig
from adhesion.plant import creep_force_of, creepage_of, rolling_speed


def judge(mu0, sd, mu=None, mu_sd=None, inconsistent=None):
    words, cert = ConditionClassifier().judge(mu0, sd, mu, mu_sd, inconsistent)
    return list(zip(words, cert, strict=True))


def test_a_precise_estimate_is_definite_and_a_bound_is_uncertain():
    # precise: the band's word, definite
    assert judge([0.30], [0.01]) == [("wet", "definite")]
    # wide, but the whole 2-sigma interval 0.30 e^(+-0.3) = 0.22 .. 0.40 is wet: definite
    assert judge([0.30], [0.045]) == [("wet", "definite")]
    # wide and spanning low and very low (0.03 e^(+-1.33)): only the bound is known
    assert judge([0.03], [0.02]) == [("low", "uncertain")]
    # precise but at the boundary within low adhesion (0.043 +- 2 x 0.006 spans 0.042)
    assert judge([0.043], [0.006]) == [("low", "uncertain")]
    # spanning wet and dry: nothing
    assert judge([0.25], [0.12]) == [("unknown", "unknown")]
    assert shown("low", "uncertain") == "low (uncertain)" and shown("wet", "definite") == "wet"


def test_in_gross_slip_the_available_adhesion_tells_the_bound():
    # mu0 ambiguous (0.02 .. 0.4 at 2 sigma), but mu at the slip 0.05 +- 0.005: low adhesion where it runs
    assert judge([0.09], [0.07], [0.05], [0.005]) == [("low", "uncertain")]
    # the same mu0 with a high available adhesion: unknown
    assert judge([0.09], [0.07], [0.2], [0.01]) == [("unknown", "unknown")]


def test_an_inconsistent_filter_claims_nothing():
    assert judge([0.30, 0.30], [0.01, 0.01], inconsistent=[0.0, 1.0]) == [("wet", "definite"), ("unknown", "unknown")]


@pytest.fixture(scope="module")
def filt():
    rig = load_rig()
    return KalmanEstimator(rig, EstimatorSettings())


def _state_at(f, creepage, mu0=0.3, speed_rad_s=60.0):
    """A state of the compact filter at a creepage (roller at speed_rad_s)."""
    x = np.zeros(f.n)
    g = f.rig.geometry
    w_r = speed_rad_s
    v_r = w_r * g.roller_radius
    w_wheel = v_r * (1 + creepage / 2) / (1 - creepage / 2) / g.wheel_radius  # creepage = 2 (v_w - v_r) / (v_w + v_r)
    x[ix_w_m(f.form)] = w_wheel * g.gear_ratio
    x[ix_w_r(f.form)] = w_r
    x[f.state_names.index("log_mu0")] = math.log(mu0)
    x[f.state_names.index("logit_residual_ratio")] = math.log(0.35 / 0.65)
    return x


def test_the_model_term_follows_the_curve_log_slope(filt):
    f = filt
    fn, sc = f.fp[F_FN_STD], f.fp[F_SLOPE_STD]
    # near the origin the curve is linear (eta -> 1): mu0 is not told at all
    assert steps.model_variance(_state_at(f, 1e-4), f.fp, f.p) > 10.0 * fn**2
    # at the creep curve's peak (eta = 0) only the normal force counts: sigma_FN^2
    x = _state_at(f, 0.01)
    gammas = np.geomspace(1e-3, 0.2, 400)
    v = rolling_speed(x[ix_w_m(f.form)], x[ix_w_r(f.form)], f.p)
    forces = [creep_force_of(g, v, 0.3, 0.35, f.p) for g in gammas]
    peak = gammas[int(np.argmax(forces))]
    x = _state_at(f, peak)
    assert creepage_of(x[ix_w_m(f.form)], x[ix_w_r(f.form)], f.p) == pytest.approx(peak, rel=1e-6)
    assert steps.model_variance(x, f.fp, f.p) == pytest.approx(fn**2, rel=0.05)
    # at a creepage eta from the force's log-slope: (fn^2 + sc^2 eta^2) / (1 - eta)^2
    g0 = peak / 3
    eta = math.log(creep_force_of(g0 * 1.0001, v, 0.3, 0.35, f.p) / creep_force_of(g0, v, 0.3, 0.35, f.p)) / math.log(
        1.0001
    )
    expected = (fn**2 + (sc * eta) ** 2) / (1 - eta) ** 2
    assert steps.model_variance(_state_at(f, g0), f.fp, f.p) == pytest.approx(expected, rel=0.03)


def test_what_an_excitation_taught_is_forgotten_as_the_filter_forgets(filt):
    f = filt
    mon = steps.new_monitor(f.fp)
    excited, rest = _state_at(f, 0.01), _state_at(f, 1e-4)
    z = np.full(9, np.nan)
    soc = f.soc
    steps.watch(excited, f.P.copy(), z, soc, 0.0, 0, 0, 1e-3, f.fp, f.p, mon)
    taught = steps.model_variance(excited, f.fp, f.p)
    assert mon[steps.MON_MODEL] == pytest.approx(taught)
    for _ in range(1000):  # 1 s at rest
        steps.watch(rest, f.P.copy(), z, soc, 0.0, 0, 0, 1e-3, f.fp, f.p, mon)
    assert mon[steps.MON_MODEL] == pytest.approx(taught + f.fp[F_MEMORY_RATE] * 1.0, rel=1e-6)
    # a restart forgets at once
    steps.watch(rest, f.P.copy(), z, soc, 0.0, 0, 3, 1e-3, f.fp, f.p, mon)
    assert mon[steps.MON_MODEL] == pytest.approx(steps.model_variance(rest, f.fp, f.p))


def test_the_monitor_flags_innovations_beyond_their_band_with_hysteresis(filt):
    f = filt
    s = f.settings
    mon = steps.new_monitor(f.fp)
    P = f.P.copy()
    im = f.state_names.index("log_mu0")
    P[im, im] = 0.01  # learnt: well below its bound
    x = _state_at(f, 0.01)
    z = np.zeros(9)  # every channel measured
    m = int(np.sum(f.soc >= 0))
    flags = []
    # NIS per channel 1 for 1 s, then 3 (beyond nis_high) for 0.3 s, then 1 again
    for per_channel in [1.0] * 1000 + [3.0] * 300 + [1.0] * 1000:
        steps.watch(x, P, z, f.soc, per_channel * m, 0, 0, 1e-3, f.fp, f.p, mon)
        flags.append(mon[steps.MON_BAD])
    flags = np.array(flags)
    assert not flags[:1000].any() and flags[1299] == 1.0 and flags[-1] == 0.0
    # the flag rises when the exponential mean crosses nis_high: 1 + 2 (1 - e^(-t / window))
    t_on = (np.argmax(flags) - 1000 + 1) * 1e-3
    assert t_on == pytest.approx(-s.nis_window * math.log(1 - (s.nis_high - 1) / 2), abs=2e-3)
    # and while it stood, the variance of ln mu0 grew at the inflation rate
    on_s = flags.sum() * 1e-3
    assert P[im, im] - 0.01 == pytest.approx(s.inconsistent_inflation * on_s, rel=0.01)


def test_mu0_at_a_bound_is_inconsistent_only_where_the_data_tell_it_and_clears_a_window_after(filt):
    """At the top of its range with its prior's spread (near zero creepage the random walk goes
    there: the data tell nothing) the estimate is unknown, not inconsistent; told to +-10 % it is
    inconsistent, and a graze of the bound stands for nis_window after mu0 has left it."""
    f = filt
    s = f.settings
    im = f.state_names.index("log_mu0")
    z = np.zeros(9)
    m = int(np.sum(f.soc >= 0))
    at_top, below = _state_at(f, 0.01, mu0=s.mu0_max), _state_at(f, 0.01, mu0=0.9 * s.mu0_max)

    def run(x, P, seconds, mon):
        flags = []
        for _ in range(int(round(seconds / 1e-3))):
            steps.watch(x, P, z, f.soc, 1.0 * m, 0, 0, 1e-3, f.fp, f.p, mon)
            flags.append(mon[steps.MON_BAD])
        return np.array(flags)

    untold = f.P.copy()
    untold[im, im] = s.log_mu0_prior_std**2  # what the data left of the prior: all of it
    assert not run(at_top, untold, 1.0, steps.new_monitor(f.fp)).any()
    mon = steps.new_monitor(f.fp)
    told = f.P.copy()
    told[im, im] = 0.1**2
    on = run(at_top, told, 0.001, mon)
    # one sample at the bound, then off it with the innovations explained: the flag holds
    off = run(below, told, 2 * s.nis_window, mon)
    assert on[-1] == 1.0
    held = np.argmin(off) * 1e-3  # the flag's first sample down
    assert held == pytest.approx(s.nis_window, abs=2e-3)
    assert off[-1] == 0.0


def test_an_event_names_what_made_the_filter_inconsistent():
    """The consistency events say their cause: mu0 held at a bound gives its value and range,
    and not a NIS ratio 'above' a threshold it is below."""
    from adhesion.estimators.online import OnlineEstimator
    from adhesion.estimators.steps import N_OUT, O_INCONSISTENT, O_MU0, O_NIS_WINDOW

    on = OnlineEstimator(load_rig(), EstimatorSettings())
    out = np.zeros((4, N_OUT))
    out[:, O_MU0], out[:, O_NIS_WINDOW] = 1.2, 0.7
    out[1:3, O_INCONSISTENT] = 1.0
    on._watch_consistency(np.array([0.0, 1.0, 2.0, 3.0]), out, (0, -1, 0, True, False))
    events = on.pop_events()
    assert [(e.t, e.event) for e in events] == [(1.0, "model_inconsistent"), (3.0, "model_consistent")]
    assert "held at a bound of its range [0.005, 1.2]" in events[0].detail and "above" not in events[0].detail
    out[1:3, O_NIS_WINDOW] = 2.5
    on._watch_consistency(np.array([4.0, 5.0, 6.0, 7.0]), out, (0, -1, 0, True, False))
    assert "NIS per channel 2.50 over 0.2 s (above 1.6)" in on.pop_events()[0].detail


def test_a_hot_rotor_is_learnt_under_load_and_held_at_rest():
    """The rotor resistance 30 % above the rig file's (a hot motor), ch5 base case 3: once the
    motor carries torque the filter's R_r factor comes to the plant's within its 2 sigma; at rest
    (the unloaded case 0 at its first steady speed, before its speed step) it is not corrected
    and keeps its prior."""
    from adhesion.calibration import MismatchCase
    from adhesion.estimators.model import C_LOG_RR
    from adhesion.estimators.online import OnlineEstimator
    from adhesion.simulate import simulate

    for case_no, duration, expect_learnt in ((3, 10.0, True), (0, 4.5, False)):
        sc = MismatchCase("", "", "ch5_base", {"load": {"case": case_no}, "duration": duration,
                                               "plant": {"rotor_resistance_factor": 1.3}}).load()  # fmt: skip
        rec = simulate(sc)
        online = OnlineEstimator(sc.rig, EstimatorSettings())
        n = int(0.01 * rec.rate)
        for k in range(0, len(rec), n):
            online.process({c: v[k : k + n] for c, v in rec.columns.items() if not c.startswith("true_")})
        factor = math.exp(online.filter.x[C_LOG_RR])
        sd = math.sqrt(online.filter.P[C_LOG_RR, C_LOG_RR])
        if expect_learnt:
            assert abs(math.log(factor / 1.3)) <= 2 * sd and sd < 0.05, (factor, sd)
        else:
            assert factor == pytest.approx(1.0, abs=0.02) and sd > 0.1, (factor, sd)
