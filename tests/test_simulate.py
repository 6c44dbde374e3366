import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from adhesion.plant import plant_parameters, plant_rhs
from adhesion.scenario import load_scenario
from adhesion.simulate import COLUMNS, Simulator, gross_slip_mask, simulate, summarise


@pytest.fixture(scope="module")
def ch4_5():
    sc = load_scenario("ch4_5_ukf")
    sim = Simulator(sc)
    return sc, sim, sim.run()


@pytest.fixture(scope="module")
def quiet_ch4_5():
    return simulate(load_scenario("ch4_5_ukf", {"sensors": {"noise": False}}))


@pytest.fixture(scope="module")
def base_case1():
    sc = load_scenario("ch5_base", {"load": {"case": 1}})
    return sc, simulate(sc)


def test_no_slip_steady_state():
    sc = load_scenario("ch5_base", {"load": {"case": 0}, "duration": 5.0})
    rec = simulate(sc)
    end = rec["t"] > 4.5
    g = sc.rig.geometry
    wheel = g.wheel_radius * rec["true_omega_wheel"][end]
    roller = g.roller_radius * rec["true_omega_roller"][end]
    assert_allclose(wheel, roller, rtol=1e-5)
    assert np.max(np.abs(rec["true_creepage"][end])) < 1e-5
    assert_allclose(rec["true_omega_motor"][end], 20 * np.pi, rtol=1e-4)


def test_energy_balance_through_gross_slip(ch4_5):
    sc, sim, rec = ch4_5
    assert summarise(rec, sc).time_in_gross_slip > 0.2  # the run does pass through gross slip
    e = sim.energy_balance()
    accounted = e["stator_copper"] + e["rotor_copper"] + e["kinetic"] + e["magnetic"] + e["generator"] + e["slip"]
    assert e["electrical_input"] > 100
    assert_allclose(accounted, e["electrical_input"], rtol=0.02)  # the issue's bound
    assert_allclose(accounted, e["electrical_input"], rtol=1e-4)  # what the integrator achieves
    assert e["slip"] > 0 and e["generator"] > 0


def test_speed_loop_follows_the_5_1_steps(base_case1):
    sc, rec = base_case1
    t, w = rec["t"], rec["true_omega_motor"]
    for k, t0 in enumerate(sc.speed_command.times):
        cmd = sc.speed_command.values[k]
        settled = (t > t0 + 1.0) & (t < t0 + 4.99)
        assert_allclose(w[settled], cmd, rtol=0.01), f"segment from {t0} s"
        assert abs(w[(t > t0 + 4.9) & (t < t0 + 4.99)].mean() - cmd) < 0.05


def test_water_1_ohm_slips_base_3_ohm_does_not(base_case1):
    sc_base, rec_base = base_case1
    assert sc_base.load_resistance.values[0] == 3.0
    assert np.max(np.abs(rec_base["true_creepage"])) < 0.02
    assert not gross_slip_mask(rec_base, sc_base.rig).any()
    sc = load_scenario("ch5_water", {"load": {"case": 4}, "duration": 6.0})
    assert sc.load_resistance.values[0] == 1.0
    rec = simulate(sc)
    assert np.max(rec["true_creepage"]) > 0.10
    assert gross_slip_mask(rec, sc.rig).mean() > 0.5


def test_stepping_equals_one_run():
    sc = load_scenario("ch4_5_ukf", {"duration": 0.6})
    whole = Simulator(sc).run()
    sim = Simulator(sc)
    parts = []
    while not sim.done:
        parts.append(sim.step(137))
    for name in COLUMNS:
        joined = np.concatenate([p[name] for p in parts])
        assert np.array_equal(joined, whole[name], equal_nan=True), name


@pytest.mark.parametrize("rate", [1000.0, 2500.0])
def test_lower_sample_rates_follow_the_same_physics(quiet_ch4_5, rate):
    # the drive reads its own sensors: without noise it sees the same whatever the sample rate
    ref = quiet_ch4_5
    sc = load_scenario("ch4_5_ukf", {"sample_rate": rate, "sensors": {"noise": False}})
    sim = Simulator(sc)
    rec = sim.run()
    step = int(round(10000 / rate))
    assert len(rec) == (len(ref) - 1) // step + 1
    for name in ("true_creepage", "true_omega_roller", "true_t_e", "true_creep_force"):
        assert np.all(np.isfinite(rec[name]))
        # the inverter ticks at 10 kHz whatever the sample rate: the truth is the same trajectory
        assert_allclose(rec[name], ref[name][::step], rtol=1e-6, atol=1e-6 * np.max(np.abs(ref[name])))
    e = sim.energy_balance()
    accounted = sum(v for k, v in e.items() if k != "electrical_input")
    assert_allclose(accounted, e["electrical_input"], rtol=1e-4)


def test_creepage_changes_sign_without_chatter(ch4_5):
    _, _, rec = ch4_5
    g = rec["true_creepage"]
    assert g.max() > 0.2 and g.min() < -0.2  # traction slip at 4.5 s, braking slip at 7 s
    big = np.abs(g) > 1e-3
    sign_changes = np.count_nonzero(np.diff(np.sign(g[big])))
    assert sign_changes < 20


def test_against_an_adaptive_reference_integrator(ch4_5):
    """Through the low-adhesion slip at 4.5 s, the sub-stepped RK4 agrees with DOP853 at tight
    tolerance driven by the same (piecewise-constant) voltages."""
    sc = load_scenario("ch4_5_ukf", {"sensors": {"noise": False, "encoders": False, "hall_clamp": False}})
    sim = Simulator(sc)
    sim.step(int(4.5 * sc.sample_rate))
    x0 = sim.x[:6].copy()
    n = 400
    batch = sim.step(n)
    p = plant_parameters(sc.rig)
    mu0, d = sc.rig.condition("low").mu0, sc.rig.condition("low").residual_ratio
    lc = 0.0
    lt = sc.load_programmes()[1].at(4.5)
    x = x0.copy()
    dt = 1.0 / sc.sample_rate
    dx = np.empty(6)

    def f(_t, y, u_a, u_b):
        plant_rhs(y, u_a, u_b, mu0, d, lc, lt, 1.0, p, dx)
        return dx.copy()

    for k in range(n - 1):
        assert_allclose(x[4], batch["true_omega_motor"][k], rtol=1e-6)
        assert_allclose(x[5], batch["true_omega_roller"][k], rtol=1e-6)
        sol = solve_ivp(
            f, (0, dt), x, method="DOP853", rtol=1e-11, atol=1e-12, args=(batch["u_alpha"][k], batch["u_beta"][k])
        )
        x = sol.y[:, -1]
    assert batch["true_creepage"].max() > 0.05  # the window does hold slip


def test_external_torque_limit_is_applied():
    sc = load_scenario("ch4_4_ekf", {"duration": 1.0})
    sim = Simulator(sc)
    free = sim.step(4000)
    limited = sim.step(4000, torque_limit=2.0)
    assert np.max(np.abs(free["t_e_command"])) > 7.9
    assert np.max(np.abs(limited["t_e_command"])) <= 2.0 + 1e-12
    assert np.all(limited["torque_limit"] == 2.0)
    with pytest.raises(ValueError, match="NaN"):
        sim.step(1, torque_limit=math.nan)


def test_volts_per_hertz_contact_at_one_second():
    sc = load_scenario("ch4_3_vhz")
    rec = simulate(sc)
    t = rec["t"]
    before = t < 1.0
    assert np.all(rec["true_creep_force"][before] == 0) and np.all(rec["true_omega_roller"][before] == 0)
    assert rec["true_omega_motor"][t < 1.0][-1] == pytest.approx(2 * np.pi * 50 / 2, rel=0.02)  # near synchronous
    # the roller is pulled up until the wheel sticks to it again
    assert rec["true_omega_roller"][-1] > 20
    assert abs(rec["true_creepage"][-1]) < 0.01
    assert np.all(np.isnan(rec["t_e_command"]))


def test_sensors_off_give_the_truth_and_unmeasured_are_nan():
    sc = load_scenario(
        "ch5_base",
        {
            "duration": 0.5,
            "sensors": {"noise": False, "encoders": False, "hall_clamp": False, "unmeasured": ["t_load"]},
        },
    )
    rec = simulate(sc)
    assert np.array_equal(rec["omega_roller"], rec["true_omega_roller"])
    assert np.array_equal(rec["i_alpha"], rec["true_i_alpha"])
    assert np.all(np.isnan(rec["t_load"]))


def test_sensor_noise_matches_the_rig_file(base_case1):
    sc, rec = base_case1
    s = sc.rig.sensors
    assert np.std(rec["i_alpha"] - rec["true_i_alpha"]) == pytest.approx(s.current_noise_std, rel=0.02)
    assert np.std(rec["omega_motor"] - rec["true_omega_motor"]) == pytest.approx(s.motor_speed_noise_std, rel=0.02)
    # encoder speed over 10 ms: error within one quantum, 2 pi / (1024 * 0.01 s)
    # against the true speed averaged over the same window (the difference lags by half of it)
    quantum = 2 * np.pi / (s.encoder_pulses_per_rev * 0.01)
    w = 100
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (rec["true_omega_roller"][1:] + rec["true_omega_roller"][:-1]))])
    window_mean = (angle[w:] - angle[:-w]) / w
    err = rec["omega_roller"][w:] - window_mean
    assert np.max(np.abs(err)) < quantum * 1.01
    assert np.std(err) == pytest.approx(quantum / np.sqrt(6), rel=0.1)  # difference of two uniform quantisations
    # counts are whole pulses of the integrated angle: count differences equal speed x time
    dc = np.diff(rec["roller_count"])
    assert set(np.unique(dc)) <= {0, 1, 2}
    # the clamp is within 1 % of reading + 2 mA (plus its noise)
    tpa = sc.rig.load.torque_per_amp
    err_a = (rec["t_load"] - rec["true_t_load"]) / tpa
    bound = 0.01 * np.abs(rec["true_t_load"]) / tpa + 0.002 + 4 * 0.001
    assert np.all(np.abs(err_a) <= bound)


def test_seed_reproducible_and_different():
    sc = load_scenario("ch5_oil", {"duration": 0.2})
    a, b = simulate(sc), simulate(sc)
    c = simulate(load_scenario("ch5_oil", {"duration": 0.2, "seed": 99}))
    assert np.array_equal(a["i_alpha"], b["i_alpha"])
    assert not np.array_equal(a["i_alpha"], c["i_alpha"])
    # the noise moves the plant only through the drive that reads its sensors: a little
    assert_allclose(a["true_omega_motor"], c["true_omega_motor"], rtol=1e-3)


def test_a_failed_roller_encoder_stops_counting_and_its_lost_pulses_stay_lost():
    quiet = {"noise": False, "hall_clamp": False}
    sc = load_scenario(
        "ch5_base",
        {
            "load": {"case": 3},
            "duration": 3.0,
            "sensors": {**quiet, "roller_encoder_loss_start": 1.0, "roller_encoder_loss_end": 1.5},
        },
    )
    rec = simulate(sc)
    ref = simulate(load_scenario("ch5_base", {"load": {"case": 3}, "duration": 3.0, "sensors": quiet}))
    t = rec["t"]
    lost = (t >= 1.0) & (t < 1.5)
    first = int(np.argmax(lost))
    assert np.all(rec["roller_count"][lost] == rec["roller_count"][first - 1])  # the counter stopped
    assert np.all(rec["omega_roller"][lost & (t > 1.02)] == 0.0)  # and its speed reads 0
    # without a slip loop the drive never reads the roller: the plant runs as without the fault
    assert_allclose(rec["true_omega_roller"], ref["true_omega_roller"], rtol=1e-12)
    after = t >= 1.5
    missed = ref["roller_count"][after] - rec["roller_count"][after]
    ppr = sc.rig.sensors.encoder_pulses_per_rev
    expected = np.mean(ref["true_omega_roller"][lost]) * 0.5 * ppr / (2 * np.pi)
    assert np.all(missed == missed[0]) and missed[0] == pytest.approx(expected, abs=2)
    assert_allclose(rec["omega_roller"][t > 1.52], ref["omega_roller"][t > 1.52])  # counting again


def test_a_slip_loop_without_a_roller_encoder_holds_the_safe_limit():
    from adhesion.slip import safe_torque_limit

    sc = load_scenario("ch4_5_ukf", {"duration": 1.0, "sensors": {"unmeasured": ["roller_count"]}})
    sim = Simulator(sc)
    batch = sim.step(2000, torque_limit=math.inf, creepage_setpoint=0.02)
    assert_allclose(batch["torque_limit"], safe_torque_limit(sc.rig))
    assert np.max(np.abs(batch["t_e_command"])) <= safe_torque_limit(sc.rig) + 1e-12
    assert "roller_count" not in batch
