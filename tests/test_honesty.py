"""What the estimate claims (issue 13): the certainty of a condition word, the curve's log-slope
behind the model term of mu0_std, the memory of an excitation and the consistency monitor."""

import math

import numpy as np
import pytest

from adhesion.detect import ConditionClassifier, shown
from adhesion.estimators import EstimatorSettings, steps
from adhesion.estimators.filters import KalmanEstimator
from adhesion.estimators.model import (
    F_DETUNED_STD,
    F_FN_STD,
    F_MEMORY_RATE,
    F_MU_WALK,
    F_SLOPE_STD,
    F_TORQUE_STD,
    N_CH,
    ix_mu0,
    ix_w_m,
    ix_w_r,
)
from adhesion.params import load_rig
from adhesion.plant import P_FN, creep_force_of, creepage_of, rolling_speed

NO_SPLIT = np.array([0.0, 0.0, np.nan, np.nan])  # no currents' share of the NIS: every channel in the speeds' group


def judge(low, high, inconsistent=None):
    words, cert = ConditionClassifier().judge(np.asarray(low, float), np.asarray(high, float), inconsistent)
    return list(zip(words, cert, strict=True))


def test_the_word_says_what_the_interval_excludes():
    # the whole interval in one band: that band, definite
    assert judge([0.22], [0.40]) == [("wet", "definite")]
    assert judge([0.045], [0.11]) == [("low", "definite")]
    # across a threshold: the range of bands it admits, which excludes the rest
    assert judge([0.02], [0.11]) == [("low_or_very_low", "uncertain")]
    assert judge([0.14], [0.49]) == [("at_least_wet", "uncertain")]
    assert judge([0.10], [0.20]) == [("wet_or_low", "uncertain")]
    assert judge([0.03], [0.30]) == [("at_most_wet", "uncertain")]
    # a lower bound alone (the adhesion in use): one-sided words, never a band it cannot prove
    assert judge([0.2], [np.nan]) == [("at_least_wet", "uncertain")]
    assert judge([0.45], [np.nan]) == [("dry", "definite")]
    assert judge([0.05], [np.inf]) == [("at_least_low", "uncertain")]
    # nothing excluded, or no measurement: unknown
    assert judge([0.01], [np.nan]) == [("unknown", "unknown")]
    assert judge([np.nan], [np.nan]) == [("unknown", "unknown")]
    assert shown("at_least_wet") == "wet or dry" and shown("wet") == "wet"


def test_an_inconsistent_filter_claims_only_what_the_force_in_use_proves():
    """Where the model does not explain the data its interval proves nothing, but the force in
    use still bounds mu0 below: the word says what that bound excludes, never a band from above."""
    assert judge([0.25, 0.25], [0.35, 0.35], inconsistent=[0.0, 1.0]) == [
        ("wet", "definite"),
        ("at_least_wet", "uncertain"),
    ]
    assert judge([0.0], [0.35], inconsistent=[1.0]) == [("unknown", "unknown")]  # nothing in use


def test_an_inconsistent_row_publishes_the_bound_of_use_alone(filt):
    """write_output of an inconsistent filter: the low end is mu_used - 2 sigma (the contact's
    fact), at its least over the monitor's last window or two (the force's estimate errs with
    the model), the high end null, whatever the model's own interval said."""
    f = filt
    x = _state_at(f, 0.002)  # little force in use
    mon = steps.new_monitor(f.fp)
    row = np.zeros(steps.N_OUT)
    steps.write_output(row, x, f.P, 1.0, 0, 0, f.p, f.fp, np.zeros(steps.N_OUT), mon)
    assert np.isfinite(row[steps.O_MU0_HIGH]) or row[steps.O_MU0_LOW] > 0.0  # consistent: the model's interval
    mon[steps.MON_BAD] = 1.0
    steps.write_output(row, x, f.P, 1.0, 0, 0, f.p, f.fp, np.zeros(steps.N_OUT), mon)
    used, used_std = row[steps.O_MU_USED], row[steps.O_MU_USED_STD]
    bound = max(used - 2.0 * used_std, 0.0)
    assert used > 0.02 and row[steps.O_MU0_LOW] == pytest.approx(bound)
    assert math.isnan(row[steps.O_MU0_HIGH]) and row[steps.O_INCONSISTENT] == 1.0
    # a force that swings: at a higher creepage the bound of use rises, the published one does not
    higher = _state_at(f, 0.03)
    steps.write_output(row, higher, f.P, 1.0, 0, 0, f.p, f.fp, np.zeros(steps.N_OUT), mon)
    assert row[steps.O_MU_USED] - 2.0 * row[steps.O_MU_USED_STD] > bound + 0.01
    assert row[steps.O_MU0_LOW] == pytest.approx(bound)
    # two windows on, only what the force proved since counts
    z = np.zeros(9)
    for _ in range(int(2.5 * f.settings.nis_window / 1e-3)):
        steps.watch(higher, f.P.copy(), z, f.soc, 1.0, 0, 0, 1e-3, f.fp, f.p, mon, NO_SPLIT)
    mon[steps.MON_BAD] = 1.0
    steps.write_output(row, higher, f.P, 1.0, 0, 0, f.p, f.fp, np.zeros(steps.N_OUT), mon)
    assert row[steps.O_MU0_LOW] == pytest.approx(row[steps.O_MU_USED] - 2.0 * row[steps.O_MU_USED_STD])


def test_the_tested_friction_is_the_last_narrow_interval_with_its_time():
    clf = ConditionClassifier()
    low = np.array([0.05, 0.20, 0.21, 0.10, 0.10])
    high = np.array([np.nan, 0.35, 0.30, np.nan, np.nan])  # tested at 1 s and 2 s, then at rest
    _, _, tested = clf.judge_codes(low, high, None, np.arange(5.0))
    assert np.isnan(tested[0]).all()
    assert tested[1].tolist() == [0.20, 0.35, 1.0]
    assert tested[4].tolist() == [0.21, 0.30, 2.0]  # kept with its time after the excitation
    # and across batches
    _, _, later = clf.judge_codes(np.array([0.1]), np.array([np.nan]), None, np.array([9.0]))
    assert later[0].tolist() == [0.21, 0.30, 2.0]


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
    fn, sc, st = f.fp[F_FN_STD], f.fp[F_SLOPE_STD], f.fp[F_TORQUE_STD]
    # near the origin the curve is linear (eta -> 1): mu0 is not told at all
    assert steps.model_variance(_state_at(f, 1e-4), f.fp, f.p, f.fp[F_TORQUE_STD]) > 10.0 * fn**2
    # at the creep curve's peak (eta = 0) the normal force and the torque scale count: fn^2 + st^2
    x = _state_at(f, 0.01)
    gammas = np.geomspace(1e-3, 0.2, 400)
    v = rolling_speed(x[ix_w_m(f.form)], x[ix_w_r(f.form)], f.p)
    forces = [creep_force_of(g, v, 0.3, 0.35, f.p) for g in gammas]
    peak = gammas[int(np.argmax(forces))]
    x = _state_at(f, peak)
    assert creepage_of(x[ix_w_m(f.form)], x[ix_w_r(f.form)], f.p) == pytest.approx(peak, rel=1e-6)
    assert steps.model_variance(x, f.fp, f.p, f.fp[F_TORQUE_STD]) == pytest.approx(fn**2 + st**2, rel=0.05)
    # at a creepage, eta from the force's log-slope: fn^2 + (st^2 + sc^2 eta^2) / (1 - eta)^2
    g0 = peak / 3
    eta = math.log(creep_force_of(g0 * 1.0001, v, 0.3, 0.35, f.p) / creep_force_of(g0, v, 0.3, 0.35, f.p)) / math.log(
        1.0001
    )
    expected = fn**2 + (st**2 + (sc * eta) ** 2) / (1 - eta) ** 2
    assert steps.model_variance(_state_at(f, g0), f.fp, f.p, f.fp[F_TORQUE_STD]) == pytest.approx(expected, rel=0.03)


def _mu0_explaining(force, gamma, v, p, guess=0.3):
    """The mu0 whose curve gives ``force`` at ``gamma`` (bisection in ln mu0, D 0.35)."""
    lo, hi = math.log(1e-3), math.log(5.0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if creep_force_of(gamma, v, math.exp(mid), 0.35, p) < force:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


@pytest.mark.parametrize("share", [0.3, 0.6, 0.9])
def test_a_normal_force_error_moves_ln_mu0_by_itself_and_a_torque_error_by_it_over_one_minus_eta(filt, share):
    """Perturb the curve: the ln mu0 that explains the same force with F_N 10 % off moves by 0.1
    at every point of the curve (F_N and mu0 enter as a product, the slope given); with the
    force e off (the torque scale) it moves by e / (1 - eta)."""
    f = filt
    x = _state_at(f, 0.001)
    v = rolling_speed(x[ix_w_m(f.form)], x[ix_w_r(f.form)], f.p)
    gammas = np.geomspace(1e-4, 0.2, 600)
    forces = np.array([creep_force_of(g, v, 0.3, 0.35, f.p) for g in gammas])
    gamma = float(gammas[np.argmin(np.abs(forces - share * forces.max()))])  # below the peak
    force = creep_force_of(gamma, v, 0.3, 0.35, f.p)
    eta = math.log(creep_force_of(gamma * 1.0001, v, 0.3, 0.35, f.p) / force) / math.log(1.0001)
    p = f.p.copy()
    p[P_FN] *= 1.1  # the slope (the creep stiffness, P_STIFF) given
    moved = math.log(_mu0_explaining(force, gamma, v, p) / 0.3)
    assert abs(moved) == pytest.approx(math.log(1.1), rel=0.05)
    # to first order (a small error; the identity above holds for any)
    torque = math.log(_mu0_explaining(1.005 * force, gamma, v, f.p) / 0.3)
    assert torque == pytest.approx(math.log(1.005) / (1 - eta), rel=0.1)


def test_the_interval_of_a_contact_not_told_widens_at_the_untold_rate(filt):
    """A test of the contact proves mu0 for as long as the friction stays: once no update takes
    what the random walk adds (the contact not worked), the published variance of ln mu0 grows
    by untold_log_mu0_rate per second beyond the filter's own, and the first update that tells
    mu0 again stops that clock at once."""
    f = filt
    mon = steps.new_monitor(f.fp)
    im = ix_mu0(f.form)
    excited, rest = _state_at(f, 0.01), _state_at(f, 1e-4)
    z = np.full(9, np.nan)
    P = f.P.copy()
    P[im, im] = 0.01
    dt = 1e-3
    for _ in range(100):  # the data tell: each update takes what the walk adds
        steps.watch(excited, P.copy(), z, f.soc, 0.0, 0, 0, dt, f.fp, f.p, mon, NO_SPLIT)
    assert mon[steps.MON_UNTOLD] == 0.0
    taught = mon[steps.MON_MODEL]
    walk = f.fp[F_MU_WALK]
    assert walk == pytest.approx(EstimatorSettings().log_mu0_rate)
    for _ in range(1000):  # 1 s of the walk alone: the updates take nothing
        P[im, im] += walk * dt
        steps.watch(rest, P, z, f.soc, 0.0, 0, 0, dt, f.fp, f.p, mon, NO_SPLIT)
    rate = EstimatorSettings().untold_log_mu0_rate
    assert mon[steps.MON_UNTOLD] == pytest.approx(1.0)
    assert steps.untold_variance(f.fp, mon) == pytest.approx(rate * 1.0)
    row = np.full(steps.N_OUT, np.nan)
    steps.write_output(row, rest, P, 0.0, 0, 0, f.p, f.fp, np.empty(steps.N_OUT), mon)
    own = P[im, im]
    assert row[steps.O_LOG_MU0_STD] ** 2 == pytest.approx(own + taught + rate, rel=1e-3)
    assert own == pytest.approx(0.01 + walk, rel=1e-6)  # the filter's own grew by its walk only
    mon[steps.MON_QUIET] = 1.0  # (the windows held as set here: the flag stays)
    mon[steps.MON_NIS], mon[steps.MON_BAD] = 10.0, 1.0  # inconsistent: P inflated, the clock held
    for _ in range(100):
        P[im, im] += 10 * walk * dt
        steps.watch(rest, P, z, f.soc, 0.0, 0, 0, dt, f.fp, f.p, mon, NO_SPLIT)
    assert mon[steps.MON_UNTOLD] == pytest.approx(1.0)
    mon[steps.MON_NIS], mon[steps.MON_BAD] = 1.0, 0.0
    steps.watch(rest, P.copy(), z, f.soc, 0.0, 0, 0, dt, f.fp, f.p, mon, NO_SPLIT)  # told again
    assert mon[steps.MON_UNTOLD] == 0.0 and steps.untold_variance(f.fp, mon) == 0.0


def test_what_an_excitation_taught_is_held_and_not_forgotten_twice(filt):
    f = filt
    mon = steps.new_monitor(f.fp)
    excited, rest = _state_at(f, 0.01), _state_at(f, 1e-4)
    z = np.full(9, np.nan)
    soc = f.soc
    steps.watch(excited, f.P.copy(), z, soc, 0.0, 0, 0, 1e-3, f.fp, f.p, mon, NO_SPLIT)
    taught = steps.model_variance(excited, f.fp, f.p, f.fp[F_TORQUE_STD])
    assert mon[steps.MON_MODEL] == pytest.approx(taught)
    for _ in range(1000):  # 1 s at rest
        steps.watch(rest, f.P.copy(), z, soc, 0.0, 0, 0, 1e-3, f.fp, f.p, mon, NO_SPLIT)
    # held: the filter's own variance grows by its random walk meanwhile, and the two are summed
    assert f.fp[F_MEMORY_RATE] == 0.0
    assert mon[steps.MON_MODEL] == pytest.approx(taught, rel=1e-9)
    # a restart forgets at once
    steps.watch(rest, f.P.copy(), z, soc, 0.0, 0, 3, 1e-3, f.fp, f.p, mon, NO_SPLIT)
    assert mon[steps.MON_MODEL] == pytest.approx(steps.model_variance(rest, f.fp, f.p, f.fp[F_TORQUE_STD]))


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
        steps.watch(x, P, z, f.soc, per_channel * m, 0, 0, 1e-3, f.fp, f.p, mon, NO_SPLIT)
        flags.append(mon[steps.MON_BAD])
    flags = np.array(flags)
    assert not flags[:1000].any() and flags[1299] == 1.0 and flags[-1] == 0.0
    # the flag rises when the exponential mean crosses nis_high: 1 + 2 (1 - e^(-t / window))
    t_on = (np.argmax(flags) - 1000 + 1) * 1e-3
    assert t_on == pytest.approx(-s.nis_window * math.log(1 - (s.nis_high - 1) / 2), abs=2e-3)
    # and while it stood, the variance of ln mu0 grew at the inflation rate
    on_s = flags.sum() * 1e-3
    assert P[im, im] - 0.01 == pytest.approx(s.inconsistent_inflation * on_s, rel=0.01)


def test_a_misfit_of_the_currents_widens_the_torque_term_and_a_misfit_of_the_speeds_says_unknown(filt):
    """The monitor's two groups. A current error that stands still in the rotor flux's frame
    (another motor's parameters: per channel 3 in the innovations' variance, beyond nis_high - 1)
    with the speeds' NIS 1 is a detuned drive, whose torque is trusted to detuned_torque_rel_std
    (the model term and the adhesion in use widen by it, the model stays consistent). A white
    excess of the same NIS (the inverter's updates between slow samples) is neither detuned nor
    inconsistent. The speeds' NIS 3 with the currents' 1 is an inconsistent model. With the
    groups not split, a misfit of the currents alone is inconsistent."""
    f = filt
    s = f.settings
    P = f.P.copy()
    im = f.state_names.index("log_mu0")
    P[im, im] = 0.01
    x = _state_at(f, 0.01)
    z = np.zeros(9)
    m = int(np.sum(f.soc >= 0))
    m_e = 2  # i_alpha, i_beta
    x[2], x[3] = 0.8, 0.3  # the rotor flux [Wb]: the frame a motor model's error stands still in
    flux = math.atan2(x[3], x[2])
    rng = np.random.default_rng(3)

    def standing(d, q):  # a whitened innovation (d, q) in the flux's frame, in alpha-beta
        return np.array([d * math.cos(flux) - q * math.sin(flux), d * math.sin(flux) + q * math.cos(flux)])

    def run(current, per_speed, fp, seconds=0.5):
        mon = steps.new_monitor(fp)
        for _ in range(int(seconds / 1e-3)):
            w = current()
            nis_e = float(w @ w)
            steps.watch(x, P.copy(), z, f.soc, nis_e + per_speed * (m - m_e), 0, 0, 1e-3, fp, f.p, mon,
                        np.array([nis_e, float(m_e), w[0], w[1]]))  # fmt: skip
        return mon

    biased = lambda: standing(math.sqrt(3.0), math.sqrt(3.0)) + 0.5 * rng.standard_normal(2)  # noqa: E731
    detuned = run(biased, 1.0, f.fp)
    assert detuned[steps.MON_DETUNED] == 1.0 and detuned[steps.MON_BAD] == 0.0
    wide = steps.torque_std_of(f.fp, detuned)
    assert wide == s.detuned_torque_rel_std > s.torque_scale_rel_std
    assert detuned[steps.MON_MODEL] == pytest.approx(steps.model_variance(x, f.fp, f.p, wide))
    assert detuned[steps.MON_MODEL] > steps.model_variance(x, f.fp, f.p, s.torque_scale_rel_std)
    row = np.zeros(steps.N_OUT)
    row[steps.O_CREEP_FORCE] = 0.2 * f.p[P_FN]
    steps.write_interval(row, x, f.fp, f.p, 0.01, wide)
    assert row[steps.O_MU_USED_STD] == pytest.approx(0.2 * math.hypot(wide, s.normal_force_rel_std))
    white = run(lambda: math.sqrt(3.0) * rng.standard_normal(2), 1.0, f.fp)
    assert white[steps.MON_NIS_E] > s.nis_high  # the currents' NIS is high, and their misfit white
    assert white[steps.MON_DETUNED] == 0.0 and white[steps.MON_BAD] == 0.0
    assert steps.torque_std_of(f.fp, white) == s.torque_scale_rel_std
    speeds = run(lambda: rng.standard_normal(2), 3.0, f.fp)
    assert speeds[steps.MON_BAD] == 1.0 and speeds[steps.MON_DETUNED] == 0.0
    one_group = f.fp.copy()
    one_group[F_DETUNED_STD] = 0.0
    assert run(biased, 1.0, one_group)[steps.MON_BAD] == 1.0  # (6.5 + 1 * (m - 2)) / m > nis_high


def test_the_update_whitens_the_currents_first_so_their_share_is_their_own_nis():
    """linear_update's uw.groups: the currents' share of the NIS equals the NIS of the currents
    alone (their innovations against their own block of S), whatever the other channels say."""
    est = KalmanEstimator(load_rig(), EstimatorSettings(measurements="z1"))
    est.initialise(np.array([1.0, -0.5, 100.0, np.nan, np.nan, 30.0, np.nan, 0.0]))
    x0, P0 = est.x.copy(), est.P.copy()
    z = x0[np.maximum(est.soc, 0)] + np.array([0.3, -0.2, 0.5, 0, 0, -0.4, 0, 0.01])
    z[est.soc < 0] = np.nan
    r = np.full(N_CH, 0.01)
    nis, _ = est.update(z, r)
    share, count, w_a, w_b = est.uw.groups
    rows = [est.soc[0], est.soc[1]]
    y = z[:2] - x0[rows]
    S = P0[np.ix_(rows, rows)] + np.diag(r[:2])
    assert count == 2.0
    assert share == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-9)
    assert w_a**2 + w_b**2 == pytest.approx(share, rel=1e-9)  # the whitened currents, alpha then beta
    assert w_a == pytest.approx(y[0] / math.sqrt(S[0, 0]), rel=1e-9)
    assert nis > share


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
            steps.watch(x, P, z, f.soc, 1.0 * m, 0, 0, 1e-3, f.fp, f.p, mon, NO_SPLIT)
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
        sc = MismatchCase(
            "",
            "",
            "ch5_base",
            {"load": {"case": case_no}, "duration": duration, "plant": {"rotor_resistance_factor": 1.3}},
        ).load()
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
