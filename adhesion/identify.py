"""Identify mu0 by fitting Polach's curve to creepage-creep force points (thesis Figure 5-5).

The points of an estimator are strongly correlated sample to sample, so they are first
reduced to medians in bins of creepage and rolling speed; the curve (mu0 and, where the
points reach far enough into slip for it to matter, the residual ratio D) is fitted to the
bins by least squares, and the confidence interval comes from the scatter of the bins about
the curve. When the points stay in the near-linear part of the curve, mu0 is not
identifiable and the interval says so (it spans the allowed range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from adhesion.contact import CreepModel
from adhesion.params import ParameterError, Rig

MU0_BOUNDS = (1e-3, 1.5)


@dataclass(frozen=True)
class PolachFit:
    mu0: float  # -
    mu0_low: float  # -, lower end of the 95 % interval
    mu0_high: float  # -, upper end
    residual_ratio: float  # -, D
    residual_ratio_fitted: bool  # False: D held at its prior (the points do not tell it)
    rms_residual: float  # N, of the bins about the curve
    n_points: int  # points used
    n_bins: int
    identifiable: bool  # the points reach the nonlinear part of the curve
    residual_ratio_low: float = math.nan  # -, 95 % interval of D where it was fitted (within [0, 1])
    residual_ratio_high: float = math.nan

    @property
    def mu0_half_width(self) -> float:
        return 0.5 * (self.mu0_high - self.mu0_low)

    def d_text(self) -> str:
        """D with its interval, or why it has none."""
        if not self.residual_ratio_fitted:
            return f"{self.residual_ratio:.2f} (held at its prior: the slip velocities of the points do not tell it)"
        lo, hi = self.residual_ratio_low, self.residual_ratio_high
        return f"{self.residual_ratio:.2f} (95 % interval {lo:.2f} .. {hi:.2f})"

    def lines(self) -> list[str]:
        d = self.d_text()
        return [
            f"mu0                 {self.mu0:.4f}  (95 % interval {self.mu0_low:.4f} .. {self.mu0_high:.4f})",
            f"residual ratio D    {d}",
            f"fit                 {self.n_points} points in {self.n_bins} bins, rms residual {self.rms_residual:.2f} N",
            "identifiable        " + ("yes" if self.identifiable else "no: the points stay in the near-linear part"),
        ]


MIN_SPEED = 0.1  # m/s: near standstill creepage is ill-defined and the points say nothing


def _bins(creepage, force, speed, n_creep_bins=40, min_per_bin=5):
    g = np.abs(creepage)
    s = np.sign(creepage)
    f = force * s  # fold braking onto traction: the curve is odd
    # creepage at its bound of 2 means one body stands still: it says nothing of the curve
    keep = np.isfinite(g) & np.isfinite(f) & np.isfinite(speed) & (g > 1e-5) & (g < 1.98) & (np.abs(speed) > MIN_SPEED)
    g, f, v = g[keep], f[keep], np.abs(speed[keep])
    if g.size < min_per_bin:
        return np.empty(0), np.empty(0), np.empty(0), np.empty(0), int(g.size)
    edges = np.geomspace(max(g.min(), 1e-5), max(g.max(), 2e-5) * 1.0001, n_creep_bins + 1)
    v_edges = np.quantile(v, [0.0, 0.5, 1.0]) if np.ptp(v) > 0.05 else np.array([v.min(), v.max() + 1e-9])
    gb, fb, vb, nb = [], [], [], []
    gi = np.clip(np.searchsorted(edges, g, side="right") - 1, 0, n_creep_bins - 1)
    vi = np.clip(np.searchsorted(v_edges, v, side="right") - 1, 0, len(v_edges) - 2)
    for a in range(n_creep_bins):
        for b in range(len(v_edges) - 1):
            m = (gi == a) & (vi == b)
            if m.sum() >= min_per_bin:
                gb.append(np.median(g[m]))
                fb.append(np.median(f[m]))
                vb.append(np.median(v[m]))
                nb.append(m.sum())
    return np.array(gb), np.array(fb), np.array(vb), np.array(nb, float), int(g.size)


def fit_polach(
    creepage,
    creep_force,
    speed,
    rig: Rig,
    residual_ratio_prior: float = 0.35,
    residual_ratio_prior_std: float = 0.25,
    scale_rel_std: float = 0.112,
) -> PolachFit:
    """Fit mu0 (and D) of Polach's model to creepage [-], creep force [N] and rolling speed [m/s].

    The contact patch, k_a, k_s and B come from the rig; D is fitted with a weak prior (it
    matters only at large slip velocity), and held at the prior when the slip velocities of
    the points stay below 0.1 m/s. The interval holds the points' scatter about the curve and
    ``scale_rel_std``, the uncertainty of their common scale (normal force 10 %, torque constant
    5 %), which mu0 follows however well the points lie on a curve (an estimator's lie on its
    own model's exactly: the scatter alone gave an interval of zero width)."""
    creepage, creep_force, speed = (np.asarray(a, float) for a in (creepage, creep_force, speed))
    if not creepage.shape == creep_force.shape == speed.shape:
        raise ParameterError("identify: creepage, creep_force and speed must have one length")
    g, f, v, nb, n_points = _bins(creepage, creep_force, speed)
    if g.size < 3:
        raise ParameterError(f"identify: {n_points} usable points; need at least 3 bins of creepage-force points")
    model = CreepModel(rig)
    fit_d = bool(np.max(g * v) > 0.1)
    w = np.minimum(np.sqrt(nb / nb.mean()), 3.0)  # no bin outweighs a few others

    def residuals(theta):
        mu0 = theta[0]
        d = theta[1] if fit_d else residual_ratio_prior
        r = w * (model.force(g, v, mu0, d) - f)
        if fit_d:
            # the prior weighs as one bin of a typical scatter (2 % of the largest force)
            sigma_f = 0.02 * np.max(np.abs(f))
            r = np.append(r, sigma_f * (d - residual_ratio_prior) / residual_ratio_prior_std)
        return r

    x0 = [float(np.clip(np.max(np.abs(f)) / rig.mass.normal_force * 1.1, *MU0_BOUNDS))]
    lo, hi = [MU0_BOUNDS[0]], [MU0_BOUNDS[1]]
    if fit_d:
        x0.append(residual_ratio_prior)
        lo.append(0.0)
        hi.append(1.0)
    best = None
    for start in (x0[0], 0.1, 0.3, 0.6):
        guess = [start, *x0[1:]]
        sol = least_squares(residuals, guess, bounds=(lo, hi), x_scale="jac")
        if best is None or sol.cost < best.cost:
            best = sol
    sol = best
    assert sol is not None  # the loop ran at least once
    mu0 = float(sol.x[0])
    d = float(sol.x[1]) if fit_d else residual_ratio_prior
    res = model.force(g, v, mu0, d) - f
    dof = max(len(g) - len(sol.x), 1)
    sigma2 = float(np.sum((w * res) ** 2) / dof)
    J = sol.jac[: len(g)]
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
        sd = math.sqrt(max(cov[0, 0], 0.0))
        sd_d = math.sqrt(max(cov[1, 1], 0.0)) if fit_d else math.nan
    except np.linalg.LinAlgError:
        sd, sd_d = math.inf, math.inf
    # identifiable when mu0 moves the curve through the points: its sensitivity there
    sens = np.abs(model.force(g, v, mu0 * 1.05, d) - model.force(g, v, mu0, d)) / (0.05 * mu0)
    identifiable = bool(np.max(sens * mu0) > 0.05 * np.max(np.abs(f))) and math.isfinite(sd) and sd < 0.5 * mu0
    half = 1.96 * math.hypot(sd, scale_rel_std * mu0) if identifiable else math.inf
    return PolachFit(
        mu0=mu0,
        mu0_low=max(MU0_BOUNDS[0], mu0 - half),
        mu0_high=min(MU0_BOUNDS[1], mu0 + half),
        residual_ratio=d,
        residual_ratio_fitted=fit_d,
        residual_ratio_low=max(0.0, d - 1.96 * sd_d) if fit_d else math.nan,
        residual_ratio_high=min(1.0, d + 1.96 * sd_d) if fit_d else math.nan,
        rms_residual=float(np.sqrt(np.mean(res**2))),
        n_points=n_points,
        n_bins=len(g),
        identifiable=identifiable,
    )


MIN_CURVE_POINTS = 20  # points below which no curve is fitted to live points


def points_span(creepage, share: float = 0.005) -> tuple[float, float]:
    """The creepage range the points cover, leaving out ``share`` at either end (a lone estimate at
    130 % is no reason to draw the curve there)."""
    g = np.asarray(creepage, float)
    g = g[np.isfinite(g)]
    if g.size == 0:
        return -0.1, 0.1
    lo, hi = np.quantile(g, [share, 1 - share])
    return float(min(lo, 0.0)), float(max(hi, 0.0))


def curve_of_points(creepage, creep_force, omega_roller, rig: Rig, n: int = 101):
    """A Polach fit to live creepage [-] / creep force [N] points with the roller speed [rad/s]
    of each, and the fitted curve over the creepage the points span: (fit, creepage, force).

    None for the fit (and empty arrays) with fewer than MIN_CURVE_POINTS points or when no fit
    can be made; the curve is drawn at the points' median rolling speed.
    """
    creepage, creep_force, omega_roller = (np.asarray(a, float) for a in (creepage, creep_force, omega_roller))
    empty = np.empty(0)
    if len(creepage) < MIN_CURVE_POINTS:
        return None, empty, empty
    speed = rig.geometry.roller_radius * omega_roller
    try:
        fit = fit_polach(creepage, creep_force, speed, rig)
    except ParameterError:
        return None, empty, empty
    grid = np.linspace(*points_span(creepage), n)
    force = CreepModel(rig).force(grid, float(np.nanmedian(speed)), fit.mu0, fit.residual_ratio)
    return fit, grid, np.asarray(force, float)


def rolling_speed_of(rec, rig: Rig) -> np.ndarray:
    """Rolling speed V [m/s] of an estimates or samples recording, from its speeds."""
    g = rig.geometry
    w_r = np.asarray(rec["omega_roller"], float)
    if "omega_motor" in rec:
        w_m = np.asarray(rec["omega_motor"], float)
        return 0.5 * (g.wheel_radius * w_m / g.gear_ratio + g.roller_radius * w_r)
    return g.roller_radius * w_r


def identify_figure(rec, fit: PolachFit, rig: Rig, title: str = ""):
    """Creepage-creep force points with the fitted Polach curve (thesis Figure 5-5)."""
    from adhesion.plotting import _plt

    plt = _plt()
    gamma = np.asarray(rec["creepage"], float)
    force = np.asarray(rec["creep_force"], float)
    v = rolling_speed_of(rec, rig)
    step = max(1, len(gamma) // 5000)
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    ax.plot(100 * gamma[::step], force[::step], ".", ms=2, alpha=0.4, label="estimated points")
    model = CreepModel(rig)
    gg = np.linspace(*points_span(gamma), 801)
    for speed in np.unique(np.round(np.quantile(v[np.isfinite(v)], [0.25, 0.75]), 2)):
        ax.plot(
            100 * gg,
            model.force(gg, speed, fit.mu0, fit.residual_ratio),
            lw=1.5,
            label=f"Polach fit at V = {speed:.2f} m/s",
        )
    ax.set_xlabel("creepage [%]")
    ax.set_ylabel("creep force [N]")
    ax.set_title(
        title or f"mu0 = {fit.mu0:.3f} ({fit.mu0_low:.3f} .. {fit.mu0_high:.3f}), D = {fit.residual_ratio:.2f}"
    )
    ax.grid(alpha=0.3)
    ax.legend()
    return fig
