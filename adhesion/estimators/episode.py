"""What a slip episode proves: the thesis's Figure 5-5 fit, done online over the episode.

In gross slip one sample fixes the friction at the slip velocity, mu(w), and leaves mu0
ambiguous over the curve's shape: mu(w) = mu0 ((1 - D) e^(-B w) + D). But the slip velocity
sweeps a range during an episode, and over that range the ratio of mu at two slip velocities
tells D and B apart, as far as the data's scatter allows. This module keeps, per axle, the
friction the filter found in 10 ms points binned by slip velocity, fits ln mu0 for every
(D, B) on a grid over the admissible shapes (the estimator's residual_ratio_range, and B within
x/ friction_decay_spread of the rig file's), keeps the shapes whose misfit is within 2 sigma of
the best, and narrows the published interval of mu0 of each slipping sample to what they
leave, widened by the normal force's and the torque scale's errors (which move every point
alike and so cannot be fitted away).

The fit only narrows: it is intersected with the filter's own interval, and a conflict between
them (a friction that changed within the episode, a curve off the family) leaves the filter's.
Points older than the memory, or an episode over (no slip for ``gap`` s), are forgotten.
Rows are taken in time order and each is narrowed by the fit of the points before it, so a
recording gives the same published interval however it is split into batches.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from adhesion.estimators.steps import (
    O_CREEPAGE,
    O_INCONSISTENT,
    O_LOG_MU0_STD,
    O_MU,
    O_MU0_HIGH,
    O_MU0_LOW,
    O_MU_STD,
    O_OMEGA_MOTOR,
    O_OMEGA_ROLLER,
)
from adhesion.plant import P_FN, P_KA, P_KS, P_STIFF, plant_parameters

N_D, N_B = 11, 7  # the grid of shapes: D across its range, B geometric across its spread
N_BINS = 120  # slip-velocity bins ...
BIN_WIDTH = 0.05  # m/s: ... of this width (0 to 6 m/s; faster slips share the last)
POINT_PERIOD = 0.01  # s: samples averaged into one point
SATURATED = 0.95  # a point is taken deep in the saturated force (Polach's shape at least this of its
# limit, at the rig file's k_A and k_S: there the force gives mu(w) whatever the curve's slope) ...
MIN_SLIP_VELOCITY = 0.1  # m/s: ... at a slip velocity where the curve's fall shows ...
MAX_POINT_SIGMA = 0.15  # ... and where the filter's ln mu(w) is known this well
POINT_SIGMA_FLOOR = 0.02  # the least scatter credited to a bin's mean (consecutive points correlate)
EPISODE_GAP = 0.5  # s without a slip that ends an episode
MEMORY = 20.0  # s: points older than this are forgotten
BIN_MEMORY = 20.0  # points a bin averages over at most (then it follows the newest)
ADMIT_CHI2 = 4.0  # misfit above the best within which a shape stays admissible (2 sigma)
MIN_BIN_POINTS = 5.0  # a bin the slip only swept through (under 50 ms) is not fitted: the filter lags there

# parameters: D range, B and its spread, the geometry for the slip velocity, the common errors
(EP_ON, EP_D_LOW, EP_D_HIGH, EP_B, EP_B_SPREAD, EP_WHEEL_PER_MOTOR, EP_ROLLER_RADIUS, EP_COMMON_STD, EP_STIFF_PER_FN,
 EP_KA, EP_KS, N_EP) = range(12)  # fmt: skip
# state: the point being averaged, the episode's fit, then the bins (count, mean ln mu, mean
# squared deviation, last time) flattened
(ES_POINT_INDEX, ES_N, ES_SUM_W, ES_SUM_LOG, ES_LAST_SLIP, ES_VALID, ES_LOW, ES_HIGH, ES_BINS) = range(9)
BIN_FIELDS = 4
N_ES = ES_BINS + N_BINS * BIN_FIELDS


def episode_parameters(settings, rig) -> np.ndarray:
    """The fit's parameter vector from EstimatorSettings and the rig file (off where the
    estimator gives no range of D, or measures no roller speed)."""
    from adhesion.estimators.filters import MEASUREMENT_SETS
    from adhesion.estimators.model import CH_W_R

    ep = np.zeros(N_EP)
    g = rig.geometry
    rng = settings.residual_ratio_range
    # without the roller's speed the filter's creepage drifts (its own interval says so)
    roller = CH_W_R in MEASUREMENT_SETS[settings.measurements]
    ep[EP_ON] = 1.0 if rng is not None and roller else 0.0
    ep[EP_D_LOW], ep[EP_D_HIGH] = rng if rng is not None else (0.0, 0.0)
    ep[EP_B] = rig.creep.friction_decay
    ep[EP_B_SPREAD] = settings.friction_decay_spread
    ep[EP_WHEEL_PER_MOTOR] = g.wheel_radius / g.gear_ratio
    ep[EP_ROLLER_RADIUS] = g.roller_radius
    ep[EP_COMMON_STD] = math.hypot(settings.normal_force_rel_std, settings.torque_scale_rel_std)
    p = plant_parameters(rig)
    ep[EP_STIFF_PER_FN] = p[P_STIFF] / p[P_FN]
    ep[EP_KA], ep[EP_KS] = p[P_KA], p[P_KS]
    return ep


@njit(cache=True, error_model="numpy")
def saturation(creepage, mu, ep):
    """Polach's shape over its limit at |creepage| and friction mu (the force over mu F_N)."""
    eps = ep[EP_STIFF_PER_FN] * abs(creepage) / mu
    ka_eps = ep[EP_KA] * eps
    return (ka_eps / (1.0 + ka_eps * ka_eps) + math.atan(ep[EP_KS] * eps)) * (2.0 / math.pi)


def new_episode_state() -> np.ndarray:
    es = np.zeros(N_ES)
    es[ES_POINT_INDEX] = -1.0
    es[ES_LAST_SLIP] = -math.inf
    return es


@njit(cache=True, error_model="numpy")
def _forget(es):
    es[ES_VALID] = 0.0
    for k in range(N_BINS):
        es[ES_BINS + BIN_FIELDS * k] = 0.0


@njit(cache=True, error_model="numpy")
def _add_point(es, w, log_mu, t):
    """A 10 ms point into its slip-velocity bin: a running mean and mean squared deviation over
    at most BIN_MEMORY points (then they follow the newest)."""
    k = min(int(w / BIN_WIDTH), N_BINS - 1)
    j = ES_BINS + BIN_FIELDS * k
    n = min(es[j], BIN_MEMORY - 1.0)
    mean = es[j + 1] if n > 0.0 else log_mu
    new_mean = (mean * n + log_mu) / (n + 1.0)
    es[j + 2] = (es[j + 2] * n + (log_mu - mean) * (log_mu - new_mean)) / (n + 1.0)
    es[j + 1] = new_mean
    es[j] = n + 1.0
    es[j + 3] = t


@njit(cache=True, error_model="numpy")
def _shapes(ws, ys, ss, m, ep, fits, chis):
    """ln mu0 of every shape on the grid fitted to m bins, and its misfit; returns the least."""
    best = math.inf
    spread = ep[EP_B_SPREAD]
    for a in range(N_D):
        d = ep[EP_D_LOW] + (ep[EP_D_HIGH] - ep[EP_D_LOW]) * a / (N_D - 1)
        for b in range(N_B):
            bc = ep[EP_B] * spread ** (2.0 * b / (N_B - 1) - 1.0)
            num = 0.0
            den = 0.0
            for i in range(m):
                wt = 1.0 / (ss[i] * ss[i])
                num += wt * (ys[i] - math.log((1.0 - d) * math.exp(-bc * ws[i]) + d))
                den += wt
            level = num / den
            chi = 0.0
            for i in range(m):
                r = (ys[i] - math.log((1.0 - d) * math.exp(-bc * ws[i]) + d) - level) / ss[i]
                chi += r * r
            fits[a * N_B + b] = level
            chis[a * N_B + b] = chi
            best = min(best, chi)
    return best


@njit(cache=True, error_model="numpy")
def _fit(es, ep, t):
    """Fit every shape on the grid to the live bins; set ES_VALID, ES_LOW, ES_HIGH (ln mu0).
    Where no shape explains them (the friction changed within the episode), the oldest bin is
    forgotten until one does."""
    es[ES_VALID] = 0.0
    fits = np.empty(N_D * N_B)
    chis = np.empty(N_D * N_B)
    ws = np.empty(N_BINS)
    ys = np.empty(N_BINS)
    ss = np.empty(N_BINS)
    while True:
        m = 0
        oldest = -1
        for k in range(N_BINS):
            j = ES_BINS + BIN_FIELDS * k
            if es[j] > 0.0 and t - es[j + 3] > MEMORY:
                es[j] = 0.0
            if es[j] < MIN_BIN_POINTS:
                continue
            ws[m] = (k + 0.5) * BIN_WIDTH
            ys[m] = es[j + 1]
            # a bin's mean is taken no better than its points' scatter (consecutive points of a
            # filter correlate), nor than the floor (what a bias of the filter's curve may be)
            ss[m] = max(math.sqrt(max(es[j + 2], 0.0)), POINT_SIGMA_FLOOR)
            if oldest < 0 or es[j + 3] < es[ES_BINS + BIN_FIELDS * oldest + 3]:
                oldest = k
            m += 1
        if m == 0:
            return
        best = _shapes(ws, ys, ss, m, ep, fits, chis)
        if m < 3 or best <= 4.0 * m:
            break
        es[ES_BINS + BIN_FIELDS * oldest] = 0.0
    low = math.inf
    high = -math.inf
    for c in range(N_D * N_B):
        if chis[c] <= best + ADMIT_CHI2:
            low = min(low, fits[c])
            high = max(high, fits[c])
    # what every point shares (the normal force, the torque scale) cannot be fitted away, nor the
    # scatter of the level's mean
    inv = 0.0
    for i in range(m):
        inv += 1.0 / (ss[i] * ss[i])
    widen = 2.0 * math.sqrt(ep[EP_COMMON_STD] ** 2 + 1.0 / inv)
    es[ES_LOW] = low - widen
    es[ES_HIGH] = high + widen
    es[ES_VALID] = 1.0


@njit(cache=True, error_model="numpy")
def narrow_by_episode(out, t, es, ep):
    """Narrow the published interval of mu0 (O_MU0_LOW, O_MU0_HIGH, O_LOG_MU0_STD) of each
    slipping row of ``out`` to what its episode's fit leaves; update the episode state ``es``.
    Returns the number of rows narrowed."""
    if ep[EP_ON] <= 0.0:
        return 0
    narrowed = 0
    for k in range(out.shape[0]):
        row = out[k]
        tk = t[k]
        w_wheel = ep[EP_WHEEL_PER_MOTOR] * row[O_OMEGA_MOTOR]
        w_roller = ep[EP_ROLLER_RADIUS] * row[O_OMEGA_ROLLER]
        w = abs(w_wheel - w_roller)
        mu = row[O_MU]
        sigma = 0.5 * math.log1p(2.0 * row[O_MU_STD] / mu) if mu > 0.0 else math.inf
        slipping = (
            w >= MIN_SLIP_VELOCITY and sigma < MAX_POINT_SIGMA and saturation(row[O_CREEPAGE], mu, ep) >= SATURATED
        )
        if not slipping:
            if tk - es[ES_LAST_SLIP] > EPISODE_GAP and es[ES_VALID] + es[ES_N] > 0.0:
                _forget(es)
                es[ES_N] = 0.0
            continue
        es[ES_LAST_SLIP] = tk
        if es[ES_VALID] > 0.0 and not row[O_INCONSISTENT] > 0.0:  # an inconsistent row keeps its bound alone
            low = math.exp(es[ES_LOW])
            high = math.exp(es[ES_HIGH])
            own_low = row[O_MU0_LOW]
            own_high = row[O_MU0_HIGH]
            new_low = max(low, own_low) if own_low == own_low else low
            new_high = min(high, own_high) if own_high == own_high else high
            if new_low < new_high:  # else the two conflict: the filter's own stands
                row[O_MU0_LOW] = new_low
                row[O_MU0_HIGH] = new_high
                row[O_LOG_MU0_STD] = 0.25 * math.log(new_high / new_low)
                narrowed += 1
        # this row into the point being averaged; a finished point into its bin, and a refit
        index = math.floor(tk / POINT_PERIOD)
        if index != es[ES_POINT_INDEX]:
            if es[ES_N] > 0.0:
                n = es[ES_N]
                _add_point(es, es[ES_SUM_W] / n, es[ES_SUM_LOG] / n, tk)
                _fit(es, ep, tk)
            es[ES_POINT_INDEX] = index
            es[ES_N] = 0.0
            es[ES_SUM_W] = 0.0
            es[ES_SUM_LOG] = 0.0
        es[ES_N] += 1.0
        es[ES_SUM_W] += w
        es[ES_SUM_LOG] += math.log(mu)
    return narrowed
