"""The slip episode's fit (adhesion.estimators.episode): Figure 5-5 online. A sweep of slip
velocity tells D and B apart, and with them mu0; one slip velocity does not; a friction that
changes within the episode is not held against the new one; live and replay agree."""

import math

import numpy as np
import pytest

from adhesion.contact import friction_coefficient
from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.estimators.episode import episode_parameters, narrow_by_episode, new_episode_state
from adhesion.estimators.online import OnlineEstimator
from adhesion.estimators.steps import (
    N_OUT,
    O_CREEPAGE,
    O_LOG_MU0_STD,
    O_MU,
    O_MU0_HIGH,
    O_MU0_LOW,
    O_MU_STD,
    O_OMEGA_MOTOR,
    O_OMEGA_ROLLER,
)
from adhesion.params import load_rig
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate

RIG = load_rig()
SETTINGS = EstimatorSettings()
ROLLER = 2.0  # m/s, the roller's surface


def slipping_rows(t, w, mu0, d, b, rng, noise=0.005):
    """Filter output rows of a wheel slipping at w [m/s] on a roller at ROLLER m/s: the friction
    mu(w) as a filter that knows it to ``noise`` (in ln) would say, its own interval of mu0 open
    above and bounded below by mu (the adhesion in use)."""
    g = RIG.geometry
    out = np.full((t.size, N_OUT), np.nan)
    mu = friction_coefficient(mu0, d, b, w) * np.exp(noise * rng.standard_normal(t.size))
    out[:, O_MU] = mu
    out[:, O_MU_STD] = 0.5 * mu * (math.exp(2 * 0.06) - 1)  # 6 % in ln: the normal force, the torque
    out[:, O_OMEGA_ROLLER] = ROLLER / g.roller_radius
    out[:, O_OMEGA_MOTOR] = (ROLLER + w) / (g.wheel_radius / g.gear_ratio)
    out[:, O_CREEPAGE] = w / (ROLLER + 0.5 * w)
    out[:, O_MU0_LOW] = mu
    out[:, O_MU0_HIGH] = np.nan
    return out


def programme(pieces, rate=1000.0, seed=5):
    """(t, rows) of consecutive pieces (duration s, slip velocity m/s, mu0, D, B)."""
    rng = np.random.default_rng(seed)
    ts, rows, start = [], [], 0.0
    for duration, w, mu0, d, b in pieces:
        t = start + np.arange(int(duration * rate)) / rate
        ts.append(t)
        rows.append(slipping_rows(t, w, mu0, d, b, rng))
        start = t[-1] + 1 / rate
    return np.concatenate(ts), np.vstack(rows)


def narrowed(t, out, chunk=None):
    out = out.copy()
    es, ep = new_episode_state(), episode_parameters(SETTINGS, RIG)
    step = chunk or len(t)
    for a in range(0, len(t), step):
        narrow_by_episode(out[a : a + step], np.ascontiguousarray(t[a : a + step]), es, ep)
    return out


def width(out, t, at):
    k = int(np.searchsorted(t, at))
    return math.log(out[k, O_MU0_HIGH] / out[k, O_MU0_LOW]), out[k, O_MU0_LOW], out[k, O_MU0_HIGH]


def test_a_sweep_of_slip_velocity_tells_mu0_apart_from_the_shape():
    b = RIG.creep.friction_decay
    t, out = programme([(2.0, 1.4, 0.08, 0.2, b), (2.0, 2.6, 0.08, 0.2, b)])
    res = narrowed(t, out)
    one, lo1, hi1 = width(res, t, 1.9)
    two, lo2, hi2 = width(res, t, 3.9)
    assert lo1 <= 0.08 <= hi1 and lo2 <= 0.08 <= hi2
    # at one slip velocity the upper end is mu(w) over the least shape factor (D 0.1, B x 2) and
    # 2 sigma of the errors every point shares (hypot(0.1, 0.05) in ln, and the bin's floor);
    # the lower end, mu(w) itself: mu0 >= mu(w) is a fact. The sweep takes most of the spread away
    mu_w = friction_coefficient(0.08, 0.2, b, 1.4)
    least = math.log(0.9 * math.exp(-2 * b * 1.4) + 0.1)
    common = 2 * math.hypot(SETTINGS.normal_force_rel_std, SETTINGS.torque_scale_rel_std, 0.02)
    assert math.log(hi1 / mu_w) == pytest.approx(-least + common, abs=0.02)
    assert lo1 == pytest.approx(mu_w, rel=0.02)
    assert two < one - 0.3
    assert two >= 2 * common - 0.01  # what every point shares is never fitted away
    assert np.allclose(res[:, O_LOG_MU0_STD][t > 0.1], 0.25 * np.log(res[:, O_MU0_HIGH] / res[:, O_MU0_LOW])[t > 0.1])
    # the same however the rows come in batches
    np.testing.assert_array_equal(narrowed(t, out, chunk=37), res)


def test_a_friction_that_changes_within_the_episode_is_not_held_against_it():
    b = RIG.creep.friction_decay
    t, out = programme([(2.0, 1.4, 0.08, 0.2, b), (2.0, 2.6, 0.08, 0.2, b), (2.0, 1.4, 0.04, 0.2, b)])
    res = narrowed(t, out)
    _, low, high = width(res, t, 5.9)
    assert low <= 0.04 <= high


def test_the_filter_own_interval_is_only_narrowed():
    b = RIG.creep.friction_decay
    t, out = programme([(2.0, 1.4, 0.08, 0.2, b), (2.0, 2.6, 0.08, 0.2, b)])
    out[:, O_MU0_HIGH] = 0.085  # a filter that already knows more above
    res = narrowed(t, out)
    assert np.all(res[:, O_MU0_HIGH] <= 0.085) and np.all(res[:, O_MU0_LOW] >= out[:, O_MU0_LOW])


def test_live_and_replay_narrow_alike():
    sc = load_scenario(
        "ch5_water",
        {"load": {"case": 4}, "duration": 8.0, "plant": {"residual_ratio_factor": 0.5, "friction_decay": 0.8}},
    )
    rec = simulate(sc)
    est, _ = estimate_recording(rec, sc.rig, SETTINGS)
    online = OnlineEstimator(sc.rig, SETTINGS)
    n = int(0.01 * rec.rate)
    samples = {c: v for c, v in rec.columns.items() if not c.startswith("true_")}
    rows = np.vstack([online.process({c: v[k : k + n] for c, v in samples.items()}) for k in range(0, len(rec), n)])
    t = np.asarray(rec["t"], float)
    late = t > 6.0
    np.testing.assert_allclose(rows[late, O_MU0_LOW], np.asarray(est["mu0_low"])[late], rtol=1e-9)
    np.testing.assert_allclose(rows[late, O_MU0_HIGH], np.asarray(est["mu0_high"])[late], rtol=1e-9)
    # after the speed step the fit holds the truth in an interval much narrower than at one speed
    k = int(np.searchsorted(t, 7.9))
    assert est["mu0_low"][k] <= rec["true_mu0"][k] <= est["mu0_high"][k]
    assert math.log(est["mu0_high"][k] / est["mu0_low"][k]) < 0.8
