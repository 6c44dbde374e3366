"""Re-adhesion control in closed loop with the simulator (thesis 4.6.2 and the issue's figures)."""

import dataclasses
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
    run_closed_loop,
    settings_from_table,
    time_to_speed,
)
from adhesion.scenario import load_scenario


def rows_of(rows, prefix, at_least=1):
    """The table's rows of one quantity; there must be some (a loop over none would pass)."""
    found = [r for r in rows if r[0].strip().startswith(prefix)]
    assert len(found) >= at_least, f"{len(found)} rows of {prefix!r} in {[r[0] for r in rows]}"
    return found


@pytest.fixture(scope="module")
def ch4_5():
    sc = load_scenario("ch4_5_ukf")
    return (sc, *compare_control(sc))


def test_thesis_4_6_2(ch4_5):
    sc, without, with_, rows = ch4_5
    peak_w, peak_c = rows_of(rows, "peak creepage")[0][1:]
    assert peak_w > 20.0  # tens of per cent without control (thesis: up to 40 %)
    assert peak_c < 5.5
    # ch4_5 has two low-adhesion slips (from 4.5 s and 7.0 s): both must be in the table
    for _, w, c in rows_of(rows, "adhesion utilisation", at_least=2):
        assert c >= 0.90 and c > w
    for _, w, c in rows_of(rows, "|creepage - optimum|", at_least=2):
        assert c <= 1.5 < w
    # the roller gets to its speed sooner after the step into low adhesion, and brakes sooner
    t_w = dict(time_to_speed(without, sc))
    t_c = dict(time_to_speed(with_, sc))
    assert t_c[4.5] < t_w[4.5]
    assert t_c[7.0] < t_w[7.0]
    # the limit did the work: it bound the speed controller's command for a good part of the slips
    binding = np.isclose(np.abs(with_["t_e_command"]), with_["torque_limit"], rtol=1e-9, atol=1e-9)
    t = with_["t"]
    assert binding[(t > 4.5) & (t < 6.0)].mean() > 0.2  # measured 0.27
    assert np.all(np.isinf(without["torque_limit"]))


@pytest.mark.parametrize("scenario, case", [("ch5_water", 4), ("ch5_oil", 4)])
def test_water_and_oil_programmes(scenario, case):
    sc = load_scenario(scenario, {"load": {"case": case}, "duration": 8.0})
    without, with_, rows = compare_control(sc)
    peak_w, peak_c = rows_of(rows, "peak creepage")[0][1:]
    assert peak_w > 50.0 and peak_c <= 5.5  # thesis: at most 5.5 %
    for _, w, c in rows_of(rows, "adhesion utilisation"):
        assert c >= 0.95 > w
    for _, _, c in rows_of(rows, "|creepage - optimum|"):
        assert c <= 1.5


def test_braking_stops_sooner():
    sc = load_scenario("braking_low")
    without, with_, rows = compare_control(sc)
    assert np.min(without["true_creepage"]) < -0.3  # the wheel slides without control
    assert np.min(with_["true_creepage"]) > -0.055
    assert dict(time_to_speed(with_, sc))[0.5] < dict(time_to_speed(without, sc))[0.5]
    for _, w, c in rows_of(rows, "adhesion utilisation"):
        assert c >= 0.9 > w


def test_oil_patch_at_full_torque_neither_oscillates_nor_loses_the_wheel():
    sc = load_scenario("oil_patch")
    _, with_, _ = compare_control(sc)
    t = with_["t"]
    g = with_["true_creepage"]
    assert np.max(np.abs(g)) < 0.05
    on_oil = (t > 5.3) & (t < 8.0)
    assert np.max(np.abs(g[on_oil])) < 0.02
    # the limit settles: over the patch it moves smoothly (total variation of a few N m)
    lim = with_["torque_limit"][on_oil]
    assert np.sum(np.abs(np.diff(lim))) < 5.0
    # and after the patch the torque comes back as the belief widens
    assert with_["torque_limit"][t > 9.9][0] > with_["torque_limit"][(t > 7.9) & (t < 8.0)][0]


def test_no_estimate_holds_the_safe_limit():
    sc = load_scenario("ch4_5_ukf", {"duration": 5.0})
    settings = ReadhesionSettings()

    def lose_estimate(t, latest):
        return Latest() if t > 4.4 else latest

    rec = run_closed_loop(sc, settings=settings, estimate_fault=lose_estimate)
    t = rec["t"]
    late = t > 4.45
    assert np.all(rec["control_status"][late] == STATUS_CODE["safe: no estimate"])
    ctrl = ReadhesionController(sc.rig, settings)
    safe = ctrl.update(5.0, Latest())
    assert ctrl.status == "safe: no estimate"
    assert np.allclose(rec["torque_limit"][late], safe)
    assert safe < 0.7  # the torque of the peak force at mu0 = 0.03
    assert np.all(np.abs(rec["true_t_e"][late & (t > 4.5)]) <= safe + 0.05)


def test_stale_and_nan_estimates():
    sc = load_scenario("ch4_5_ukf")
    ctrl = ReadhesionController(sc.rig, ReadhesionSettings(stale_after=0.05))
    good = Latest(t=1.0, mu0=0.3, mu0_std=0.01, creepage=0.001, t_e=2.0, omega_motor=60.0, omega_roller=10.0,
                  residual_ratio=0.3, condition="wet")  # fmt: skip
    high = ctrl.update(1.01, good)
    assert ctrl.status == "estimate" and high > 3.0
    assert ctrl.update(1.2, good) < 0.7 and ctrl.status == "safe: stale"
    nan = dataclasses.replace(good, t=1.2, mu0=math.nan)
    assert ctrl.update(1.2, nan) < 0.7 and ctrl.status == "safe: no estimate"
    degraded = dataclasses.replace(good, t=1.2, degraded=True)
    assert ctrl.update(1.2, degraded) < 0.7 and ctrl.status == "safe: degraded"
    # beyond the optimum creepage the limit is cut, down to nothing in gross slip
    slipping = dataclasses.replace(good, t=1.25, creepage=0.5)
    assert ctrl.update(1.25, slipping) == 0.0


def test_settings_out_of_range_are_refused_by_key():
    with pytest.raises(ParameterError, match="readhesion.kp"):
        ReadhesionSettings(kp=-1.0)
    with pytest.raises(ParameterError, match=r"\[readhesion\] safe_mu0: must lie in \[0.001, 1\], got 0.0"):
        settings_from_table({"safe_mu0": 0.0})
    with pytest.raises(ParameterError, match=r"\[readhesion\] period: expected a number"):
        settings_from_table({"period": "fast"})
    with pytest.raises(ParameterError, match=r"\[readhesion\] gain: unknown key"):
        settings_from_table({"gain": 1.0})
    assert settings_from_table({"ki": 10, "enabled": False}).ki == 10.0


def test_compare_control_command(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "services", "compare-control", "oil_patch", "--duration", "6.5", "--out",
         str(tmp_path)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "peak creepage" in proc.stdout
    assert (tmp_path / "oil_patch_control.png").stat().st_size > 50_000
    assert (tmp_path / "oil_patch_control.csv").read_text().startswith("quantity,without_control,with_control")
    bad = tmp_path / "c.toml"
    bad.write_text("[readhesion]\nki = -3\n")
    proc = subprocess.run(
        [sys.executable, "-m", "services", "compare-control", "oil_patch", "--config", str(bad)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 2 and "c.toml: [readhesion] ki: must lie in [0, 10000], got -3.0" in proc.stderr
