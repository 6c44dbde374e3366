import subprocess
import sys

import numpy as np
import pytest

from adhesion.detect import word_excludes
from adhesion.recording import read_recording


def run_cli(*args, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "services", *args], capture_output=True, text=True, timeout=300, check=False
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_simulate_writes_recording_summary_and_plot(tmp_path):
    out, plot = tmp_path / "r.csv", tmp_path / "r.png"
    proc = run_cli(
        "simulate", "ch5_water", "--duration", "1.0", "--set", "load.case=4", "--out", str(out), "--plot", str(plot)
    )
    assert "peak creepage" in proc.stdout and "time in gross slip" in proc.stdout
    assert "energy balance" in proc.stdout
    rec = read_recording(out)
    assert len(rec) == 10_001
    assert np.max(rec["true_creepage"]) > 0.1
    assert plot.stat().st_size > 20_000


def test_rig_overrides_from_the_command_line(tmp_path):
    out = tmp_path / "b.parquet"
    run_cli(
        "simulate",
        "ch5_base",
        "--duration",
        "0.2",
        "--motor",
        "motor_b",
        "--rig-set",
        "mass.normal_force=300",
        "--sample-rate",
        "2000",
        "--quiet",
        "--out",
        str(out),
    )
    rec = read_recording(out)
    assert rec.rate == 2000.0 or abs(rec.rate - 2000.0) < 1e-6


def test_bad_input_exits_2_with_the_key():
    proc = run_cli("simulate", "ch5_base", "--set", "load.case=12", check=False)
    assert proc.returncode == 2
    assert "[load].case" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_cli("simulate", "ch5_base", "--rig-set", "motor.pole_pairs=2.5", check=False)
    assert proc.returncode == 2 and "[motor] pole_pairs: expected an integer" in proc.stderr


def test_rig_and_scenarios_commands():
    proc = run_cli("rig")
    assert "a = 0.506 mm, b = 0.472 mm" in proc.stdout
    assert "Kalker c11          4.40" in proc.stdout
    # the list reads each file's own duration: the same as the loaded programme's
    from adhesion.scenario import load_scenario
    from adhesion.vehicle_sim import load_vehicle_scenario

    listed = {line.split()[0]: float(line.split()[1]) for line in run_cli("scenarios").stdout.splitlines()}
    assert "ch4_5_ukf" in listed and "vehicle_autumn" in listed
    for name, duration in listed.items():
        load = load_vehicle_scenario if name.startswith("vehicle_") else load_scenario
        assert load(name).duration == pytest.approx(duration, abs=0.05), name


def test_replay_and_identify_commands(tmp_path):
    rec_path, est_path, plot = tmp_path / "r.parquet", tmp_path / "e.csv", tmp_path / "fit.png"
    run_cli("simulate", "ch5_water", "--duration", "6", "--set", "load.case=3", "--quiet", "--out", str(rec_path))
    proc = run_cli("replay", str(rec_path), "--measurements", "z2", "--rate", "100", "--out", str(est_path), "--quiet")
    assert "roller angle        from encoder counts" in proc.stdout
    est = read_recording(est_path, required=["t", "mu0", "mu0_std", "condition"])
    assert 590 <= len(est) <= 610  # 100 Hz over 6 s
    truth = np.interp(est["t"], (rec := read_recording(rec_path))["t"], rec["true_mu0"])
    assert not word_excludes(est["condition"], truth).any()  # no word rules out the true (low) contact
    said = est["condition"][est["t"] > 0.3] != "unknown"
    assert said.mean() > 0.95  # and after the warm-up a word is said
    proc = run_cli("identify", str(est_path), "--plot", str(plot))
    mu0 = float(proc.stdout.split("mu0")[1].split()[0])
    assert abs(mu0 - 0.08) < 0.02
    assert plot.stat().st_size > 20_000


def test_replay_without_the_roller_speed(tmp_path):
    """z3 through the command line: the recording's metadata says the load resistance (1 ohm),
    the roller's speed comes with its sigma, the gross slip reads as low adhesion; a negative
    resistance given by hand is refused with its name."""
    rec_path, est_path = tmp_path / "r.parquet", tmp_path / "e.parquet"
    run_cli("simulate", "ch5_water", "--duration", "3", "--set", "load.case=4", "--quiet", "--out", str(rec_path))
    run_cli("replay", str(rec_path), "--measurements", "z3", "--rate", "100", "--out", str(est_path), "--quiet")
    est = read_recording(est_path, required=["t", "omega_roller", "omega_roller_std", "creepage_std", "mu0_low"])
    rec = read_recording(rec_path)
    late = est["t"] > 0.5
    truth = np.interp(est["t"], rec["t"], rec["true_omega_roller"])
    assert np.all(np.abs(est["omega_roller"] - truth)[late] <= 2 * est["omega_roller_std"][late])
    # in gross slip the friction at the slip velocity is told and mu0 is open over D: the words
    # admit the true (low) contact and rule out a dry one
    mu0 = np.interp(est["t"], rec["t"], rec["true_mu0"])
    assert not word_excludes(est["condition"][late], mu0[late]).any()
    assert np.mean(word_excludes(est["condition"][late], np.full(late.sum(), 0.5))) > 0.95
    proc = run_cli("replay", str(rec_path), "--measurements", "z3", "--load-resistance", "-1", check=False)
    assert proc.returncode == 2 and "load_resistance" in proc.stderr


def test_replay_refuses_a_recording_without_the_signal(tmp_path):
    rec_path = tmp_path / "r.csv"
    run_cli("simulate", "ch5_oil", "--duration", "0.3", "--set", 'sensors.unmeasured=["t_load"]', "--quiet",
            "--out", str(rec_path))  # fmt: skip
    proc = run_cli("replay", str(rec_path), "--measurements", "z1", check=False)
    assert proc.returncode == 2
    assert "z1 needs 't_load'" in proc.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("t,i_alpha,i_beta,u_alpha,u_beta,omega_motor\n0,1,1,1,1,1\n0,1,1,1,1,1\n")
    proc = run_cli("replay", str(bad), check=False)
    assert proc.returncode == 2 and "row 2, column 't'" in proc.stderr


def test_evaluate_quick(tmp_path):
    out = tmp_path / "eval"
    run_cli("evaluate", "--quick", "--conditions", "water", "--cases", "1", "--out", str(out), "--quiet")
    report = (out / "report.md").read_text()
    for section in (
        "Table 5-2",
        "Table 5-3",
        "Errors against the simulator's truth",
        "Figure 5-5",
        "thesis 4.3",
        "the mismatch suite",
    ):
        assert section in report
    assert (out / "fig_4_11_to_4_14.png").stat().st_size > 50_000
    assert (out / "reliability.png").stat().st_size > 10_000
    rows = (out / "calibration.csv").read_text().splitlines()
    assert rows[0].startswith("recording,family,definite share,coverage 2 sigma") and len(rows) >= 13
    assert (out / "table_5_2.csv").read_text().startswith("condition,case 1")


def test_vehicle_simulate_and_replay_through_the_command_line(tmp_path):
    """A vehicle programme simulated to a file and replayed: the car's speed, the leaf film
    mapped where it lies, the estimates written and read back, both plots drawn."""
    rec_path, est_path = tmp_path / "car.parquet", tmp_path / "car-est.csv"
    proc = run_cli("simulate", "vehicle_autumn", "--duration", "30", "--out", str(rec_path), "--quiet",
                   "--plot", str(tmp_path / "sim.png"))  # fmt: skip
    assert "axle 1" in proc.stdout and "all together 0.0 s" in proc.stdout
    rec = read_recording(rec_path, required=("t", "axle1_i_alpha", "gps_speed", "true_speed"))
    assert rec.metadata["kind"] == "vehicle" and rec.metadata["gradient_km"] == "0,3.6"
    proc = run_cli("replay", str(rec_path), "--out", str(est_path), "--plot", str(tmp_path / "est.png"))
    assert "car sensors used    GPS, radar, accelerometer" in proc.stdout
    line = next(x for x in proc.stdout.splitlines() if x.startswith("low adhesion"))
    start, end = (float(v) for v in line.split("km ")[1].split(":")[0].split(" - "))
    assert abs(start - 3.20) < 0.02 and abs(end - 3.45) < 0.02
    est = read_recording(est_path, required=("t", "speed", "speed_std", "axle1_low_adhesion", "axle4_mu0_low"))
    i = np.searchsorted(rec["t"], est["t"])
    assert np.sqrt(np.mean((est["speed"] - rec["true_speed"][i]) ** 2)) < 0.05
    assert (tmp_path / "sim.png").stat().st_size > 30_000 and (tmp_path / "est.png").stat().st_size > 30_000
    # the vehicle file as given and changed; a key it does not have is named
    proc = run_cli("replay", str(rec_path), "--vehicle", "four-axle-emu", "--set", "body.mass=46000")
    assert "low adhesion        km 3.2" in proc.stdout
    proc = run_cli("replay", str(rec_path), "--set", "body.mas=46000", check=False)
    assert proc.returncode == 2 and "mas" in proc.stderr and "body" in proc.stderr
    proc = run_cli("scenarios")
    assert "vehicle_all_axles_slip" in proc.stdout and "ch5_base" in proc.stdout


def test_up_refuses_ports_it_cannot_use_before_starting_anything():
    """A port out of range, given twice, or taken on 127.0.0.1: one line naming the option, exit
    2, and no service started (the stack would otherwise restart one that cannot bind)."""
    import socket

    proc = run_cli("up", "--api-port", "99999", check=False)
    assert proc.returncode == 2 and "--api-port 99999: a TCP port is 1 to 65535" in proc.stderr
    assert "estimator" not in proc.stdout  # nothing waited for, nothing started
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = run_cli("up", "--zenoh-port", str(port), check=False)
        assert proc.returncode == 2 and f"--zenoh-port {port}: cannot listen on 127.0.0.1" in proc.stderr
    proc = run_cli("up", "--zenoh-port", "47001", "--api-port", "47001", check=False)
    assert proc.returncode == 2 and "--api-port 47001: also given as --zenoh-port" in proc.stderr
