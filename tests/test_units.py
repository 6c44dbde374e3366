"""Units off by a common factor, in recordings and rig files, are refused with the likely slip."""

import math

import numpy as np
import pytest

from adhesion.estimators import EstimatorSettings
from adhesion.estimators.replay import estimate_recording
from adhesion.params import ParameterError, load_rig
from adhesion.recording import Recording, RecordingError
from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from adhesion.units import RPM, check_recording_units, signal_bounds


@pytest.fixture(scope="module")
def run():
    sc = load_scenario("ch5_base", {"load": {"case": 3}, "duration": 1.0})
    return sc.rig, Simulator(sc).run()


def altered(rec, **scale):
    cols = {k: (np.asarray(v) * scale[k] if k in scale else v) for k, v in rec.columns.items()}
    return Recording(cols, rec.metadata)


def test_sound_recording_passes(run):
    rig, rec = run
    check_recording_units(rec, rig)
    b = signal_bounds(rig)
    # the bounds are physical: the rated speed is P / T, the current the torque limit's
    assert b["omega_motor"][0] == pytest.approx(3 * 750.0 / 4.78)
    assert 2.0 < b["i_alpha"][0] / 10 < 4.0


@pytest.mark.parametrize(
    ("column", "factor", "hint"),
    [("omega_motor", RPM, "rpm"), ("i_alpha", 1000.0, "milli"), ("u_beta", 1000.0, "milli"), ("t", 1000.0, "ms")],
)
def test_units_off_are_named(run, column, factor, hint):
    rig, rec = run
    with pytest.raises(RecordingError, match=rf"column '{column}'.*{hint}"):
        check_recording_units(altered(rec, **{column: factor}), rig)


def test_replay_refuses_a_recording_in_rpm(run):
    rig, rec = run
    with pytest.raises(RecordingError, match="omega_motor.*rpm rather than rad/s"):
        estimate_recording(altered(rec, omega_motor=RPM, omega_roller=RPM), rig, EstimatorSettings())


@pytest.mark.parametrize(
    ("section", "key", "value", "hint"),
    [
        ("geometry", "wheel_radius", 100.0, "milli-m"),
        ("motor", "magnetizing_inductance", 1744.0, "milli-H"),
        ("motor", "rated_power", 0.75, "kilo-W"),
        ("sampling", "rate", 10.0, "kilo-Hz"),
    ],
)
def test_rig_file_units(section, key, value, hint):
    with pytest.raises(ParameterError, match=rf"\[{section}\] {key} = {value:g}.*{hint}"):
        load_rig(overrides={section: {key: value}})
    assert math.isfinite(getattr(getattr(load_rig(), section), key))


def test_a_wheel_slipping_throughout_is_no_unit_slip():
    """Water case 4 with a plant whose curve falls faster than the rig file's: the wheel runs
    at about 9.5 times the roller's surface speed from the start, as an rpm slip would make it.
    Each speed against its own encoder's counts tells the two apart."""
    sc = load_scenario(
        "ch5_water",
        {"load": {"case": 4}, "duration": 2.0, "plant": {"residual_ratio_factor": 0.5, "friction_decay": 0.8}},
    )
    rec = Simulator(sc).run()
    assert np.median(np.abs(rec["true_creepage"])) > 1.0  # gross slip all along
    check_recording_units(rec, sc.rig)
    with pytest.raises(RecordingError, match="'omega_motor' is 9.549 times the speed of its encoder's counts"):
        check_recording_units(altered(rec, omega_motor=RPM), sc.rig)
