import math

import numpy as np
import pytest

from adhesion.params import ParameterError
from adhesion.scenario import list_scenarios, load_scenario


def test_shipped_scenarios_load():
    names = list_scenarios()
    assert {"ch4_3_vhz", "ch4_4_ekf", "ch4_5_ukf", "ch5_base", "ch5_water", "ch5_oil"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.duration > 0 and sc.n_samples > 1000


@pytest.mark.parametrize(
    "condition, cases",
    [
        ("base", [math.inf, 3.0, 1.5, 1.0, 0.0]),
        ("water", [math.inf, 4.5, 3.0, 1.5, 1.0]),
        ("oil", [math.inf, 7.0, 4.5, 3.0, 1.5]),
    ],
)
def test_table_5_1_load_cases(condition, cases):
    for case, r in enumerate(cases):
        sc = load_scenario(f"ch5_{condition}", {"load": {"case": case}})
        assert sc.load_resistance.values[0] == r
        assert sc.friction.labels == (f"rig_{condition}",)


def test_programmes_of_the_thesis():
    sc = load_scenario("ch4_5_ukf")
    assert sc.speed_command.at(1.0) == pytest.approx(30 * math.pi)
    assert sc.speed_command.at(7.2) == pytest.approx(20 * math.pi)
    assert tuple(sc.friction.at(3.0)) == (0.30, 0.20)
    assert sc.friction.at(0.2)[0] == 0.4
    coeff, torque = sc.load_programmes()
    # 7 % gradient: R_r n_c F_N sin(atan(0.07))
    assert torque.at(1.0) == pytest.approx(0.2 * 2 * 284.45 * math.sin(math.atan(0.07)))
    assert torque.at(5.0) == pytest.approx(0.2 * 2 * 284.45 * math.sin(math.atan(0.02)))
    assert np.all(coeff.values == 0)


@pytest.mark.parametrize(
    "override, message",
    [
        ({"friction": {"times": [0.0], "conditions": ["dyr"]}}, r"conditions\[0\]: unknown condition 'dyr'"),
        (
            {"speed_command": {"times": [0.0, 1.0, 1.0], "values_over_pi": [1, 2, 3]}},
            r"times\[2\]: times must increase",
        ),
        ({"speed_command": {"times": [0.0], "values_over_pi": [1, 2]}}, "1 times but 2 values"),
        ({"load": {"case": 7}}, r"\[load\].case: expected an integer from 0 to 4"),
        ({"duration": -1.0}, "duration: must be positive"),
        ({"sample_rate": "fast"}, "sample_rate: expected a number"),
        ({"sensors": {"unmeasured": ["i_alpha"]}}, r"\[sensors\] unmeasured: 'i_alpha' is not one of omega_roller"),
        ({"control": {"speed_gain": 1.0}}, r"\[control\] speed_gain: unknown key"),
        ({"rig": {"overrides": {"mass": {"roller_inertia": 0.0}}}}, r"\[mass\] roller_inertia: must be positive"),
        ({"friction_programme": 1}, "friction_programme: unknown key"),
    ],
)
def test_bad_scenarios_name_the_key(override, message):
    with pytest.raises(ParameterError, match=message):
        load_scenario("ch5_base", override)


def test_unknown_scenario_lists_the_shipped_ones():
    with pytest.raises(ParameterError, match="shipped: .*ch5_base"):
        load_scenario("no_such_programme")
    # the vehicle's too, and the one meant where a letter slipped
    with pytest.raises(ParameterError, match=r"did you mean 'vehicle_autumn'\?.*vehicle_sensor_dropouts"):
        load_scenario("vehicle_autumm")


def test_scenario_file_with_its_own_rig(tmp_path, rig_text):
    (tmp_path / "my-rig.toml").write_text(rig_text.replace("normal_force = 284.45", "normal_force = 350.0"))
    (tmp_path / "s.toml").write_text(
        'duration = 1.0\n[rig]\nfile = "my-rig.toml"\n[speed_command]\ntimes=[0]\nvalues=[60]\n'
        "[friction]\ntimes=[0]\nconditions=[{mu0=0.2, residual_ratio=0.3}]\n"
    )
    sc = load_scenario(tmp_path / "s.toml")
    assert sc.rig.mass.normal_force == 350.0
    assert sc.friction.labels == ("mu0=0.2",)
