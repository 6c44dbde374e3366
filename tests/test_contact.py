import numpy as np
import pytest
from numpy.testing import assert_allclose

from adhesion import contact
from adhesion.contact import CreepModel


def test_hertz_and_kalker_reference_values(rig):
    c = rig.contact
    assert_allclose(c.a, 0.506e-3, rtol=1e-2)
    assert_allclose(c.b, 0.472e-3, rtol=1e-2)
    assert_allclose(c.max_pressure, 568e6, rtol=1e-2)
    assert_allclose(c.c11, 4.40, rtol=1e-2)
    # p0 = 3 P / (2 pi a b) holds by construction; the load is carried
    assert_allclose(2 * np.pi * c.a * c.b * c.max_pressure / 3, rig.mass.normal_force, rtol=1e-12)


def test_hertz_circle_closed_form():
    # equal curvatures: the circular Hertz solution a = (3 P R / 4 E*)^(1/3)
    E, nu, P, R = 2.1e11, 0.3, 1000.0, 0.05
    a, b, p0 = contact.hertz_ellipse(P, 1 / (2 * R), 1 / (2 * R) * (1 + 1e-9), E, nu)
    e_star = E / (2 * (1 - nu**2))
    assert_allclose(a, (3 * P * R / (4 * e_star)) ** (1 / 3), rtol=1e-5)
    assert_allclose(b, a, rtol=1e-4)


def test_the_elliptic_integrals_and_the_ellipse_match_scipy():
    """complete_elliptic against scipy.special (the reference, here only), from a circle to a
    slender ellipse; and the Hertz ellipse solved with scipy's brentq, to the same digits."""
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    for m in (0.0, 1e-9, 0.13, 0.5, 0.9, 0.999, 1 - 1e-9):
        k, e = contact.complete_elliptic(m)
        assert_allclose((k, e), (ellipk(m), ellipe(m)), rtol=1e-14)
    with pytest.raises(ValueError, match="m must lie in"):
        contact.complete_elliptic(1.0)
    P, E, nu = 300.0, 2.1e11, 0.3
    for curvatures in ((7.5, 8.33), (2.0, 30.0), (8.33, 7.5)):
        small, large = sorted(curvatures)

        def excess(m, target=large / small):  # B/A at m less the curvatures' ratio
            return (ellipe(m) / (1 - m) - ellipk(m)) / (ellipk(m) - ellipe(m)) - target

        m = brentq(excess, 1e-12, 1 - 1e-15, xtol=1e-15, rtol=1e-14)
        e_star = E / (2 * (1 - nu**2))
        major = (3 * P * (ellipk(m) - ellipe(m)) / (2 * np.pi * e_star * m * small)) ** (1 / 3)
        a, b, _ = contact.hertz_ellipse(P, *curvatures, E, nu)
        assert_allclose(max(a, b), major, rtol=1e-11)
        assert_allclose(min(a, b), major * np.sqrt(1 - m), rtol=1e-10)


def test_hertz_axes_follow_the_curvatures():
    a, b, _ = contact.hertz_ellipse(300.0, 7.5, 8.33, 2.1e11, 0.3)
    a2, b2, _ = contact.hertz_ellipse(300.0, 8.33, 7.5, 2.1e11, 0.3)
    assert a > b
    assert_allclose((a2, b2), (b, a), rtol=1e-12)


def test_kalker_table_corners_and_interpolation():
    assert contact.kalker_c11(1.0, 0.25) == pytest.approx(4.12)
    assert contact.kalker_c11(0.1, 0.0) == pytest.approx(2.51)
    assert contact.kalker_c11(10.0, 0.5) == pytest.approx(12.9)
    # a/b > 1 is read by b/a: b/a = 0.95 lies half way between the rows b/a = 1.0 and 0.9
    assert contact.kalker_c11(1 / 0.95, 0.25) == pytest.approx(0.5 * (4.12 + 4.22))
    assert contact.kalker_c11(1.0, 0.3) == pytest.approx(4.12 + 0.2 * (5.20 - 4.12))
    with pytest.raises(ValueError, match="outside Kalker's table"):
        contact.kalker_c11(20.0, 0.3)


# RIG.md: the optimum creepage moves with speed (20 pi / 30 pi rad/s at the motor)
@pytest.mark.parametrize(
    "name, w_motor, expected",
    [
        ("dry", 20 * np.pi, 0.084),
        ("dry", 30 * np.pi, 0.069),
        ("rig_base", 20 * np.pi, 0.060),
        ("rig_base", 30 * np.pi, 0.049),
        ("wet", 20 * np.pi, 0.043),
        ("wet", 30 * np.pi, 0.035),
    ],
)
def test_optimum_creepage_rig_md(rig, name, w_motor, expected):
    model = CreepModel(rig)
    c = rig.condition(name)
    v = rig.geometry.wheel_radius * w_motor / rig.geometry.gear_ratio
    g_opt, f_opt = model.optimum(v, c.mu0, c.residual_ratio)
    assert_allclose(g_opt, expected, rtol=0.01, atol=5e-4)  # RIG.md gives one decimal of a per cent
    # the peak really is a peak
    assert f_opt > model.force(g_opt * 0.95, v, c.mu0, c.residual_ratio)
    assert f_opt > model.force(g_opt * 1.05, v, c.mu0, c.residual_ratio)


def test_dry_at_10_m_s_and_flatness(rig):
    model = CreepModel(rig)
    dry = rig.condition("dry")
    assert_allclose(model.optimum(10.0, dry.mu0, dry.residual_ratio)[0], 0.04, rtol=0.01)
    v = rig.geometry.wheel_radius * 20 * np.pi / 3
    fn_mu = dry.mu0 * rig.mass.normal_force
    assert_allclose(model.force(0.02, v, dry.mu0, dry.residual_ratio) / fn_mu, 0.89, atol=0.005)
    g_opt, f_opt = model.optimum(v, dry.mu0, dry.residual_ratio)
    assert_allclose(f_opt / fn_mu, 0.95, atol=0.005)


def test_polach_small_creepage_slope_and_symmetry(rig):
    model = CreepModel(rig)
    g = np.array([1e-7, 2e-7])
    f = model.force(g, 2.0, 0.3, 0.2)
    # slope at zero creepage: (k_a + k_s) / 2 * f11, independent of mu
    assert_allclose(f / g, (rig.creep.k_a + rig.creep.k_s) / 2 * model.f11, rtol=1e-5)
    gg = np.linspace(-0.5, 0.5, 101)
    assert_allclose(model.force(-gg, 2.0, 0.3, 0.2), -model.force(gg, 2.0, 0.3, 0.2), atol=1e-12)
    assert model.force(0.0, 2.0, 0.3, 0.2) == 0.0
    # scalar and array inputs agree
    assert model.force(0.01, 2.0, 0.3, 0.2) == pytest.approx(model.force(np.array([0.01]), 2.0, 0.3, 0.2)[0])


def test_friction_law_limits():
    assert contact.friction_coefficient(0.5, 0.2, 0.4, 0.0) == pytest.approx(0.5)
    assert contact.friction_coefficient(0.5, 0.2, 0.4, 1e6) == pytest.approx(0.1)
    assert contact.friction_coefficient(0.5, 0.2, 0.4, -3.0) == contact.friction_coefficient(0.5, 0.2, 0.4, 3.0)


def test_kalker_johnson_vermeulen(rig):
    model = CreepModel(rig)
    fn = rig.mass.normal_force
    g = 1e-9
    assert_allclose(model.force_kalker_jv(g, 0.3), model.f11 * g, rtol=1e-5)
    assert_allclose(model.force_kalker_jv(0.5, 0.3), 0.3 * fn)  # saturated: mu F_N
    x3 = 3 * 0.3 * fn / model.f11  # continuous at the saturation point
    assert_allclose(model.force_kalker_jv(x3 * (1 - 1e-9), 0.3), 0.3 * fn, rtol=1e-6)
    assert_allclose(model.force_kalker_jv(-0.01, 0.3), -model.force_kalker_jv(0.01, 0.3))


def test_creep_curves_figure(rig, tmp_path):
    from adhesion.plotting import creep_curves_figure

    fig = creep_curves_figure(rig)
    out = tmp_path / "curves.png"
    fig.savefig(out)
    assert out.stat().st_size > 10_000
    assert len(fig.axes[0].lines) == 8  # four curves, four optima
