"""Wheel-roller contact mechanics: Hertz ellipse, Kalker's c11, Polach and Kalker/Johnson-Vermeulen.

Every function works on scalars and numpy arrays alike. The creep-force and friction
functions are written once in plain arithmetic so that numba compiles the very same source
for the plant and the estimators (``adhesion.plant``): there is no second copy of the physics.

References: K.L. Johnson, *Contact Mechanics* (1985) 4.2; J.J. Kalker, *Three-dimensional
elastic bodies in rolling contact* (1990) Table E3; O. Polach, Wear 258 (2005) 992-1000;
thesis (Zhao 2013) eqs. 2-27..2-37 and 4-10..4-19.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

# Kalker's C11 (Kalker 1990, Table E3). Rows: a/b = 0.1..1.0 then b/a = 0.9..0.1, where a is
# the semi-axis in the rolling direction. Columns: Poisson's ratio 0, 0.25, 0.5.
_C11_POISSON = np.array([0.0, 0.25, 0.5])
_C11_TABLE = np.array(
    [
        [2.51, 3.31, 4.85],
        [2.59, 3.37, 4.81],
        [2.68, 3.44, 4.80],
        [2.78, 3.53, 4.82],
        [2.88, 3.62, 4.83],
        [2.98, 3.72, 4.91],
        [3.09, 3.81, 4.97],
        [3.19, 3.91, 5.05],
        [3.29, 4.01, 5.12],
        [3.40, 4.12, 5.20],
        [3.51, 4.22, 5.30],
        [3.65, 4.36, 5.42],
        [3.82, 4.54, 5.58],
        [4.06, 4.78, 5.80],
        [4.37, 5.10, 6.11],
        [4.84, 5.57, 6.57],
        [5.57, 6.34, 7.34],
        [6.96, 7.78, 8.82],
        [10.7, 11.7, 12.9],
    ]
)
# one monotone shape coordinate: s = a/b for a <= b, s = 2 - b/a for a > b
_C11_SHAPE = np.concatenate([np.arange(1, 11) / 10.0, 2.0 - np.arange(9, 0, -1) / 10.0])


def hertz_ellipse(normal_force, curvature_rolling, curvature_lateral, youngs_modulus, poisson_ratio):
    """Semi-axes and peak pressure of a Hertz contact between two bodies of the same steel.

    normal_force : float
        Normal load on the contact. [N]
    curvature_rolling, curvature_lateral : float
        Relative curvatures A = (1/R1 + 1/R2)/2 in the rolling direction and B in the lateral
        direction. [1/m]
    youngs_modulus : float  [Pa]
    poisson_ratio : float  [-]

    Returns (a, b, p0): a along the rolling direction [m], b lateral [m], p0 peak pressure [Pa].
    Solved with the complete elliptic integrals (Johnson 1985, eqs. 4.39-4.40).
    """
    if normal_force <= 0:
        raise ValueError(f"normal_force must be positive, got {normal_force}")
    if curvature_rolling <= 0 or curvature_lateral <= 0:
        raise ValueError("both relative curvatures must be positive")
    e_star = youngs_modulus / (2.0 * (1.0 - poisson_ratio**2))  # 1/E* = 2 (1 - nu^2) / E
    small, large = sorted((curvature_rolling, curvature_lateral))
    if math.isclose(small, large, rel_tol=1e-12):
        # circular contact
        radius = 1.0 / (2.0 * small)
        a = (3.0 * normal_force * radius / (4.0 * e_star)) ** (1.0 / 3.0)
        return a, a, 3.0 * normal_force / (2.0 * math.pi * a * a)

    def ratio(m):  # B/A as a function of m = e^2 = 1 - (minor/major)^2: rises from 1 (a circle)
        k, e = complete_elliptic(m)
        return (e / (1.0 - m) - k) / (k - e)

    lo, hi = 1e-12, 1.0 - 1e-15
    while hi - lo > 1e-15 + 1e-15 * lo:  # bisection: about 50 halvings, each one AGM
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ratio(mid) < large / small else (lo, mid)
    m = 0.5 * (lo + hi)
    k, e = complete_elliptic(m)
    major = (3.0 * normal_force * (k - e) / (2.0 * math.pi * e_star * m * small)) ** (1.0 / 3.0)
    minor = major * math.sqrt(1.0 - m)
    p0 = 3.0 * normal_force / (2.0 * math.pi * major * minor)
    # the major axis lies along the direction of the smaller relative curvature
    if curvature_rolling <= curvature_lateral:
        return major, minor, p0
    return minor, major, p0


def complete_elliptic(m: float) -> tuple[float, float]:
    """The complete elliptic integrals K(m) and E(m) of the parameter m = k^2, 0 <= m < 1, by the
    arithmetic-geometric mean (Abramowitz and Stegun 1964, 17.6.1-4): K = pi / (2 a_N) and
    E = K (1 - sum_n 2^(n-1) c_n^2), exact to rounding after a handful of steps. (scipy.special's
    ellipk and ellipe give the same; this spares every command that loads a rig their import.)"""
    if not 0.0 <= m < 1.0:
        raise ValueError(f"the parameter m must lie in [0, 1), got {m}")
    a, b = 1.0, math.sqrt(1.0 - m)
    weight, total = 0.5, 0.5 * m
    for _ in range(64):  # quadratic: six steps for m = 1 - 1e-15; the bound only guards rounding
        if a - b <= 4e-16 * a:
            break
        c = 0.5 * (a - b)
        a, b = 0.5 * (a + b), math.sqrt(a * b)
        weight *= 2.0
        total += weight * c * c
    k = math.pi / (2.0 * a)
    return k, k * (1.0 - total)


def kalker_c11(a_over_b, poisson_ratio):
    """Kalker's longitudinal creepage coefficient C11 [-], linear interpolation in his table.

    a_over_b : semi-axis in the rolling direction over the lateral one (0.1 .. 10). [-]
    poisson_ratio : 0 .. 0.5. [-]
    """
    r = np.asarray(a_over_b, dtype=float)
    if np.any(r < 0.1) or np.any(r > 10.0):
        raise ValueError(f"a/b = {a_over_b} lies outside Kalker's table (0.1 .. 10)")
    if not 0.0 <= poisson_ratio <= 0.5:
        raise ValueError(f"poisson_ratio = {poisson_ratio} lies outside Kalker's table (0 .. 0.5)")
    s = np.where(r <= 1.0, r, 2.0 - 1.0 / r)
    by_nu = np.array([np.interp(poisson_ratio, _C11_POISSON, row) for row in _C11_TABLE])
    out = np.interp(s, _C11_SHAPE, by_nu)
    return float(out) if out.ndim == 0 else out


def creep_stiffness(a, b, c11, shear_modulus):
    """G pi a b c11 / 4 [N]: Polach's gradient parameter times F_N mu per unit creepage.

    eps = creep_stiffness |gamma| / (F_N mu) (thesis 4-18).
    """
    return shear_modulus * math.pi * a * b * c11 / 4.0


def kalker_coefficient(a, b, c11, shear_modulus):
    """f11 = G a b c11 [N], the slope of Kalker's linear creep law (thesis 4-10, 4-12)."""
    return shear_modulus * a * b * c11


# ---- the creep law in plain arithmetic (compiled by numba in adhesion.plant) ---------------


@register_jitable(error_model="numpy")
def friction_coefficient(mu0, residual_ratio, friction_decay, slip_velocity):
    """Friction falling with slip velocity, mu = mu0 ((1 - D) exp(-B |w|) + D) [-].

    mu0 : friction coefficient of the condition [-]
    residual_ratio : D, friction at infinite slip / mu0 [-]
    friction_decay : B [s/m]
    slip_velocity : w = gamma V [m/s]

    Thesis 2-37 / 4-19; Polach (2005) eq. 25.
    """
    return mu0 * ((1.0 - residual_ratio) * np.exp(-friction_decay * np.abs(slip_velocity)) + residual_ratio)


@register_jitable(error_model="numpy")
def polach_creep_force(creepage, speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay):
    """Longitudinal creep force of one contact, Polach's model with falling friction.

    creepage : array_like
        Longitudinal creepage, positive in traction. [-]
    speed : array_like
        Rolling speed V > 0 (mean of the two surface speeds). [m/s]
    mu0, residual_ratio : array_like
        The contact condition: friction coefficient and D. [-]
    normal_force : float
        Normal load on the contact, F_N. [N]
    stiffness : float
        G pi a b c11 / 4 from :func:`creep_stiffness`. [N]
    k_a, k_s : float
        Polach's reduction factors in the adhesion and the slip area. [-]
    friction_decay : float
        B of the falling friction law. [s/m]

    Returns the creep force [N], of the sign of the creepage (the force the wheel exerts on
    the roller). Thesis 4-17..4-19.
    """
    g = np.abs(creepage)
    mu = friction_coefficient(mu0, residual_ratio, friction_decay, g * speed)
    eps = stiffness * g / (normal_force * mu)
    ka_eps = k_a * eps
    shape = ka_eps / (1.0 + ka_eps * ka_eps) + np.arctan(k_s * eps)
    return np.sign(creepage) * (2.0 * normal_force * mu / np.pi) * shape


@register_jitable(error_model="numpy")
def kalker_jv_creep_force(creepage, mu, normal_force, kalker_f11):
    """Kalker's linear theory saturated by Johnson-Vermeulen (thesis 4-10, 4-11).

    creepage : array_like  [-]
    mu : array_like  friction coefficient [-]
    normal_force : float  [N]
    kalker_f11 : float  f11 = G a b c11 [N]

    Returns the creep force [N], of the sign of the creepage.
    """
    x = np.minimum(kalker_f11 * np.abs(creepage) / (mu * normal_force), 3.0)
    return np.sign(creepage) * mu * normal_force * (x - x * x / 3.0 + x * x * x / 27.0)


_GOLDEN = 0.6180339887498949


@register_jitable(error_model="numpy")
def optimum_creepage_scalar(speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay):
    """Creepage [-] at which the Polach curve of the condition peaks, by golden section.

    Searched on log creepage in [1e-5, 2] (the creepage of this model cannot exceed 2);
    the curve is unimodal for k_a > k_s. Plain arithmetic: numba compiles it for the
    re-adhesion controller.
    """
    lo = math.log(1e-5)
    hi = math.log(2.0)
    x1 = hi - _GOLDEN * (hi - lo)
    x2 = lo + _GOLDEN * (hi - lo)
    f1 = polach_creep_force(math.exp(x1), speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay)
    f2 = polach_creep_force(math.exp(x2), speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay)
    for _ in range(70):
        if f1 < f2:
            lo = x1
            x1 = x2
            f1 = f2
            x2 = lo + _GOLDEN * (hi - lo)
            f2 = polach_creep_force(
                math.exp(x2), speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay
            )
        else:
            hi = x2
            x2 = x1
            f2 = f1
            x1 = hi - _GOLDEN * (hi - lo)
            f1 = polach_creep_force(
                math.exp(x1), speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay
            )
    return math.exp(0.5 * (lo + hi))


def optimum_creepage(speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay):
    """Vectorised :func:`optimum_creepage_scalar`: the creepage of the peak creep force [-].

    speed [m/s], mu0 [-], residual_ratio [-] may be arrays (broadcast); the rest as in
    :func:`polach_creep_force`.
    """
    v, m, d = np.broadcast_arrays(np.asarray(speed, float), np.asarray(mu0, float), np.asarray(residual_ratio, float))
    flat = _optimum_many(
        np.ascontiguousarray(v).ravel(),
        np.ascontiguousarray(m).ravel(),
        np.ascontiguousarray(d).ravel(),
        float(normal_force),
        float(stiffness),
        float(k_a),
        float(k_s),
        float(friction_decay),
    )
    out = flat.reshape(v.shape)
    return float(out) if out.ndim == 0 else out


@njit(cache=True, error_model="numpy")
def _optimum_many(v, m, d, normal_force, stiffness, k_a, k_s, friction_decay):
    out = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        out[i] = optimum_creepage_scalar(v[i], m[i], d[i], normal_force, stiffness, k_a, k_s, friction_decay)
    return out


def peak_creep_force(speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay):
    """(optimum creepage [-], peak creep force [N]) of a condition at a rolling speed."""
    g = optimum_creepage(speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay)
    f = polach_creep_force(g, speed, mu0, residual_ratio, normal_force, stiffness, k_a, k_s, friction_decay)
    return g, f


class CreepModel:
    """The creep law of one rig, with its contact patch bound in: ``model.force(gamma, V, mu0, D)``.

    A thin convenience over the pure functions above, for plots, scripts and notebooks.
    """

    def __init__(self, rig, normal_force: float | None = None):
        c = rig.contact
        self.normal_force = rig.mass.normal_force if normal_force is None else normal_force
        if normal_force is not None and normal_force != rig.mass.normal_force:
            # the Hertz patch grows with the load; recompute it for this normal force
            g = rig.geometry
            a, b, _ = hertz_ellipse(
                normal_force,
                0.5 * (1.0 / g.wheel_radius + 1.0 / g.roller_radius),
                0.5 * (1.0 / g.wheel_profile_radius + 1.0 / g.roller_profile_radius),
                rig.material.youngs_modulus,
                rig.material.poisson_ratio,
            )
            c11 = kalker_c11(a / b, rig.material.poisson_ratio)
        else:
            a, b, c11 = c.a, c.b, c.c11
        self.a, self.b, self.c11 = a, b, c11
        self.stiffness = creep_stiffness(a, b, c11, rig.material.shear_modulus)
        self.f11 = kalker_coefficient(a, b, c11, rig.material.shear_modulus)
        self.k_a, self.k_s, self.friction_decay = rig.creep.k_a, rig.creep.k_s, rig.creep.friction_decay

    def _args(self):
        return self.normal_force, self.stiffness, self.k_a, self.k_s, self.friction_decay

    def force(self, creepage, speed, mu0, residual_ratio):
        """Polach creep force [N] of one contact."""
        return polach_creep_force(creepage, speed, mu0, residual_ratio, *self._args())

    def force_kalker_jv(self, creepage, mu):
        """Kalker / Johnson-Vermeulen creep force [N] of one contact at friction mu."""
        return kalker_jv_creep_force(creepage, mu, self.normal_force, self.f11)

    def optimum(self, speed, mu0, residual_ratio):
        """(optimum creepage [-], peak force [N]) of the condition at rolling speed [m/s]."""
        return peak_creep_force(speed, mu0, residual_ratio, *self._args())
