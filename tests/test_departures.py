"""A plant off its rig file ([plant] of a scenario, adhesion.departures): each departure acts
on the plant or on what the sensors report as its definition says, the estimators keep the rig
file, and the energy still balances."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from adhesion.departures import PlantDeparture, plant_rig
from adhesion.params import ParameterError
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator

QUIET = {"noise": False, "hall_clamp": False}


def run(plant: dict, name="ch5_water", duration=3.0, sensors=None, case=4):
    sc = load_scenario(name, {"load": {"case": case}, "duration": duration, "plant": plant, "sensors": sensors or {}})
    sim = Simulator(sc)
    return sc, sim, sim.run()


def test_sensor_errors_reach_the_samples_and_the_drive_that_reads_them():
    _, _, rec = run({"current_offset": 0.05, "current_gain_error": 0.02}, sensors=QUIET)
    assert_allclose(rec["i_alpha"], 1.02 * rec["true_i_alpha"] + 0.05, atol=1e-12)
    assert_allclose(rec["i_beta"], rec["true_i_beta"], atol=1e-12)
    _, _, ref = run({}, sensors=QUIET)
    # the drive's current loop regulates what its sensor reads: the true current carries the
    # offset's opposite (mean over the last second, many electrical periods)
    late = rec["t"] > 2.0
    assert abs(np.mean(ref["true_i_alpha"][late])) < 0.005
    assert np.mean(rec["true_i_alpha"][late]) == pytest.approx(-0.05 / 1.02, abs=0.01)


def test_a_hot_rotor_detunes_the_drive_as_indirect_field_orientation_predicts():
    """The drive computes its slip frequency from the nameplate's rotor time constant; the hot
    rotor's is shorter. Steady state of the detuned drive with its current references held:
    psi_r = L_m |i_s| / sqrt(1 + x^2), T_e = 1.5 n_p L_m^2 / L_r |i_s|^2 x / (1 + x^2), with
    x = w_slip* tau_r (the plant's tau_r = L_r / R_r): more flux and more torque than asked."""
    factor = 1.3
    sc, sim, rec = run({"rotor_resistance_factor": factor}, name="ch5_base", duration=8.0, sensors=QUIET, case=3)
    m = sc.rig.motor
    steady = rec["t"] > 6.0
    t_cmd = np.mean(rec["t_e_command"][steady])
    psi_ref = m.rated_rotor_flux
    i_d = psi_ref / m.magnetizing_inductance
    i_q = t_cmd * m.rotor_inductance / (1.5 * m.pole_pairs * m.magnetizing_inductance * psi_ref)
    x = m.rotor_resistance * i_q / (m.rotor_inductance * i_d) * m.rotor_inductance / (factor * m.rotor_resistance)
    i2 = i_d**2 + i_q**2
    torque = 1.5 * m.pole_pairs * m.magnetizing_inductance**2 / m.rotor_inductance * i2 * x / (1 + x * x)
    flux = m.magnetizing_inductance * math.sqrt(i2 / (1 + x * x))
    assert np.mean(rec["true_t_e"][steady]) == pytest.approx(torque, rel=0.01)
    assert np.mean(np.hypot(rec["true_psi_alpha"], rec["true_psi_beta"])[steady]) == pytest.approx(flux, rel=0.01)
    assert torque > 1.1 * t_cmd and flux > 1.1 * psi_ref  # over-excited: not the torque asked
    # a drive on the plant's own motor: the torque asked is the torque made
    _, _, ref = run({}, name="ch5_base", duration=8.0, sensors=QUIET, case=3)
    assert np.mean(ref["true_t_e"][steady]) == pytest.approx(np.mean(ref["t_e_command"][steady]), rel=0.005)


def test_lost_roller_pulses_undercount_the_roller():
    _, _, rec = run({"roller_pulse_loss": 0.05}, sensors=QUIET, duration=2.0)
    late = rec["t"] > 1.0
    ratio = rec["omega_roller"][late].mean() / rec["true_omega_roller"][late].mean()
    assert ratio == pytest.approx(0.95, abs=0.005)


def test_bearing_drag_loads_the_roller_unseen_by_the_clamp():
    _, _, rec = run({"bearing_drag": 0.02}, sensors=QUIET, case=3)
    assert_allclose(rec["true_t_load"] - rec["t_load"], 0.02 * rec["true_omega_roller"], atol=1e-9)


def test_curve_shape_and_normal_force_depart_in_the_plant():
    sc, sim, rec = run({"residual_ratio_factor": 0.5, "friction_decay": 0.8, "normal_force_factor": 0.8})
    assert_allclose(rec["true_residual_ratio"], 0.5 * sc.rig.condition("rig_water").residual_ratio)
    assert sim.plant_rig.creep.friction_decay == 0.8 and sc.rig.creep.friction_decay != 0.8
    # in gross slip the creep force per contact is the friction times the plant's own F_N
    slipping = np.abs(rec["true_creepage"]) > 0.5
    assert slipping.mean() > 0.3
    force = np.abs(rec["true_creep_force"][slipping])
    fn = 0.8 * sc.rig.mass.normal_force
    assert_allclose(force / (rec["true_mu"][slipping] * fn), 1.0, atol=0.03)


def test_motor_departures_change_the_plant_and_the_energy_still_balances():
    sc, sim, rec = run(
        {
            "rotor_resistance_factor": 1.3,
            "stator_resistance_factor": 1.2,
            "dead_time_voltage": 2.0,
            "magnetizing_inductance_factor": 0.9,
            "bearing_drag": 0.01,
        },
        case=3,
    )
    m, pm = sc.rig.motor, sim.plant_rig.motor
    assert pm.rotor_resistance == pytest.approx(1.3 * m.rotor_resistance)
    assert pm.magnetizing_inductance == pytest.approx(0.9 * m.magnetizing_inductance)
    e = sim.energy_balance()
    accounted = e["stator_copper"] + e["rotor_copper"] + e["kinetic"] + e["magnetic"] + e["generator"] + e["slip"]
    assert_allclose(accounted, e["electrical_input"], rtol=1e-3)
    _, _, ref = run({}, case=3)
    # the hot rotor needs more slip frequency for the same torque: the currents differ
    assert np.max(np.abs(rec["true_i_alpha"] - ref["true_i_alpha"])) > 0.1
    assert "rotor_resistance_factor=1.3" in rec.metadata["plant_departure"]


def test_departures_are_checked_by_key():
    with pytest.raises(ParameterError, match=r"\[plant\] rotor_resistance: unknown key"):
        load_scenario("ch5_water", {"plant": {"rotor_resistance": 1.2}})
    with pytest.raises(ParameterError, match="plant.normal_force_factor"):
        PlantDeparture(normal_force_factor=0.0)
    assert not PlantDeparture().any and PlantDeparture(k_a=0.5).any
    sc = load_scenario("ch5_water")
    assert plant_rig(sc.rig, PlantDeparture()) == sc.rig


def test_a_compliant_wheelset_twists_at_its_own_frequency_and_the_energy_balances():
    """The axle between the motor's side and the wheels as a torsional spring (k 1800 N m/rad, c
    0.25 N m s/rad): the wheels and the motor turn apart at the mode's frequency
    sqrt(k (1/J_wheel + 1/(J_motor i^2))) / 2 pi, the damper takes its share of the energy, and
    electrical input = losses + stored to 1e-6."""
    from adhesion.simulate import Simulator

    plant = {"wheelset_torsional_stiffness": 1800.0, "wheelset_torsional_damping": 0.25}
    sc = load_scenario("ch4_5_ukf", {"duration": 3.0, "plant": plant})
    sim = Simulator(sc)
    rec = sim.run()
    m, gear = sc.rig.mass, sc.rig.geometry.gear_ratio
    f_mode = math.sqrt(1800.0 * (1 / m.wheelset_inertia + 1 / (m.motor_inertia * gear**2))) / (2 * math.pi)
    twist_rate = np.asarray(rec["true_omega_motor"]) / gear - np.asarray(rec["true_omega_wheel"])
    assert np.max(np.abs(twist_rate)) > 0.1  # rad/s: the wheels do not follow the motor rigidly
    spectrum = np.abs(np.fft.rfft(twist_rate - twist_rate.mean()))
    freqs = np.fft.rfftfreq(len(twist_rate), 1.0 / rec.rate)
    assert freqs[np.argmax(spectrum[1:]) + 1] == pytest.approx(f_mode, rel=0.1)
    e = sim.energy_balance()
    assert e["axle_damping"] > 0
    accounted = sum(
        e[k] for k in ("stator_copper", "rotor_copper", "kinetic", "magnetic", "generator", "slip", "axle_damping")
    )
    assert_allclose(accounted, e["electrical_input"], rtol=1e-6)
    # the wheel encoder counts the wheels, not the motor's side
    ppr = sc.rig.sensors.encoder_pulses_per_rev
    counted = np.diff(np.asarray(rec["wheel_count"], float)) * 2 * math.pi / ppr * rec.rate
    assert np.mean(np.abs(counted - np.asarray(rec["true_omega_wheel"])[1:])) < np.mean(
        np.abs(counted - np.asarray(rec["true_omega_motor"])[1:] / gear)
    )
