"""Per-axle re-adhesion on the vehicle (adhesion.vehicle_control): the traction it gains on a
film that every axle slips on, and its fail-safe limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adhesion.vehicle import load_vehicle
from adhesion.vehicle_control import AxleLimiter, AxleLimiterSettings, compare_vehicle_control
from adhesion.vehicle_sim import axle_column, load_vehicle_scenario


def test_the_limiter_keeps_every_axle_near_the_peak_and_gains_traction():
    sc = load_vehicle_scenario("vehicle_all_axles_slip", {"duration": 25.0})
    runs, metrics, (header, rows) = compare_vehicle_control(sc)
    without, with_ = metrics["without"], metrics["with"]
    assert without["axle_time_in_slip_s"] > 40.0  # four axles spinning most of the film
    assert with_["axle_time_in_slip_s"] < 0.5
    assert with_["peak_creepage_percent"] < 5.0
    # the adhesion past the peak falls with the slip velocity: held near the peak, the axles pull more
    assert with_["traction_impulse_on_films_kNs"] > 1.3 * without["traction_impulse_on_films_kNs"]
    assert with_["speed_at_end_of_traction_ms"] > without["speed_at_end_of_traction_ms"]
    assert header == ["quantity", "without", "with"] and len(rows) == 7
    # the limits the drives applied are those the limiter sent, never above the drive's own
    lim = np.array([runs["with"][axle_column(k, "torque_limit")] for k in range(1, 5)])
    assert np.all(lim <= sc.vehicle.motor.torque_limit + 1e-9) and np.isinf(runs["without"]["axle1_torque_limit"]).all()
    # before the first estimate the safe limit: never "no limit"
    assert lim[:, 0] == pytest.approx(np.full(4, 0.05 * sc.vehicle.static_axle_load * 0.42 / 2.3))


def _batch(v, wheels, n=20):
    r_gear = 0.42 / 2.3
    cols = {"t": np.arange(n) / 2000.0}
    for k, w in enumerate(wheels, start=1):
        cols[axle_column(k, "omega_motor")] = np.full(n, w / r_gear)
        cols[axle_column(k, "t_e_drive")] = np.full(n, 1500.0)
    return cols


@pytest.mark.parametrize(
    "speed",
    [
        {"speed": 20.0, "speed_std": 3.0, "all_axles_slip": 0.0},  # not known well enough
        {"speed": math.nan, "speed_std": 0.05, "all_axles_slip": 0.0},  # not known at all
        {"speed": 20.0, "speed_std": 0.05, "all_axles_slip": 1.0},  # every axle slipping
    ],
)
def test_fail_safe_without_a_speed_to_tell_a_slip(speed):
    """A speed that cannot tell a slip holds every axle at the safe limit (the torque of
    safe_mu adhesion on its load), never at the drive's own."""
    vehicle = load_vehicle()
    lim = AxleLimiter(vehicle, AxleLimiterSettings())
    out = lim.step(_batch(20.0, [20.02] * 4), speed, 0.01)
    safe = 0.05 * vehicle.static_axle_load * 0.42 / 2.3
    assert out == pytest.approx(np.full(4, safe))
    assert lim.held_safe == 1


def test_a_slipping_axle_is_cut_and_recovers():
    vehicle = load_vehicle()
    lim = AxleLimiter(vehicle, AxleLimiterSettings())
    ok = {"speed": 20.0, "speed_std": 0.05, "all_axles_slip": 0.0}
    out = lim.step(_batch(20.0, [21.0, 20.01, 20.01, 20.01]), ok, 0.01)  # axle 1 at 5 % creepage
    assert out[0] < 1500.0 and out[1:] == pytest.approx(np.full(3, vehicle.motor.torque_limit))
    cut = out[0]
    for _ in range(10):
        out = lim.step(_batch(20.0, [20.01] * 4), ok, 0.01)
    assert out[0] == pytest.approx(cut + 10 * 0.3 * vehicle.motor.torque_limit * 0.01)
