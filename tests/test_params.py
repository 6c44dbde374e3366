import math

import pytest

from adhesion.params import ParameterError, assignments_to_table, load_rig


def write_rig(tmp_path, text):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


def test_default_rig_values(rig):
    assert rig.name == "huddersfield-1:5-roller-rig"
    assert rig.motor.stator_inductance == pytest.approx(1.909)
    assert rig.material.shear_modulus == pytest.approx(8.077e10, rel=1e-3)
    assert rig.equivalent_inertia == pytest.approx(0.0025 + 0.090 / 9)
    assert rig.load.torque_coefficient(0.0) == pytest.approx(2.868 / 0.66, rel=1e-3)
    assert rig.load.torque_coefficient(math.inf) == 0.0
    assert rig.condition("rig_water").mu0 == 0.08
    with pytest.raises(dataclasses_error()):
        rig.motor.pole_pairs = 3


def dataclasses_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


def test_motor_variant_and_overrides():
    b = load_rig(motor="motor_b")
    assert b.motor.rotor_resistance == 9.24
    assert b.motor.magnetizing_inductance == 1.852
    assert b.motor.pole_pairs == 2  # not in [motor_b]: kept from [motor]
    heavier = load_rig(overrides=assignments_to_table(["mass.normal_force=400", "motor.torque_limit=6"]))
    assert heavier.mass.normal_force == 400.0 and heavier.motor.torque_limit == 6.0
    # a heavier contact has a larger patch: a grows as F_N^(1/3)
    assert heavier.contact.a / load_rig().contact.a == pytest.approx((400 / 284.45) ** (1 / 3), rel=1e-6)


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("k_a = 1.00", "k_a = 1.00\nk_b = 2.0", r"\[creep\] k_b: unknown key"),
        ("pole_pairs = 2", "", r"\[motor\] pole_pairs: missing value"),
        ("pole_pairs = 2", 'pole_pairs = "two"', r"\[motor\] pole_pairs: expected an integer"),
        ("roller_inertia = 0.350", "roller_inertia = -0.35", r"\[mass\] roller_inertia: must be positive"),
        ("wheel_radius = 0.100", "wheel_radius = 0.0", r"\[geometry\] wheel_radius: must be positive"),
        (
            "stator_leakage_inductance = 0.165",
            "stator_leakage_inductance = -0.2",
            r"\[motor\] stator_leakage_inductance: must be positive",
        ),
        ("rated_rotor_flux = 1.0", "rated_rotor_flux = true", r"\[motor\] rated_rotor_flux: expected a number"),
        (
            "dry      = { mu0 = 0.55, residual_ratio = 0.60 }",
            "dry = { mu0 = 0.55, residual_ratio = 1.6 }",
            r"dry.residual_ratio: must lie in \[0, 1\]",
        ),
        ("[sampling]", "[samplings]", r"\[samplings\]: unknown section"),
    ],
)
def test_bad_rig_files_name_the_key(tmp_path, rig_text, old, new, message):
    assert old in rig_text
    path = write_rig(tmp_path, rig_text.replace(old, new, 1))
    with pytest.raises(ParameterError, match=message):
        load_rig(path)


def test_lm_not_below_ls_is_refused():
    # Lm >= Ls cannot be written with a positive leakage; an override with zero leakage and
    # Lm itself shows the check that names the key
    with pytest.raises(
        ParameterError, match=r"rotor_leakage_inductance: must be positive, got 0.0 \(Ls = Lls \+ Lm: .* Lm >= Ls\)"
    ):
        load_rig(overrides={"motor": {"rotor_leakage_inductance": 0.0}})


def test_unknown_motor_variant():
    with pytest.raises(ParameterError, match=r"no motor variant \[motor_c\]"):
        load_rig(motor="motor_c")


def test_not_toml(tmp_path):
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_rig(write_rig(tmp_path, "name = \n"))
