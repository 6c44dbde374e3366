"""The demo drive: reproducible from its seed, long (it never restarts from rest), varied, and
through the estimator and re-adhesion control it raises its alarms on true low-adhesion
stretches only and never restarts its filter (benchmarks/demo_hour.py runs a whole hour)."""

import sys
from pathlib import Path

from adhesion.demo import demo_tables, low_adhesion_stretches, to_toml
from adhesion.scenario import load_scenario, scenario_dir

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def test_the_shipped_demo_is_its_generator_output():
    assert (scenario_dir() / "demo_drive.toml").read_text() == to_toml(demo_tables())
    sc = load_scenario("demo_drive")
    assert sc.duration == 8 * 3600.0
    labels = set(sc.friction.labels)
    assert labels == {"dry", "wet", "low", "very_low"}
    assert len(sc.speed_command.times) > 1000 and len(low_adhesion_stretches(demo_tables())) > 100
    # low adhesion never follows low adhesion: the rail recovers between patches
    c = list(sc.friction.labels)
    assert not any(a in ("low", "very_low") and b in ("low", "very_low") for a, b in zip(c, c[1:], strict=False))
    assert demo_tables(seed=3) != demo_tables(seed=4) and demo_tables(seed=3) == demo_tables(seed=3)


def test_ten_minutes_of_demo_alarm_on_true_low_stretches_only():
    from demo_hour import drive

    result = drive(minutes=10.0, progress=lambda *_: None)
    assert result["true low stretches"] >= 3
    assert result["filter restarts"] == []
    assert result["onsets outside a true stretch"] == []
    assert result["stretches without an alarm"] == []
    # interval-first: a word said nearly all the time, and never one that excludes the truth
    assert result["word shares"].get("unknown", 0.0) <= 0.05, result["word shares"]
    assert result["wrong word share"] <= 0.01
