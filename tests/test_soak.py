"""Soak: 8 axles at 10 kHz through router, estimator services and API for 2 minutes (the
benchmark script runs longer). The books must balance whatever the machine's speed: no batch
lost, duplicated or reordered, every sample the estimators took in estimated (or shed and
counted, if they fell behind by over their max_lag), every estimate
published stored by the API, every service alive. Latency and memory are printed, not asserted
(timing belongs in benchmarks/). The soak runs as its own process, as a user runs it: inside
the test runner's large heap its sources would share the interpreter with everything the
earlier tests left behind."""

import json
import subprocess
import sys
from pathlib import Path

SOAK = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"


def test_soak_8_axles_10khz_two_minutes(tmp_path, capsys):
    out = tmp_path / "soak.json"
    args = ["--axles", "8", "--minutes", "2", "--json", str(out), "--plot", str(tmp_path / "soak.png")]
    done = subprocess.run([sys.executable, str(SOAK), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    r = json.loads(out.read_text())
    with capsys.disabled():
        print("\nsoak:", {k: round(v, 2) if isinstance(v, float) else v for k, v in r.items()})
    assert r["services_alive"] and r["axles_reporting"] == 8
    assert r["batches_lost"] == 0 and r["batches_duplicated"] == 0 and r["batches_reordered"] == 0
    # every sample taken in is estimated, or shed and counted (an estimator over 1 s behind)
    assert r["samples_estimated"] + r["samples_shed"] == r["samples_in"] > 0.25 * r["samples_published"]
    assert r["estimates_stored"] == r["estimates_published"] > 0
    assert r["commands_received"] > 0 and r["cpu_estimators_cores"] > 0
    assert (tmp_path / "soak.png").stat().st_size > 10_000


def _soak_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("soak_benchmark", SOAK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_each_further_axle_is_the_extra_cores_over_the_extra_axles():
    soak = _soak_module()

    def row(axles, processes, cores, **over):
        return {
            "axles": axles,
            "estimator_processes": processes,
            "cpu_estimators_cores": cores,
            "axles_served_end": axles,
            "work_lowered_events": 0,
            "batches_shed": 0,
        } | over

    rows = [
        row(8, 2, 0.6),
        row(1, 1, 0.13),
        row(16, 2, 1.0),
        row(4, 2, 0.36),
        row(32, 2, 1.9, batches_shed=5),  # shed: not at the work configured
        row(64, 2, 1.9, axles_served_end=40),
    ]
    steps = soak.marginal_costs(rows)
    # 1 -> 4 adds a process: not a step; 16 -> 32 and 32 -> 64 left out with their soaks
    assert [(s["from_axles"], s["to_axles"]) for s in steps] == [(4, 8), (8, 16)]
    assert steps[0]["cores_per_axle"] == (0.6 - 0.36) / 4
    assert abs(steps[1]["us_per_sample"] - 1e6 * 0.05 / 1e4) < 1e-9  # 0.05 cores an axle = 5 us a 10 kHz sample
    assert "4 -> 8: 6.00" in soak.describe_marginal(steps)
