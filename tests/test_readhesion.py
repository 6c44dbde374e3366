"""Re-adhesion control in closed loop with the simulator: the drive's slip loop under the
estimator's set point, commands arriving late as over the bus (thesis 4.6.2, issue 14)."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from adhesion.estimators.online import Latest
from adhesion.params import ParameterError
from adhesion.readhesion import (
    STATUS_CODE,
    ReadhesionController,
    ReadhesionSettings,
    compare_control,
    control_metrics,
    run_closed_loop,
    settings_from_table,
    time_to_speed,
)
from adhesion.recording import Recording
from adhesion.scenario import load_scenario
from adhesion.slip import SlipLoopSettings, safe_torque_limit

DELAY = 0.02  # s: the issue's 20 ms from samples to command


@pytest.fixture(scope="module")
def ch4_5():
    sc = load_scenario("ch4_5_ukf")
    return (sc, *compare_control(sc, delay=DELAY))


def test_thesis_4_6_2_with_commands_20_ms_late(ch4_5):
    sc, runs, metrics, _ = ch4_5
    without, with_, alone = metrics["without"], metrics["with"], metrics["fallback"]
    assert without["peak_creepage"] > 0.2  # tens of per cent without control (thesis: up to 40 %)
    assert without["gross_slip_s"] > 0.3  # and the wheel runs away
    assert with_["peak_creepage"] <= 0.05 and with_["gross_slip_s"] <= 0.01
    assert with_["utilisation"] >= 0.9 > without["utilisation"]
    assert with_["from_optimum_points"] <= 1.5 < without["from_optimum_points"]
    # the estimator absent: the slip loop alone still holds the wheel
    assert alone["peak_creepage"] <= 0.10 and alone["gross_slip_s"] <= 0.1
    # the roller gets to its speed sooner after the step into low adhesion, and brakes faster
    # after the step down at 7.0 s (0.5 s before the end: neither gets there)
    assert dict(time_to_speed(runs["with"], sc))[4.5] < dict(time_to_speed(runs["without"], sc))[4.5]
    g = sc.rig.geometry
    target = g.wheel_radius * float(sc.speed_command.at(7.4)) / g.gear_ratio
    off = {m: abs(g.roller_radius * runs[m]["true_omega_roller"][-1] - target) for m in ("without", "with")}
    assert off["with"] < off["without"]
    assert np.all(np.isinf(runs["without"]["torque_limit"]))
    # on the low patch the set point in force came from the estimate, near the optimum there
    rec = runs["with"]
    t = rec["t"]
    patch = (t > 4.7) & (t < 5.0)
    on_estimate = rec["control_status"] == STATUS_CODE["estimate"]
    assert on_estimate[patch].mean() > 0.8
    assert np.all(np.abs(rec["creepage_setpoint"][patch & on_estimate] - 0.018) < 0.005)


@pytest.mark.parametrize("scenario, case", [("ch5_water", 4), ("ch5_oil", 4)])
def test_water_and_oil_programmes(scenario, case):
    sc = load_scenario(scenario, {"load": {"case": case}, "duration": 8.0})
    _, metrics, _ = compare_control(sc, delay=DELAY, modes=("without", "with"))
    assert metrics["without"]["peak_creepage"] > 0.5
    assert metrics["with"]["peak_creepage"] <= 0.055  # thesis: at most 5.5 %
    assert metrics["with"]["utilisation"] >= 0.95 > metrics["without"]["utilisation"]
    assert metrics["with"]["from_optimum_points"] <= 2.0


def test_braking_low_limits_the_slide():
    sc = load_scenario("braking_low")
    runs, metrics, _ = compare_control(sc, delay=DELAY)
    assert np.min(runs["without"]["true_creepage"]) < -0.3  # the wheel slides without control
    assert np.min(runs["with"]["true_creepage"]) > -0.05
    assert dict(time_to_speed(runs["with"], sc))[0.5] < dict(time_to_speed(runs["without"], sc))[0.5]
    assert metrics["with"]["utilisation"] >= 0.9 > metrics["without"]["utilisation"]
    assert metrics["fallback"]["peak_creepage"] <= 0.10


def test_oil_patch_at_full_torque_with_late_commands():
    sc = load_scenario("oil_patch")
    _, metrics, _ = compare_control(sc, delay=DELAY)
    assert metrics["with"]["peak_creepage"] < 0.05 and metrics["with"]["utilisation"] >= 0.9
    assert metrics["fallback"]["peak_creepage"] < 0.10 and metrics["fallback"]["gross_slip_s"] <= 0.1


def test_longer_delays_move_only_the_set_point():
    """The cut is local: 0, 20 and 60 ms of delay give nearly the same peak creepage."""
    sc = load_scenario("oil_patch", {"duration": 6.0})
    peaks = [compare_control(sc, delay=d, modes=("with",))[1]["with"]["peak_creepage"] for d in (0.0, 0.02, 0.06)]
    assert max(peaks) <= 0.05 and max(peaks) - min(peaks) < 0.01


def test_lost_estimates_fall_back_to_the_slip_loop_not_to_no_limit():
    sc = load_scenario("ch4_5_ukf", {"duration": 5.5})

    def lose_estimate(t, latest):
        return Latest() if t > 4.4 else latest

    rec = run_closed_loop(sc, estimate_fault=lose_estimate, delay=DELAY)
    t = rec["t"]
    late = t > 4.45
    assert np.all(rec["control_status"][late] == STATUS_CODE["fallback: no estimate"])
    assert np.all(rec["creepage_setpoint"][late] == SlipLoopSettings().fallback_creepage)
    assert np.all(np.isfinite(rec["torque_limit"]))
    # the low patch from 4.5 s is met by the loop alone: no run-away
    assert np.max(np.abs(rec["true_creepage"][late & (np.abs(rec["true_speed"]) > 0.3)])) < 0.10


def test_commands_that_stop_lapse_to_the_fallback():
    sc = load_scenario("ch4_5_ukf", {"duration": 5.0})
    never = dataclasses.replace(ReadhesionSettings(), command_timeout=0.05)
    rec = run_closed_loop(sc, settings=never, delay=10.0)  # every command arrives after the run
    assert np.all(rec["control_status"] == STATUS_CODE["fallback: no command"])
    assert np.all(rec["creepage_setpoint"] == SlipLoopSettings().fallback_creepage)


def test_the_command_from_stale_nan_degraded_and_unknown_estimates():
    sc = load_scenario("ch4_5_ukf")
    ctrl = ReadhesionController(sc.rig, ReadhesionSettings(stale_after=0.05, smoothing=0.0))
    good = Latest(t=1.0, mu0=0.3, mu0_std=0.01, creepage=0.001, t_e=2.0, omega_motor=60.0, omega_roller=10.0,
                  residual_ratio=0.2, condition="wet")  # fmt: skip
    cmd = ctrl.command(1.01, good)
    assert cmd.status == "estimate" and cmd.t == 1.0
    # wet at 2 m/s: the optimum creepage of Polach's curve, and a ceiling above the peak's torque
    assert 0.035 < cmd.creepage_setpoint < 0.055 and 3.0 < cmd.torque_limit <= sc.rig.motor.torque_limit
    drive_max = sc.rig.motor.torque_limit
    for latest, t, status in (
        (good, 1.2, "fallback: stale"),
        (dataclasses.replace(good, t=1.2, mu0=math.nan), 1.2, "fallback: no estimate"),
        (dataclasses.replace(good, t=1.2, degraded=True), 1.2, "fallback: degraded"),
        (dataclasses.replace(good, t=1.2, condition="unknown"), 1.2, "fallback: unexcited"),
    ):
        cmd = ctrl.command(t, latest)
        assert cmd.status == status and math.isnan(cmd.creepage_setpoint) and cmd.torque_limit == drive_max


def test_settings_out_of_range_are_refused_by_key():
    with pytest.raises(ParameterError, match="readhesion.ceiling_margin"):
        ReadhesionSettings(ceiling_margin=0.5)
    with pytest.raises(ParameterError, match=r"\[readhesion\] safe_mu0: must lie in \[0.001, 1\], got 0.0"):
        settings_from_table({"safe_mu0": 0.0})
    with pytest.raises(ParameterError, match=r"\[readhesion\] stale_after: expected a number"):
        settings_from_table({"stale_after": "fast"})
    with pytest.raises(ParameterError, match=r"\[readhesion\] gain: unknown key"):
        settings_from_table({"gain": 1.0})
    assert settings_from_table({"creepage_ratio": 0.8, "enabled": False}).creepage_ratio == 0.8
    with pytest.raises(ParameterError, match="slip_loop.ki"):
        SlipLoopSettings(ki=-1.0)


def test_compare_control_command(tmp_path):
    out = tmp_path / "oil.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services", "compare-control", "oil_patch", "--duration", "6.5", "--out",
         str(tmp_path), "--delay", "0.02", "--json", str(out)],
        capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "peak creepage" in proc.stdout
    assert (tmp_path / "oil_patch_control.png").stat().st_size > 50_000
    assert (tmp_path / "oil_patch_control.csv").read_text().startswith("quantity,without,with,fallback")
    doc = json.loads(out.read_text())
    assert doc["delay_s"] == 0.02 and set(doc["configurations"]) == {"without", "with", "fallback"}
    for row in doc["configurations"].values():
        assert set(row) == {"peak_creepage", "gross_slip_s", "utilisation", "from_optimum_points"}
        assert 0.0 <= row["peak_creepage"] < 2.5
    bad = tmp_path / "c.toml"
    bad.write_text("[slip_loop]\nki = -3\n")
    proc = subprocess.run(
        [sys.executable, "-m", "services", "compare-control", "oil_patch", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 2 and "c.toml: [slip_loop] ki: must lie in [0, 100000], got -3.0" in proc.stderr
    for delay in ("-0.01", "nan"):
        proc = subprocess.run(
            [sys.executable, "-m", "services", "compare-control", "oil_patch", "--delay", delay],
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        assert proc.returncode == 2 and f"--delay {float(delay)}: expected seconds in [0, 10)" in proc.stderr


def test_compare_control_json_of_a_programme_that_never_slips(tmp_path):
    """No slip episode, so no window to average utilisation over: null in the JSON, not a crash."""
    out = tmp_path / "base.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services", "compare-control", "ch5_base", "--set", "load.case=3", "--duration", "2",
         "--out", str(tmp_path), "--json", str(out)],
        capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["configurations"]["with"]["utilisation"] is None
    assert 0.0 <= doc["configurations"]["with"]["peak_creepage"] < 0.01


def _held(sc, creepage, speed=2.0, duration=0.5, condition="rig_oil"):
    """A synthetic run: the wheel held at ``creepage`` on the plant's curve, at ``speed`` m/s."""
    from adhesion.contact import CreepModel

    g, c = sc.rig.geometry, sc.rig.condition(condition)
    t = np.arange(0.0, duration, 1e-4)
    gam = np.broadcast_to(np.asarray(creepage, float), t.shape)
    roller = np.full(t.size, speed / g.roller_radius)
    wheel = speed * (1 + gam) / g.wheel_radius
    v = 0.5 * (g.wheel_radius * wheel + speed)
    force = CreepModel(sc.rig).force(gam, v, c.mu0, c.residual_ratio)
    return Recording({"t": t, "true_speed": v, "true_creepage": gam, "true_omega_wheel": wheel,
                      "true_omega_roller": roller, "true_creep_force": force, "true_mu0": np.full(t.size, c.mu0),
                      "true_residual_ratio": np.full(t.size, c.residual_ratio)})  # fmt: skip


def test_a_wheel_held_on_the_flat_top_is_not_gross_slip_a_run_away_is():
    """On oil the peak is at 1.5 % and the curve is flat to 10 %: a loop that holds 5 % keeps
    over 95 % of the peak force. Gross slip is counted where the force is lost, not past a
    multiple of the optimum creepage."""
    sc = load_scenario("ch5_oil")
    none = np.zeros(5000, bool)
    held = control_metrics(_held(sc, 0.05), sc.rig, none)
    assert held["gross_slip_s"] == 0.0 and held["peak_creepage"] == pytest.approx(0.05 / 1.025, rel=0.01)
    away = control_metrics(_held(sc, 0.5, duration=0.3), sc.rig, none)
    assert away["gross_slip_s"] == pytest.approx(0.3, abs=1e-3)


def test_a_spin_in_the_crawl_band_is_scored_against_the_crawl_speed():
    """At 0.1 m/s the creepage of a 0.1 m/s slip is 100 %, and at standstill 0/0: it is counted
    as the slip velocity over 0.3 m/s, so a spin at start-up is neither hidden nor infinite."""
    sc = load_scenario("ch5_oil")
    m = control_metrics(_held(sc, 1.0, speed=0.05, duration=0.2), sc.rig, np.zeros(2000, bool))
    assert m["peak_creepage"] == pytest.approx(0.05 / 0.3, rel=0.01)


def test_with_the_estimator_beats_the_loop_alone_where_its_estimate_is_definite():
    """Wet at speed, the optimum (about 4 %) is far from the fallback's 2 %: the estimate's set
    point uses more of the peak and works nearer it."""
    sc = load_scenario("ch5_water", {"load": {"case": 4}, "duration": 8.0})
    _, metrics, _ = compare_control(sc, delay=DELAY, modes=("without", "with", "fallback"))
    with_, alone = metrics["with"], metrics["fallback"]
    assert with_["from_optimum_points"] < alone["from_optimum_points"] - 0.2
    assert with_["utilisation"] >= alone["utilisation"] - 0.005


def test_with_the_estimator_is_no_worse_than_the_loop_alone_where_it_knows_little():
    """After the oil patch's first cut the estimate is barely excited and the loop holds its
    fallback: the estimator must not make it worse."""
    sc = load_scenario("oil_patch", {"duration": 6.0})
    _, metrics, _ = compare_control(sc, delay=DELAY, modes=("without", "with", "fallback"))
    with_, alone = metrics["with"], metrics["fallback"]
    assert with_["utilisation"] >= alone["utilisation"] - 0.01
    assert with_["gross_slip_s"] <= alone["gross_slip_s"] + 0.01
    assert with_["peak_creepage"] <= alone["peak_creepage"] + 0.005


def test_a_roller_encoder_that_fails_reaches_the_drive_and_its_fail_safe_holds():
    """The roller encoder stops through the low patch: the drive's slip loop finds it silent,
    holds the safe limit (never "no limit"), the wheel does not run away, and the loop takes
    over again once it counts."""
    sc = load_scenario(
        "ch4_5_ukf", {"duration": 6.0, "sensors": {"roller_encoder_loss_start": 4.3, "roller_encoder_loss_end": 5.0}}
    )
    rec = run_closed_loop(sc, delay=DELAY)
    t = rec["t"]
    safe = safe_torque_limit(sc.rig)
    assert np.all(np.isfinite(rec["torque_limit"]))
    assert np.all(rec["torque_limit"][(t > 4.36) & (t < 5.0)] <= safe + 1e-9)
    assert control_metrics(rec, sc.rig, np.zeros(t.size, bool))["gross_slip_s"] <= 0.05
    assert np.max(rec["torque_limit"][t > 5.3]) > 2 * safe
