"""The vehicle model (adhesion.vehicle, adhesion.vehicle_sim): its file, its physics against
closed forms and invariants, its line and its sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from adhesion.contact import polach_creep_force
from adhesion.params import ParameterError, read_toml
from adhesion.vehicle import (
    G,
    axle_loads,
    contamination,
    default_vehicle_path,
    load_vehicle,
    running_resistance,
    vehicle_from_dict,
)
from adhesion.vehicle_sim import (
    N_Y,
    Y_S,
    Y_V,
    VehicleSimulator,
    axle_column,
    list_vehicle_scenarios,
    load_vehicle_scenario,
    quasi_static_loads,
    vehicle_parameters,
    vehicle_rhs,
)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


@pytest.fixture(scope="module")
def autumn():
    sc = load_vehicle_scenario("vehicle_autumn", {"sensors": {"noise": False}})
    return sc, VehicleSimulator(sc).run()


def test_vehicle_file_values_and_scaled_motor(vehicle):
    m, base = vehicle.motor, vehicle.base_rig.motor
    k = vehicle.drive.motor_scale
    assert m.rated_power == pytest.approx(base.rated_power * k)
    assert m.stator_resistance == pytest.approx(base.stator_resistance / k)
    # same flux and speed: the time constants do not change with the scale
    assert m.rotor_time_constant == pytest.approx(base.rotor_time_constant)
    assert m.leakage_coefficient == pytest.approx(base.leakage_coefficient)
    rig = vehicle.axle_rig
    assert rig.mass.normal_force == pytest.approx(40000.0 * G / 4 / 2)
    # wheel on a flat rail: Hertz with the wheel's rolling curvature alone; a full-scale ellipse
    c = rig.contact
    assert 4e-3 < c.b < c.a < 7e-3 and 0.8e9 < c.max_pressure < 1.3e9
    assert vehicle.tractive_effort_limit == pytest.approx(2000.0 * 2.3 / 0.42)


@pytest.mark.parametrize(
    "change, named",
    [
        ({"body": {"mass": -5.0}}, "[body] mass"),
        ({"body": {"pivot_height": 2.0}}, "pivot_height"),
        ({"axle": {"gear": 2.0}}, "[axle] gear: unknown key"),
        ({"drive": {"motor_scale": float("nan")}}, "[drive] motor_scale"),
        ({"wheels": {}}, "[wheels]: unknown section"),
    ],
)
def test_vehicle_file_errors_name_the_key(change, named):
    data = read_toml(default_vehicle_path())
    for sec, table in change.items():
        data[sec] = {**data.get(sec, {}), **table}
    with pytest.raises(ParameterError, match=named.replace("[", r"\[").replace("]", r"\]")):
        vehicle_from_dict(data, source="car.toml")


def test_axle_loads_sum_to_the_weight_and_shift_with_traction(vehicle):
    body = vehicle.body
    static = vehicle.static_axle_load
    for forces in ([10e3] * 4, [-8e3, -8e3, -6e3, -6e3], [0, 5e3, 0, 3e3]):
        assert axle_loads(forces, body).sum() == pytest.approx(body.mass * G)
    traction = axle_loads([10e3] * 4, body)
    # closed form: the body's pitch 40 kN (1.4 - 0.6) / 14 m per pivot, each bogie 20 kN 0.6 / 2.5 m
    pivot = 40e3 * 0.8 / 14.0
    bogie = 20e3 * 0.6 / 2.5
    assert traction == pytest.approx(
        static + np.array([-pivot / 2 - bogie, -pivot / 2 + bogie, pivot / 2 - bogie, pivot / 2 + bogie])
    )
    assert traction[0] < static < traction[3]  # the leading axle unloads in traction ...
    braking = axle_loads([-10e3] * 4, body)
    assert braking[0] > static > braking[3]  # ... and loads in braking
    out = np.empty(4)
    quasi_static_loads(np.full(4, 5e3), 2.0, body.mass * G, vehicle_parameters(vehicle), out)
    assert 2.0 * out == pytest.approx(traction)  # the compiled loads (per contact) are the same


def test_compiled_right_hand_side_against_a_plain_evaluation(vehicle):
    """vehicle_rhs against numpy: the rig's motor equations, Polach on each axle's own load
    with its stiffness as N^(2/3), and the car's force balance with Davis and the grade."""
    from adhesion import plant

    p = plant.plant_parameters(vehicle.axle_rig)
    vp = vehicle_parameters(vehicle)
    rng = np.random.default_rng(3)
    y = np.zeros(N_Y)
    v = 20.0
    for k in range(4):
        y[5 * k : 5 * k + 4] = rng.normal(0, [300.0, 300.0, 0.7, 0.7])
        y[5 * k + 4] = v * (1 + rng.uniform(-0.01, 0.05)) * 2.3 / 0.42
    y[Y_V], y[Y_S] = v, 3100.0
    u = rng.normal(0, 200.0, (4, 2))
    mu0 = np.array([0.05, 0.1, 0.2, 0.35])
    d = np.array([0.3, 0.4, 0.5, 0.6])
    loads = np.array([46e3, 50e3, 48e3, 52e3])
    grade_force = 40000.0 * G * 0.008
    dy = np.empty(N_Y)
    forces = np.empty(4)
    vehicle_rhs(y, u, mu0, d, loads, grade_force, p, vp, dy, forces)
    rig = vehicle.axle_rig
    wheel = y[4::5][:4] * 0.42 / 2.3
    speed = 0.5 * (wheel + v)
    creep = (wheel - v) / speed
    stiff = p[plant.P_STIFF] * (loads / rig.mass.normal_force) ** (2 / 3)
    f = np.array(
        [polach_creep_force(creep[k], speed[k], mu0[k], d[k], loads[k], stiff[k], 1.0, 0.4, 0.4) for k in range(4)]
    )
    assert forces == pytest.approx(f, rel=1e-12)
    m = vehicle.motor
    for k in range(4):
        i_a, i_b, psi_a, psi_b, w_m = y[5 * k : 5 * k + 5]
        t_e = 1.5 * m.pole_pairs * m.magnetizing_inductance / m.rotor_inductance * (psi_a * i_b - psi_b * i_a)
        # the bearings' drag and the gear's loss, against the shaft's turning
        loss = (10.0 + 0.025 * abs(t_e)) * np.tanh(w_m / 0.5)
        assert dy[5 * k + 4] == pytest.approx((t_e - loss - 2 * 0.42 / 2.3 * f[k]) / rig.equivalent_inertia, rel=1e-10)
    resistance = running_resistance(v, vehicle.resistance)
    assert dy[Y_V] == pytest.approx((2 * f.sum() - resistance - grade_force) / 40000.0, rel=1e-10)
    assert dy[Y_S] == v


def test_coast_down_follows_davis_with_the_wheelsets_inertia():
    """Zero effort on level dry rail: (M + 4 J_eq (i/R)^2) dv/dt = -(A + B v + C v^2) - 4 T_b i/R,
    the motors idling, each axle's rotation carried with it and its bearings' drag T_b."""
    level = {"stretches": [], "gradient": {"km": [0.0], "permille": [0.0]}}
    sc = load_vehicle_scenario(
        "vehicle_autumn",
        {
            "driver": {"times": [0.0], "effort": [0.0]},
            "duration": 20.0,
            "line": level,
            "sensors": {"noise": False},
            "initial_speed": 25.0,
        },
    )
    rec = VehicleSimulator(sc).run()
    veh = sc.vehicle
    m_eff = veh.body.mass + 4 * veh.axle_rig.equivalent_inertia * (2.3 / 0.42) ** 2
    drag = 4 * veh.drive.loss_torque * 2.3 / 0.42
    assert drag == pytest.approx(219.0, abs=0.1)  # the file's 10 N m at each motor shaft
    sol = solve_ivp(
        lambda t, v: -(running_resistance(v, veh.resistance) + drag) / m_eff,
        (0, 20.0),
        [25.0],
        t_eval=rec["t"][::2000],
        rtol=1e-10,
        atol=1e-10,
    )
    got = rec["true_speed"][::2000]
    # the motors held at zero torque are no drag: within 2 mm/s over the 20 s and 1.9 m/s lost
    assert np.max(np.abs(got - sol.y[0])) < 2e-3
    assert got[0] - got[-1] > 1.5


def test_speed_change_is_the_integral_of_the_force_balance(autumn):
    """v(t1) - v(t0) = integral of (sum of rail forces - resistance - M g sin) / M, from the
    recorded truth, through traction, slip on the leaf film and braking."""
    sc, rec = autumn
    veh = sc.vehicle
    f = sum(2.0 * rec[axle_column(k, "true_creep_force")] for k in range(1, 5))
    grade = rec["true_gradient"]
    acc = (f - rec["true_resistance"] - veh.body.mass * G * grade / np.sqrt(1 + grade**2)) / veh.body.mass
    assert acc == pytest.approx(rec["true_acceleration"], abs=1e-9)
    v = rec["true_speed"]
    dv = np.cumsum(0.5 * (acc[1:] + acc[:-1]) * np.diff(rec["t"]))
    assert np.max(np.abs(v[1:] - v[0] - dv)) < 0.01  # 1 cm/s over 60 s and 26 m/s of change


def test_each_axle_meets_the_stretch_at_its_place_and_finds_it_partly_cleaned(autumn):
    sc, rec = autumn
    stretch = sc.stretches[0]
    s = rec["true_position"]
    offsets = sc.vehicle.axle_offsets
    for k in range(4):
        mu0 = rec[axle_column(k + 1, "true_mu0")]
        inside = (s - offsets[k] >= stretch.start) & (s - offsets[k] < stretch.end)
        left = contamination(k, stretch.cleaning)
        expected = sc.base_mu0 + (stretch.mu0 - sc.base_mu0) * left
        assert np.all(mu0[inside] == pytest.approx(expected))
        first = int(np.argmax(inside))
        # entered where the axle's own position crosses the start, a sample's travel at most late
        assert s[first] - offsets[k] - stretch.start < rec["true_speed"][first] / sc.sample_rate + 1e-9
    assert contamination(3, 0.2) == pytest.approx(0.8**3)


def test_the_leading_axle_slips_on_the_film_and_the_cleaned_ones_do_not(autumn):
    _, rec = autumn
    slip = [np.abs(rec[axle_column(k, "true_creepage")]) > 0.02 for k in range(1, 5)]
    assert slip[0].mean() > 0.1
    assert not any(s.any() for s in slip[2:])


def test_all_axles_slip_together_on_an_uncleaned_film():
    sc = load_vehicle_scenario("vehicle_all_axles_slip")
    rec = VehicleSimulator(sc).run()
    creep = np.array([rec[axle_column(k, "true_creepage")] for k in range(1, 5)])
    together = (creep > 0.02).all(axis=0)
    assert together.sum() / sc.sample_rate > 5.0
    # the slowest wheel then runs well ahead of the car: the wheels no longer tell its speed
    wheels = np.array([rec[axle_column(k, "true_omega_motor")] for k in range(1, 5)]) * 0.42 / 2.3
    assert np.min(wheels[:, together], axis=0).mean() > 1.05 * rec["true_speed"][together].mean()


def test_onboard_sensors_rates_dropouts_and_accelerometer():
    sc = load_vehicle_scenario("vehicle_sensor_dropouts")
    rec = VehicleSimulator(sc).run()
    t = rec["t"]
    fixes = t[np.isfinite(rec["gps_speed"])]
    # a fix every second (1 Hz), none inside a dropout, every one outside
    seconds = np.arange(0.0, sc.duration)
    out = np.ones(seconds.size, bool)
    for a, b in sc.gps_dropouts:
        out &= ~((seconds >= a) & (seconds < b))
    assert fixes == pytest.approx(seconds[out], abs=0.5 / sc.sample_rate)
    radar = np.isfinite(rec["radar_speed"])
    for a, b in sc.radar_dropouts:
        assert not radar[(t >= a) & (t < b)].any()
    assert radar[(t < 12.0) | ((t >= 20.0) & (t < 44.0))].all()
    err = rec["gps_speed"][np.isfinite(rec["gps_speed"])] - rec["true_speed"][np.isfinite(rec["gps_speed"])]
    assert np.std(err) < 3 * sc.vehicle.sensors.gps_speed_std
    grade = rec["true_gradient"]
    specific = rec["true_acceleration"] + G * grade / np.sqrt(1 + grade**2)
    bias = np.mean(rec["acceleration"] - specific)
    assert abs(bias) <= sc.vehicle.sensors.accelerometer_bias + 3 * 0.03 / math.sqrt(len(t))


def test_vehicle_scenarios_are_listed_and_refuse_bad_keys():
    assert {"vehicle_autumn", "vehicle_all_axles_slip", "vehicle_sensor_dropouts"} <= set(list_vehicle_scenarios())
    with pytest.raises(ParameterError, match="end_km"):
        load_vehicle_scenario(
            "vehicle_autumn", {"line": {"stretches": [{"start_km": 3.0, "end_km": 2.0, "condition": "leaves"}]}}
        )
    with pytest.raises(ParameterError, match="unknown contact condition 'ice'"):
        load_vehicle_scenario("vehicle_autumn", {"line": {"base": "ice"}})
    with pytest.raises(ParameterError, match="gps_dropouts"):
        load_vehicle_scenario("vehicle_autumn", {"sensors": {"gps_dropouts": [[5.0, 1.0]]}})
    with pytest.raises(ValueError, match="torque_limits"):
        VehicleSimulator(load_vehicle_scenario("vehicle_autumn")).step(10, torque_limits=[1.0, float("nan"), 1, 1])


# --- the vehicle's estimators --------------------------------------------------------------------

from adhesion.estimators.vehicle_speed import (  # noqa: E402
    N_MEMORY,
    OUT_NAMES,
    VehicleSpeedSettings,
    estimate_vehicle_speed,
    filter_constants,
    initial_state,
    new_memory,
    run_vehicle_speed,
)
from adhesion.vehicle_adhesion import axle_adhesion, low_adhesion_stretches  # noqa: E402


@pytest.fixture(scope="module")
def runs():
    """Each shipped vehicle programme (with noise), simulated once."""
    out = {}
    for name in ("vehicle_autumn", "vehicle_all_axles_slip", "vehicle_sensor_dropouts"):
        sc = load_vehicle_scenario(name)
        out[name] = (sc, VehicleSimulator(sc).run())
    return out


def _speed(sc, rec, **settings):
    return estimate_vehicle_speed(
        rec,
        sc.vehicle,
        sc.gradient_positions,
        sc.gradients,
        VehicleSpeedSettings(**settings),
        initial_position=sc.start_position,
    )


@pytest.mark.parametrize(
    "name, sensors, rms_max",
    [
        ("vehicle_autumn", {}, 0.01),
        # without GPS or radar the wheels' radius is known to its tolerance (1 %) only
        ("vehicle_autumn", {"use_gps": False, "use_radar": False}, 0.1),
        ("vehicle_autumn", {"use_gps": False, "use_radar": False, "use_accelerometer": False}, 0.1),
        ("vehicle_sensor_dropouts", {}, 0.02),
        ("vehicle_all_axles_slip", {}, 0.05),
        ("vehicle_all_axles_slip", {"use_gps": False}, 0.1),
        ("vehicle_all_axles_slip", {"use_gps": False, "use_accelerometer": False}, 0.15),
    ],
)
def test_vehicle_speed_error_and_its_sigma(runs, name, sensors, rms_max):
    """The car's speed within rms_max [m/s], its sigma covering the error (95 % inside 2 sigma),
    with the axles refused while they all slip."""
    sc, rec = runs[name]
    out = _speed(sc, rec, **sensors)
    err = out["speed"] - rec["true_speed"]
    assert np.sqrt(np.mean(err**2)) < rms_max
    assert np.mean(np.abs(err) <= 2.0 * out["speed_std"]) > 0.95
    pos = out["position"] - rec["true_position"]
    assert np.mean(np.abs(pos) <= 2.0 * out["position_std"] + 0.5) > 0.95
    assert np.all(np.isfinite(out["speed"])) and np.all(out["speed_std"] > 0)


def test_all_axles_slip_is_detected_and_only_then(runs):
    for name, (sc, rec) in runs.items():
        out = _speed(sc, rec)
        creep = np.array([rec[axle_column(k, "true_creepage")] for k in range(1, 5)])
        together = (creep > 0.02).all(axis=0)
        flagged = out["all_axles_slip"] > 0
        if together.any():
            assert flagged[together].mean() > 0.95
        assert flagged[~together].sum() / sc.sample_rate < 0.5, name  # at most half a second beside it


def test_without_any_speed_sensor_the_slip_widens_the_sigma(runs):
    """All axles slipping, no GPS, radar or accelerometer: only the force balance is left, and
    the speed's sigma grows through the slip (it does not stay at its adhering size, the wheels'
    radius tolerance) and covers the error there."""
    sc, rec = runs["vehicle_all_axles_slip"]
    out = _speed(sc, rec, use_gps=False, use_radar=False, use_accelerometer=False)
    creep = np.array([rec[axle_column(k, "true_creepage")] for k in range(1, 5)])
    together = np.flatnonzero((creep > 0.02).all(axis=0))
    before = out["speed_std"][together[0] - 1]
    assert out["speed_std"][together[-1]] > before + 0.1
    err = np.abs(out["speed"] - rec["true_speed"])[together]
    assert np.mean(err <= 2.0 * out["speed_std"][together]) > 0.95
    assert np.all(out["all_axles_slip"][together[len(together) // 10 :]] > 0)


def test_compiled_speed_filter_equals_its_python(runs):
    sc, rec = runs["vehicle_autumn"]
    n = 4000
    w_m = np.column_stack([rec[axle_column(a, "omega_motor")][:n] for a in range(1, 5)])
    torque = np.column_stack([rec[axle_column(a, "t_e_drive")][:n] for a in range(1, 5)])
    cols = [rec[c][:n] for c in ("gps_speed", "gps_position", "radar_speed", "acceleration")]
    k = filter_constants(sc.vehicle, VehicleSpeedSettings())
    outs = []
    for fn in (run_vehicle_speed, run_vehicle_speed.py_func):
        x, P = initial_state(w_m, cols[0], cols[1], cols[2], sc.vehicle, VehicleSpeedSettings())
        memory = new_memory()
        assert memory.shape == (N_MEMORY,)
        out = np.empty((n, len(OUT_NAMES)))
        fn(rec["t"][:n], w_m, torque, *cols, sc.gradient_positions, sc.gradients, x, P, memory, k, out)
        outs.append(out)
    assert outs[0] == pytest.approx(outs[1], rel=1e-9, abs=1e-12)


def test_axle_adhesion_is_honest_and_maps_the_films(runs):
    """mu0's interval holds the truth where an axle slips, its lower bound where it adheres;
    the friction found at the slip holds the true mu(w); the films come out as stretches
    within 20 m of where they lie (the goal at 20 m/s)."""
    for name in ("vehicle_autumn", "vehicle_all_axles_slip"):
        sc, rec = runs[name]
        speed = _speed(sc, rec, use_gps=False, use_radar=False)
        axles = axle_adhesion(rec, sc.vehicle, speed, sc.gradient_positions, sc.gradients)
        for k, a in axles.items():
            i = np.searchsorted(rec["t"], a["t"])
            mu0 = rec[axle_column(k, "true_mu0")][i]
            mu = rec[axle_column(k, "true_mu")][i]
            slip = a["slipping"]
            assert np.all(mu0[~slip] >= a["mu0_low"][~slip])
            if slip.any():
                assert np.mean((mu0[slip] >= a["mu0_low"][slip]) & (mu0[slip] <= a["mu0_high"][slip])) > 0.95
                assert np.mean((mu[slip] >= a["mu_slip_low"][slip]) & (mu[slip] <= a["mu_slip_high"][slip])) > 0.9
            assert not np.any(a["low_adhesion"] & (mu0 > 0.2))  # no dry rail called low
        found = low_adhesion_stretches(axles)
        films = [s for s in sc.stretches if s.mu0 < 0.1]
        assert len(found) == len(films), found
        for f, s in zip(found, films, strict=True):
            assert abs(f.start - s.start) < 20.0 and abs(f.end - s.end) < 20.0
            assert f.mu_high < 0.134


@pytest.mark.parametrize(
    "plant", [{"body": {"mass": 46000.0}}, {"resistance": {"a": 1800.0, "c": 6.0}}, {"axle": {"wheel_radius": 0.415}}]
)
def test_estimators_on_a_car_that_is_not_their_file(plant):
    """The car carries 15 % more payload, runs against 50 % more resistance, or has worn wheels
    (1.2 % smaller): the estimators keep the nominal file. Without GPS, radar or accelerometer
    the speed's sigma still covers its error (85 % within 2 sigma: the worn wheel's bias is the
    hardest), and the films are mapped within 20 m."""
    sc = load_vehicle_scenario("vehicle_autumn", {"vehicle_set": plant})
    rec = VehicleSimulator(sc).run()
    nominal = load_vehicle()
    settings = VehicleSpeedSettings(use_gps=False, use_radar=False, use_accelerometer=False)
    out = estimate_vehicle_speed(
        rec, nominal, sc.gradient_positions, sc.gradients, settings, initial_position=sc.start_position
    )
    err = out["speed"] - rec["true_speed"]
    assert np.mean(np.abs(err) <= 2.0 * out["speed_std"]) > 0.85
    assert np.sqrt(np.mean(err**2)) < 0.35
    found = low_adhesion_stretches(axle_adhesion(rec, nominal, out, sc.gradient_positions, sc.gradients))
    films = [s for s in sc.stretches if s.mu0 < 0.1]
    assert len(found) == len(films)
    for f, s in zip(found, films, strict=True):
        assert abs(f.start - s.start) < 20.0 and abs(f.end - s.end) < 20.0


# --- what trains do: wheels that lock, spin at the drives' limit, sensors silent at standstill --

HARD = ("vehicle_slide_braking", "vehicle_slide_wsp", "vehicle_spin_overspeed", "vehicle_standing_start")


@pytest.fixture(scope="module")
def hard_runs():
    out = {}
    for name in HARD:
        sc = load_vehicle_scenario(name)
        out[name] = (sc, VehicleSimulator(sc).run())
    return out


def _wheels(rec):
    return np.array([rec[axle_column(k, "true_omega_motor")] * 0.42 / 2.3 for k in range(1, 5)])


def _longest(flag, rate):
    """The longest run of True [s]."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]])))
    return float(np.max(edges[1::2] - edges[::2], initial=0)) / rate


def test_the_plant_locks_every_wheel_without_wsp_and_cycles_them_with_it(hard_runs):
    """Braking on a leaf film: with WSP off the four wheels stand still for over 10 s while the
    car slides on above 12 m/s. WSP on a wheel reference releases the axle that falls behind
    the others: the four slide down together three times as slowly, and lock all the same."""
    sc, rec = hard_runs["vehicle_slide_braking"]
    wheels = _wheels(rec)
    locked = (wheels < 0.1).all(axis=0) & (rec["true_speed"] > 12.0)
    assert _longest(locked, sc.sample_rate) > 10.0
    assert np.all(wheels > -0.05)  # the brake never turns a wheel backwards
    without = rec["t"][np.argmax(locked)]
    sc, rec = hard_runs["vehicle_slide_wsp"]
    wheels = _wheels(rec)
    locked = (wheels < 0.1).all(axis=0) & (rec["true_speed"] > 12.0)
    with_wsp = rec["t"][np.argmax(locked)]
    assert locked.any() and with_wsp - 1.0 > 3 * (without - 1.0)  # the brakes apply at 1 s
    spread = np.ptp(wheels, axis=0)[(rec["t"] > 3.0) & (rec["t"] < with_wsp)]
    assert spread.max() < 0.2 * 18.0  # none let fall 15 % (and a bit) behind the fastest


def test_the_plant_holds_spinning_wheels_at_the_overspeed_within_the_power_limit(hard_runs):
    sc, rec = hard_runs["vehicle_spin_overspeed"]
    drive = sc.vehicle.drive
    wheels = _wheels(rec)
    at_limit = (np.abs(wheels - drive.overspeed) < drive.overspeed_band).all(axis=0) & (rec["true_speed"] < 20.0)
    assert _longest(at_limit, sc.sample_rate) > 10.0
    assert np.median(np.ptp(wheels[:, at_limit], axis=0)) < 0.05  # the four agree: they tell the limit, not the car
    assert np.all(wheels < drive.overspeed)
    power = np.array([rec[axle_column(k, "true_t_e")] * rec[axle_column(k, "true_omega_motor")] for k in range(1, 5)])
    assert power.max() < 1.03 * drive.power_limit


def test_a_pulse_sensor_is_silent_from_standstill_until_its_second_pulse(hard_runs):
    sc, rec = hard_runs["vehicle_standing_start"]
    w = rec[axle_column(1, "omega_motor")]
    true_w = rec[axle_column(1, "true_omega_motor")]
    first = np.argmax(w > 0)
    step = 2 * np.pi / sc.vehicle.drive.tacho_pulses
    turned = np.cumsum(true_w) / sc.sample_rate  # the angle the shaft has turned [rad]
    assert turned[first] == pytest.approx(2 * step, rel=0.05)  # the reading starts at the second pulse
    assert true_w[first] > 0.5  # ... when the motor already turns
    moving = true_w > 20.0
    assert np.max(np.abs(w[moving] / true_w[moving] - 1)) < 0.02  # a period meter: its lag only
    assert np.all(w[-1000:] == 0.0) and np.all(w >= 0.0)


SPEED_CASES = [(name, label) for name in HARD[:3] for label in ("as fitted", "accelerometer only", "none")]


@pytest.mark.parametrize("name, label", SPEED_CASES)
def test_the_speed_holds_through_slides_and_spins_of_every_axle(hard_runs, name, label):
    """EN 15595's demand on a reference speed: through slides and spins of all axles the car's
    speed stays within 2 sigma 95 % of the time, all-axles slip is called when and only when it
    happens, the accelerometer's bias stays within its bound and the radius error within its
    tolerance (the wheels never calibrate on a slip)."""
    sc, rec = hard_runs[name]
    sensors = {
        "as fitted": {},
        "accelerometer only": {"use_gps": False, "use_radar": False},
        "none": {"use_gps": False, "use_radar": False, "use_accelerometer": False},
    }[label]
    out = _speed(sc, rec, **sensors)
    err = out["speed"] - rec["true_speed"]
    assert np.mean(np.abs(err) <= 2.0 * out["speed_std"]) >= 0.95
    assert np.sqrt(np.mean(err**2)) < (0.1 if not sensors else 0.2)
    together = (np.abs(np.array([rec[axle_column(k, "true_creepage")] for k in range(1, 5)])) > 0.02).all(axis=0)
    flagged = out["all_axles_slip"] > 0
    assert together.sum() / sc.sample_rate > 10.0
    assert flagged[together].mean() >= 0.95 and together[flagged].mean() >= 0.95
    assert np.max(np.abs(out["accelerometer_bias"])) <= sc.vehicle.sensors.accelerometer_bias + 1e-12
    tol = sc.vehicle.axle.wheel_radius_tolerance
    assert np.max(np.abs(out["wheel_radius_error"])) <= tol + 1e-12
    assert abs(out["wheel_radius_error"][-1]) < 0.3 * tol


def test_no_sigma_shrinks_while_no_sensor_tells_the_speed(hard_runs):
    """Every wheel locked, no GPS or radar: only the accelerometer (with its bias bound) tells the
    speed, so its sigma must not fall through the slide, and must cover the error."""
    sc, rec = hard_runs["vehicle_slide_braking"]
    out = _speed(sc, rec, use_gps=False, use_radar=False)
    locked = np.flatnonzero((_wheels(rec) < 0.1).all(axis=0) & (rec["true_speed"] > 5.0))
    sd = out["speed_std"][locked]
    assert np.all(np.diff(sd) >= -1e-9)
    assert sd[-1] > sd[0] + 0.5 * sc.vehicle.sensors.accelerometer_bias * len(locked) / sc.sample_rate
    assert np.all(np.abs(out["speed"] - rec["true_speed"])[locked] <= 2.0 * sd)


def test_a_standing_start_claims_no_slip_and_pushes_no_state(hard_runs):
    sc, rec = hard_runs["vehicle_standing_start"]
    out = _speed(sc, rec)
    still = rec["true_speed"] < 1e-3
    assert still[:1000].all() and still[-1000:].all()
    v_silent = 2.0 * out["speed_std"][still].min()
    assert np.all(out["speed"][still] >= 0.0) and np.all(out["speed"][still] <= v_silent + 1e-9)
    assert np.all(out["all_axles_slip"] == 0)
    assert np.max(np.abs(out["wheel_radius_error"])) < 0.002
    axles = axle_adhesion(rec, sc.vehicle, out, sc.gradient_positions, sc.gradients)
    assert not any(a["low_adhesion"].any() for a in axles.values())
    assert low_adhesion_stretches(axles) == []


def test_condition_words_are_the_vehicle_files_for_rail(hard_runs):
    """Rail under a train: the file's [condition] bands (dry above 0.25), not the rig's (dry
    above 0.41): a dry rail spun on is called dry or "at least wet", never wet; and a wrong
    key of that section is named."""
    from adhesion.detect import word_excludes
    from adhesion.vehicle import RAIL_CONDITION_BANDS

    sc, rec = hard_runs["vehicle_spin_overspeed"]
    assert sc.vehicle.condition_bands.dry_above == 0.25 == RAIL_CONDITION_BANDS.dry_above
    out = _speed(sc, rec)
    axles = axle_adhesion(rec, sc.vehicle, out, sc.gradient_positions, sc.gradients)
    words = np.concatenate([a["condition"] for a in axles.values()])
    truth = np.concatenate(
        [rec[axle_column(k, "true_mu0")][np.searchsorted(rec["t"], a["t"])] for k, a in axles.items()]
    )
    said = words != "unknown"
    assert said.mean() > 0.2
    assert np.mean(word_excludes(words[said], truth[said], sc.vehicle.condition_bands)) < 0.01
    assert "dry" in set(words[truth > 0.3]) and "wet" not in set(words[truth > 0.3])
    with pytest.raises(ParameterError, match=r"\[condition\].*dry_abov"):
        load_vehicle(None, {"condition": {"dry_abov": 0.3}})


def test_a_train_log_with_only_speeds_and_torques_replays_alike(hard_runs, tmp_path):
    """An on-train logger's columns (per axle a speed and the drive's torque; the car's time and
    sensors) replay as the whole recording does; without a torque the column is named."""
    from adhesion.recording import Recording, RecordingError, read_recording, write_recording
    from adhesion.vehicle_adhesion import estimate_vehicle_recording

    sc, rec = hard_runs["vehicle_spin_overspeed"]
    keep = ["t", "gps_speed", "gps_position", "acceleration", "true_speed"]
    keep += [axle_column(k, n) for k in range(1, 5) for n in ("omega_motor", "t_e_drive")]
    log = Recording({c: rec[c] for c in keep}, metadata=rec.metadata)
    path = write_recording(tmp_path / "log.parquet", log)
    full, _ = estimate_vehicle_recording(rec)
    short, report = estimate_vehicle_recording(read_recording(path, required=("t",)))
    assert np.array_equal(full["speed"], short["speed"])
    assert np.array_equal(full["axle2_mu_used"], short["axle2_mu_used"])
    assert report.speed_within_2_sigma > 0.95
    with pytest.raises(RecordingError, match="axle3_t_e_drive"):
        estimate_vehicle_recording(Recording({c: rec[c] for c in keep if c != "axle3_t_e_drive"}, rec.metadata))
