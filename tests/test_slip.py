"""The drive's slip loop (adhesion.slip): its numba step against the plain one, the roller
tracker against a closed form, the regulator's bounds, and fail safe on lost signals."""

import math

import numpy as np
import pytest

from adhesion.params import ParameterError, load_rig
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from adhesion.slip import (
    SS_ACTIVE,
    SS_LIMIT,
    SS_SPEED,
    SlipLoopSettings,
    loop_parameters,
    measured_creepage,
    new_state,
    safe_torque_limit,
    slip_loop_step,
)

RIG = load_rig()
DT = 1e-4  # s, the rig's 10 kHz
PPR = RIG.sensors.encoder_pulses_per_rev
WHEEL_PER_MOTOR = RIG.geometry.wheel_radius / RIG.geometry.gear_ratio  # m of wheel surface per rad of motor
R_ROLLER = RIG.geometry.roller_radius


def signals(n, accel=5.0, w0=5.0, slip_from=None, slip_rate=0.0):
    """Roller counts and motor speed of a roller accelerating at accel [rad/s^2] from w0, the
    wheel rolling on it, and from sample slip_from its surface pulling ahead at slip_rate [m/s^2]."""
    t = np.arange(n) * DT
    w_r = w0 + accel * t
    angle = w0 * t + 0.5 * accel * t**2 + 0.3
    slip = np.zeros(n) if slip_from is None else np.maximum(0.0, t - slip_from * DT) * slip_rate
    w_m = (R_ROLLER * w_r + slip) / WHEEL_PER_MOTOR
    return np.floor(angle * PPR / (2 * math.pi)), w_m, w_r


def run(step, counts, w_m, setpoint=0.02, ceiling=8.0, torque=6.0, settings=None):
    ss, sp = new_state(), loop_parameters(RIG, settings or SlipLoopSettings(), 0.5)
    out, speed = np.empty(len(counts)), np.empty(len(counts))
    for k in range(len(counts)):
        out[k] = step(ss, sp, counts[k], w_m[k], torque, setpoint, ceiling, DT)
        speed[k] = ss[SS_SPEED]
    return out, speed, ss, sp


def test_the_compiled_step_matches_the_plain_one():
    counts, w_m, _ = signals(6000, slip_from=2000, slip_rate=8.0)
    compiled = run(slip_loop_step, counts, w_m)
    plain = run(slip_loop_step.py_func, counts, w_m)
    np.testing.assert_allclose(compiled[0], plain[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(compiled[1], plain[1], rtol=0, atol=1e-12)
    assert compiled[0].min() < 6.0  # the slip burst was cut: the comparison covers the cutting branch


def test_the_tracker_is_unbiased_on_a_steady_ramp():
    counts, w_m, w_r = signals(20000, accel=8.0)  # 2 s
    limit, speed, _, _ = run(slip_loop_step, counts, w_m)
    late = slice(10000, None)
    # a type-3 tracker: no lag on a constant acceleration, the pulse quantisation filtered out
    assert abs(np.mean(speed[late] - w_r[late])) < 0.005  # rad/s
    assert np.std(speed[late] - w_r[late]) < 0.02
    assert np.all(limit == 8.0)  # no slip, no cut: the ceiling holds


def test_a_slip_is_cut_and_the_limit_comes_back_no_faster_than_the_recovery():
    counts, w_m, _ = signals(8000, slip_from=3000, slip_rate=5.0)
    s = SlipLoopSettings()
    limit, _, ss, sp = run(slip_loop_step, counts, w_m, torque=6.0, settings=s)
    assert limit[2999] == 8.0 and limit[-1] < 2.0  # a growing slip drives the limit down
    counts, w_m, _ = signals(3000)
    ss2, sp2 = new_state(), loop_parameters(RIG, s, 0.5)
    out = [slip_loop_step(ss2, sp2, counts[0], w_m[0], 0.0, 0.02, 8.0, DT)]
    ss2[SS_LIMIT] = 1.0  # from low down, with no slip, it rises at most at the recovery rate
    ss2[SS_ACTIVE] = 1.0
    for k in range(1, 3000):
        out.append(slip_loop_step(ss2, sp2, counts[k], w_m[k], 1.0, 0.02, 8.0, DT))
    rises = np.diff(out[1:])
    assert rises.max() <= s.recovery * DT * (1 + 1e-9) and out[-1] > 1.0


def test_lost_speed_signals_give_the_safe_limit_and_the_loop_starts_afresh():
    ss, sp = new_state(), loop_parameters(RIG, SlipLoopSettings(), 0.5)
    assert slip_loop_step(ss, sp, 100.0, 30.0, 2.0, 0.02, 8.0, DT) == 8.0
    assert slip_loop_step(ss, sp, 101.0, math.nan, 2.0, 0.02, 8.0, DT) == 0.5
    assert slip_loop_step(ss, sp, math.inf, 30.0, 2.0, 0.02, 8.0, DT) == 0.5
    assert slip_loop_step(ss, sp, 101.0, 30.0, 2.0, math.nan, 8.0, DT) == 0.5
    assert math.isnan(measured_creepage(ss, sp))  # started afresh on the next good sample
    assert slip_loop_step(ss, sp, 102.0, 30.0, 2.0, 0.02, 0.3, DT) == 0.3  # the ceiling bounds it


def test_the_safe_limit_is_the_peak_torque_of_the_safe_friction():
    from adhesion.plant import creep_optimum, plant_parameters

    _, f = creep_optimum(1.0, 0.03, 0.35, plant_parameters(RIG))
    assert safe_torque_limit(RIG) == pytest.approx(2 * 0.1 / 3 * f) and 0.3 < safe_torque_limit(RIG) < 0.7


def test_settings_are_checked_by_key_and_set_points_held_in_bounds():
    with pytest.raises(ParameterError, match="slip_loop.fallback_creepage"):
        SlipLoopSettings(fallback_creepage=0.0)
    with pytest.raises(ValueError, match="min_setpoint"):
        SlipLoopSettings(min_setpoint=0.1, max_setpoint=0.05)
    s = SlipLoopSettings()
    assert s.clip_setpoint(None) == s.clip_setpoint(math.nan) == s.fallback_creepage
    assert s.clip_setpoint(0.5) == s.max_setpoint and s.clip_setpoint(1e-6) == s.min_setpoint


def test_the_simulator_holds_the_oil_patch_with_the_loop_and_not_without():
    sc = load_scenario("oil_patch", {"duration": 6.5})
    peaks = {}
    for setpoint in (None, 0.02):
        sim = Simulator(sc)
        parts = []
        while not sim.done:
            parts.append(sim.step(1000, creepage_setpoint=setpoint))
        gamma = np.concatenate([p["true_creepage"] for p in parts])
        limit = np.concatenate([p["torque_limit"] for p in parts])
        peaks[setpoint] = float(np.max(np.abs(gamma)))
        if setpoint is None:
            assert np.all(np.isinf(limit))
        else:
            assert np.all(np.isfinite(limit)) and limit.min() < 3.0  # the loop cut the torque on the oil
    assert peaks[None] > 0.1 and peaks[0.02] < 0.05
    with pytest.raises(ValueError, match="creepage_setpoint"):
        Simulator(sc).step(10, creepage_setpoint=0.0)
