import subprocess
import sys

import numpy as np

from adhesion.recording import read_recording


def run_cli(*args, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, timeout=300, check=False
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
    assert "ch4_5_ukf" in run_cli("scenarios").stdout
