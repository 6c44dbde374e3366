"""Compiled filter steps: unscented and extended Kalman predict, the linear measurement update,
the guards, and one whole step (predict, update, guard, restart) of one filter.

The UKF follows filterpy 2.0's ``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints``
exactly (sigma points from the Cholesky factor of (n + lambda) P, prior from the unscented
transform plus Q); the measurement functions of every formulation select states, so the
update is the linear one, which equals filterpy's unscented update. Guards that filterpy does
not have keep long runs sound: P symmetrised, a failed Cholesky retried with jitter and, if
that fails too, the filter re-initialised; mu0 projected into its physical range; non-finite
results discarded; innovations far beyond their covariance rejected (optional gate).

The estimator kinds are listed once, in :data:`ESTIMATOR_KINDS`; a kind is a predict kernel
of the common signature ``(x, P, uu, dt, noise, weights, p, fp, ws) -> ok`` and its branch in
:func:`predict`. (The branch is by code rather than by passing the kernel: numba does not
cache a kernel that takes another as an argument, and a cold compile costs half a minute.)
Work arrays travel as named tuples, allocated once per filter by :func:`make_workspace`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from adhesion.contact import friction_coefficient
from adhesion.estimators.kinds import EKF, ESTIMATOR_KINDS, UKF, EstimatorKind  # noqa: F401 (re-exported)
from adhesion.estimators.linalg import all_finite, cholesky_lower, robust_factor
from adhesion.estimators.model import (
    C_LOG_RR,
    C_LOGIT_D,
    C_THETA_R,
    CH_I_A,
    CH_I_B,
    CH_THETA_R,
    CH_W_M,
    COMPACT,
    F_B_SPREAD,
    F_D_HIGH,
    F_D_LOW,
    F_DETUNED_STD,
    F_FN_STD,
    F_FORM,
    F_INFLATE,
    F_MEMORY_RATE,
    F_MU_MAX,
    F_MU_MIN,
    F_MU_VAR_MAX,
    F_MU_WALK,
    F_NIS_HIGH,
    F_NIS_LOW,
    F_NIS_WINDOW,
    F_RR_TORQUE,
    F_SLOPE_STD,
    F_TL_MAX,
    F_TORQUE_STD,
    F_UNTOLD_RATE,
    FRAME_FLUX,
    MAX_SUBSTEPS,
    N_CH,
    T_U_A,
    T_U_B,
    THESIS,
    LaneWork,
    derived,
    frame_rate,
    ix_mu0,
    ix_t_load,
    ix_w_m,
    ix_w_r,
    lanes_apply,
    make_lane_work,
    mu0_of,
    n_active,
    passive_gain,
    process,
    process_lanes,
    residual_ratio_of,
    rotor_resistance_into,
    rotor_resistance_onto,
    stage_voltages,
    substeps,
)
from adhesion.plant import (
    N_PARAMS,
    P_B,
    P_FN,
    creep_force_of,
    creepage_of,
    electric_torque,
    motor_derivatives,
    rolling_speed,
)

_LOG_RR_MAX = math.log(1.8)
_LOG_RR_MIN = math.log(0.6)
# filter constants vector
K_ALPHA, K_BETA, K_KAPPA, K_GATE, N_K = range(5)
# per-sample outputs of the batch loops: the derived quantities of model.derived, then the health
# then the published interval of mu0 (mu0_low, mu0_high: NaN where nothing bounds it above), the
# standard deviation of ln mu0 it is 2 sigma of, and the adhesion in use with its sigma; detuned:
# 1 while the currents misfit the motor model and the torque is trusted less (watch)
OUTPUT_NAMES = ("mu0", "mu", "creepage", "creep_force", "t_e", "t_load", "omega_roller", "omega_motor",
                "mu0_std", "mu_std", "nis", "nis_window", "inconsistent", "rejected", "fault",
                "mu0_low", "mu0_high", "log_mu0_std", "mu_used", "mu_used_std", "detuned")  # fmt: skip
OUTPUT_INDEX = {name: i for i, name in enumerate(OUTPUT_NAMES)}
(O_MU0, O_MU, O_CREEPAGE, O_CREEP_FORCE, O_T_E, O_T_LOAD, O_OMEGA_ROLLER, O_OMEGA_MOTOR,
 O_MU0_STD, O_MU_STD, O_NIS, O_NIS_WINDOW, O_INCONSISTENT, O_REJECTED, O_FAULT,
 O_MU0_LOW, O_MU0_HIGH, O_LOG_MU0_STD, O_MU_USED, O_MU_USED_STD, O_DETUNED) = range(len(OUTPUT_NAMES))  # fmt: skip
N_OUT = len(OUTPUT_NAMES)
N_DERIVED = O_MU0_STD  # the leading outputs that model.derived writes
DERIVED_NAMES = OUTPUT_NAMES[:N_DERIVED]  # docs/recording.md's estimate quantities a state gives, in the outputs' order


class PredictWork(NamedTuple):
    """Work arrays of a predict (n states)."""

    sigmas: np.ndarray  # (2n+1, n) sigma points
    propagated: np.ndarray  # (n, 2n+1) propagated sigma points, state-major
    scaled: np.ndarray  # (n, n) (n + lambda) P; the Jacobian in the EKF
    factor: np.ndarray  # (n, n) its Cholesky factor; F P in the EKF
    x_next: np.ndarray  # (n,)
    dx: np.ndarray  # (6,) plant derivative and integration stages
    k1: np.ndarray
    k2: np.ndarray
    k3: np.ndarray
    k4: np.ndarray
    x_sigma: np.ndarray  # (n,) one sigma point
    weighted: np.ndarray  # (n, 2n+1) weighted deviations
    stage_u: np.ndarray  # (4 MAX_SUBSTEPS, 2) stator voltage at every integration stage
    p_point: np.ndarray  # (N_PARAMS,) the plant parameters with a sigma point's rotor resistance
    cross: np.ndarray  # (n, N_MEAN) Cov(x after the step, MEAN_CHANNELS' states before it): for a block's means
    lanes: LaneWork  # the sigma points propagated side by side (model.process_lanes)


class UpdateWork(NamedTuple):
    """Work arrays of a measurement update (n states, at most N_CH channels)."""

    channels: np.ndarray  # (N_CH,) int, the channels used
    hp: np.ndarray  # (N_CH, n) H P
    s: np.ndarray  # (N_CH, N_CH) innovation covariance
    s_factor: np.ndarray  # its Cholesky factor
    gain_t: np.ndarray  # (N_CH, n) the gain, transposed
    innovation: np.ndarray  # (N_CH,)
    whitened: np.ndarray  # (N_CH,) L^-1 y
    # (4,) the currents' share of the NIS, their channels taken, and their whitened innovations
    # (alpha, beta; NaN where not taken): watch's electrical group
    groups: np.ndarray


MAX_BLOCK = 64  # samples a multi-rate step takes at most (the filter steps early rather than drop any)
# channels a multi-rate step takes as the mean of its block (block_measurement): the motor speed
# and the roller angle, each the state of its own name
MEAN_CHANNELS = (CH_W_M, CH_THETA_R)
N_MEAN = len(MEAN_CHANNELS)


class Block(NamedTuple):
    """The samples a multi-rate filter takes between two steps (loops.run_batch), and the
    measurement its step updates with (:func:`block_measurement`)."""

    z: np.ndarray  # (MAX_BLOCK, N_CH) the measurements of the samples since the last step
    t: np.ndarray  # (MAX_BLOCK,) their times [s]
    x_start: np.ndarray  # (n,) the state at the last step
    z_used: np.ndarray  # (N_CH,) the measurement of the step, and its variances
    r_used: np.ndarray
    # the block's means as linear_update's auxiliary channels (block_measurement)
    aux_of: np.ndarray  # (N_CH,) int: the slot of a channel measured as a mean, -1 the others
    aux_rows: np.ndarray  # (N_MEAN, n) their covariance with the state
    aux_means: np.ndarray  # (N_MEAN,) their prediction
    aux_cov: np.ndarray  # (N_MEAN, N_MEAN) their covariance
    p_start: np.ndarray  # (N_MEAN, N_MEAN) the covariance of their states before the step
    s_bar: np.ndarray  # (N_MEAN,) the mean place of their samples in the step (0 start, 1 end; -1 none)


def make_block(n: int) -> Block:
    return Block(np.empty((MAX_BLOCK, N_CH)), np.empty(MAX_BLOCK), np.empty(n), np.empty(N_CH), np.empty(N_CH),
                 np.full(N_CH, -1, dtype=np.int64), np.zeros((N_MEAN, n)), np.zeros(N_MEAN),
                 np.zeros((N_MEAN, N_MEAN)), np.zeros((N_MEAN, N_MEAN)), np.zeros(N_MEAN))  # fmt: skip


class ProcessNoise(NamedTuple):
    """Diagonal Q = step + rate dt + rate2 dt^2 (each (n,))."""

    step: np.ndarray
    rate: np.ndarray
    rate2: np.ndarray


class SigmaWeights(NamedTuple):
    wm: np.ndarray  # (2n+1,) mean weights
    wc: np.ndarray  # (2n+1,) covariance weights
    lam: float  # lambda of the scaled sigma points


class FilterParts(NamedTuple):
    """Everything a compiled step of one filter reads or writes, by name."""

    kind: int  # EstimatorKind.code
    x: np.ndarray  # (n,) mean
    P: np.ndarray  # (n, n) covariance
    x_safe: np.ndarray  # (n,) last sound mean, restarted from on a fault
    P0: np.ndarray  # (n, n) initial covariance
    noise: ProcessNoise
    weights: SigmaWeights
    kp: np.ndarray  # (N_K,) filter constants
    p: np.ndarray  # plant parameters (plant.plant_parameters)
    fp: np.ndarray  # (N_F,) model settings (model.F_*)
    soc: np.ndarray  # (N_CH,) int, the state of each channel used (-1: not used)
    mon: np.ndarray  # (N_MON,) consistency monitor and excitation memory (watch)
    ws: PredictWork
    uw: UpdateWork


def make_workspace(n: int) -> tuple[PredictWork, UpdateWork]:
    """Work arrays for one filter of n states (allocated once, reused every step)."""
    m = 2 * n + 1
    ws = PredictWork._make([np.empty((m, n)), np.empty((n, m)), np.empty((n, n)), np.zeros((n, n)), np.empty(n),
                            *(np.empty(6) for _ in range(5)), np.empty(n), np.empty((n, m)),
                            np.empty((4 * MAX_SUBSTEPS, 2)), np.empty(N_PARAMS), np.zeros((n, N_MEAN)),
                            make_lane_work(m)])  # fmt: skip
    uw = UpdateWork(
        np.zeros(N_CH, dtype=np.int64),
        np.empty((N_CH, n)),
        np.empty((N_CH, N_CH)),
        np.zeros((N_CH, N_CH)),
        np.empty((N_CH, n)),
        np.empty(N_CH),
        np.empty(N_CH),
        np.zeros(4),
    )
    return ws, uw


@njit(cache=True, error_model="numpy")
def _add_process_noise(P, dt, noise, fp, speeds):
    """Q over dt onto P's diagonal: of the speeds alone (speeds > 0), of the others alone
    (speeds < 0) or of all (0)."""
    step, rate, rate2 = noise.step, noise.rate, noise.rate2
    form = int(fp[F_FORM])
    i_wm = ix_w_m(form)
    i_wr = ix_w_r(form)
    for i in range(P.shape[0]):
        is_speed = i == i_wm or i == i_wr
        if (speeds > 0 and not is_speed) or (speeds < 0 and is_speed):
            continue
        P[i, i] += step[i] + rate[i] * dt + rate2[i] * dt * dt


@njit(cache=True, error_model="numpy")
def _noise_before(P, dt, noise, fp, n_sub):
    """Where the step is long against the contact's slip mode (n_sub < 0, model.substeps), the
    speeds' process noise enters before the propagation, which relaxes it as the contact does:
    added after, it would stand in the slip velocity unrelaxed and make the creepage of the
    estimate as noisy as the step is long. Returns the part left for after the step."""
    if n_sub < 0:
        _add_process_noise(P, dt, noise, fp, 1)
        return -1
    return 0


@njit(cache=True, error_model="numpy")
def ukf_predict(x, P, uu, dt, noise, weights, p, fp, ws):
    """Unscented predict over dt; x, P updated in place. Returns False if P could not be factored.

    uu = [u_a, u_b, u_a_next, u_b_next]: the stator voltage at the start and the end of the step."""
    sig, sig_f, scaled, L, xp = ws.sigmas, ws.propagated, ws.scaled, ws.factor, ws.x_next
    xs, wdev, us = ws.x_sigma, ws.weighted, ws.stage_u
    d6, k1, k2, k3, k4 = ws.dx, ws.k1, ws.k2, ws.k3, ws.k4
    wm, wc, lam = weights.wm, weights.wc, weights.lam
    n = x.shape[0]
    w_f = frame_rate(x, p, fp)  # one frame for every point: the transform of one function
    n_sub = substeps(x, uu, dt, w_f, p, fp)
    after = _noise_before(P, dt, noise, fp, n_sub)
    if not robust_factor(P, scaled, L, lam):
        return False
    stage_voltages(uu, dt, n_sub, fp, us)
    for j in range(n):
        sig[0, j] = x[j]
    for k in range(n):
        for j in range(n):
            sig[k + 1, j] = x[j] + L[j, k]
            sig[n + k + 1, j] = x[j] - L[j, k]
    na = n_active(fp)
    gain = passive_gain(fp)
    lanes = lanes_apply(fp)
    if lanes:
        _propagate_side_by_side(sig, us, dt, n_sub, w_f, p, fp, na, sig_f, ws.lanes)
    p_point = p if lanes else rotor_resistance_into(x, p, fp, ws.p_point)  # lanes: only passive points left
    for s in range(2 * n + 1):
        k = (s - 1) % n  # the column of L this sigma point stands on
        if lanes and (s == 0 or k < na):
            continue  # propagated above
        if s > 0 and k >= na:
            # a column of passive states only (L is lower triangular, passive states last):
            # the point propagates as the mean does, its offset carried or recomputed
            sign = 1.0 if s <= n else -1.0
            for j in range(n):
                sig_f[j, s] = sig_f[j, 0]
            for j in range(na, n):
                sig_f[j, s] += gain * sign * L[j, k]
            continue
        for j in range(n):
            xs[j] = sig[s, j]
        process(xs, us, dt, n_sub, w_f, rotor_resistance_onto(xs, p, fp, p_point), fp, xp, d6, k1, k2, k3, k4)
        for j in range(n):
            sig_f[j, s] = xp[j]
    _unscented_transform(sig, sig_f, wm, wc, x, P, wdev, ws.cross, fp)
    _add_process_noise(P, dt, noise, fp, after)
    return True


@njit(cache=True, error_model="numpy", inline="always")
def _unscented_transform(sig, sig_f, wm, wc, x, P, wdev, cross, fp):
    """The propagated points' mean into x and covariance into P, and Cov(x after, the block
    means' states before) into ``cross`` (block_measurement), from the points before (sig,
    sigma-major) and after (sig_f, state-major; left as their deviations from the mean, and
    ``wdev`` as those weighted). Each sum runs over the points in their order, four entries'
    sums side by side: one sum alone is a chain of additions the processor waits on."""
    n = x.shape[0]
    m = 2 * n + 1
    for j in range(n):
        row = sig_f[j]
        acc = 0.0
        for s in range(m):
            acc += wm[s] * row[s]
        x[j] = acc
        wrow = wdev[j]
        for s in range(m):
            row[s] -= acc
            wrow[s] = wc[s] * row[s]
    for i in range(n):
        wrow = wdev[i]
        j = i
        while j + 3 < n:
            r0, r1, r2, r3 = sig_f[j], sig_f[j + 1], sig_f[j + 2], sig_f[j + 3]
            a0 = a1 = a2 = a3 = 0.0
            for s in range(m):
                w = wrow[s]
                a0 += w * r0[s]
                a1 += w * r1[s]
                a2 += w * r2[s]
                a3 += w * r3[s]
            P[i, j] = P[j, i] = a0
            P[i, j + 1] = P[j + 1, i] = a1
            P[i, j + 2] = P[j + 2, i] = a2
            P[i, j + 3] = P[j + 3, i] = a3
            j += 4
        while j < n:
            row = sig_f[j]
            acc = 0.0
            for s in range(m):
                acc += wrow[s] * row[s]
            P[i, j] = P[j, i] = acc
            j += 1
    for q in range(N_MEAN):
        j0 = mean_state(q, fp)
        if j0 < 0:
            continue
        i = 0
        while i + 3 < n:
            w0, w1, w2, w3 = wdev[i], wdev[i + 1], wdev[i + 2], wdev[i + 3]
            a0 = a1 = a2 = a3 = 0.0
            for s in range(m):
                b = sig[s, j0] - sig[0, j0]
                a0 += w0[s] * b
                a1 += w1[s] * b
                a2 += w2[s] * b
                a3 += w3[s] * b
            cross[i, q], cross[i + 1, q], cross[i + 2, q], cross[i + 3, q] = a0, a1, a2, a3
            i += 4
        while i < n:
            wrow = wdev[i]
            acc = 0.0
            for s in range(m):
                acc += wrow[s] * (sig[s, j0] - sig[0, j0])
            cross[i, q] = acc
            i += 1


@njit(cache=True, error_model="numpy", inline="always")
def _propagate_side_by_side(sig, us, dt, n_sub, w_f, p, fp, na, sig_f, lw):
    """ukf_predict's points that need a propagation of their own (the mean and those on the
    active states' columns), each with its own rotor resistance, side by side (process_lanes)."""
    n = sig.shape[1]
    m = 2 * n + 1
    # the rows hold p but for the entries a point's rotor resistance sets: filled once, and
    # again only if p is not what they were filled from
    for i in range(p.shape[0]):
        if lw.base[i] != p[i]:
            for s in range(m):
                for j in range(p.shape[0]):
                    lw.params[s, j] = p[j]
            for j in range(p.shape[0]):
                lw.base[j] = p[j]
            break
    n_points = 0
    for s in range(m):
        if s == 0 or (s - 1) % n < na:
            lw.points[n_points] = s
            n_points += 1
            rotor_resistance_onto(sig[s], p, fp, lw.params[s])
    process_lanes(sig, n_points, us, dt, n_sub, w_f, fp, sig_f, lw)


@njit(cache=True, error_model="numpy")
def ekf_predict(x, P, uu, dt, noise, weights, p, fp, ws):
    """Extended Kalman predict: the Jacobian of the same process function by central differences.
    (weights: unused, for the common signature of the predict kernels.)"""
    sig, sig_f, F, L, xp = ws.sigmas, ws.propagated, ws.scaled, ws.factor, ws.x_next
    xs, us = ws.x_sigma, ws.stage_u
    d6, k1, k2, k3, k4 = ws.dx, ws.k1, ws.k2, ws.k3, ws.k4
    n = x.shape[0]
    w_f = frame_rate(x, p, fp)
    n_sub = substeps(x, uu, dt, w_f, p, fp)
    after = _noise_before(P, dt, noise, fp, n_sub)
    stage_voltages(uu, dt, n_sub, fp, us)
    process(x, us, dt, n_sub, w_f, rotor_resistance_into(x, p, fp, ws.p_point), fp, xp, d6, k1, k2, k3, k4)
    for j in range(n):
        sig_f[0, j] = xp[j]
    for k in range(n):
        h = 1e-6 * max(abs(x[k]), 1e-3)
        for j in range(n):
            xs[j] = x[j]
        xs[k] = x[k] + h
        process(xs, us, dt, n_sub, w_f, rotor_resistance_into(xs, p, fp, ws.p_point), fp, xp, d6, k1, k2, k3, k4)
        for j in range(n):
            sig[0, j] = xp[j]
        xs[k] = x[k] - h
        process(xs, us, dt, n_sub, w_f, rotor_resistance_into(xs, p, fp, ws.p_point), fp, xp, d6, k1, k2, k3, k4)
        for j in range(n):
            F[j, k] = (sig[0, j] - xp[j]) / (2.0 * h)
    # P = F P F^T
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += F[i, k] * P[k, j]
            L[i, j] = acc
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += L[i, k] * F[j, k]
            P[i, j] = acc
            P[j, i] = acc
    for j in range(n):
        x[j] = sig_f[0, j]
    for q in range(N_MEAN):
        j0 = mean_state(q, fp)
        if j0 >= 0:
            for i in range(n):
                ws.cross[i, q] = L[i, j0]  # (F P)[:, j0] = Cov(x after, state j0 before)
    _add_process_noise(P, dt, noise, fp, after)
    return True


@njit(cache=True, error_model="numpy")
def linear_update(x, P, z, r, state_of_channel, gate, uw, consider, aux_of, aux_rows, aux_means, aux_cov):
    """Joint update with the channels of z that are finite and map to a state.

    z, r : measurement and its variance per channel (N_CH); NaN in z = not measured.
    gate : reject a channel whose innovation exceeds gate standard deviations (0 = never).
    consider : a state held as a Schmidt "consider" state in this update (-1: none): its
        uncertainty is carried into the others' covariance, but it is not corrected and its
        own variance not reduced (for the optimal gain its cross-covariances update alike).
    aux_of : (N_CH,) int, per channel -1, or the slot q of a channel that measures not a state
        but a linear function of the state before and after the step (a block's mean,
        block_measurement), given by its prediction aux_means[q], covariance with the state
        aux_rows[q] (n,) and with the others aux_cov[q, :].
    Returns (normalised innovation squared, channels rejected); NaN if S is not positive definite.
    uw.groups receives the currents' share of it, their count and their whitened innovations:
    the channels are whitened in their order, currents first, so that share is the currents' own
    NIS (and the rest that of the others given the currents).
    """
    idx, HP, S, Sl, Kt, y, tmp = uw.channels, uw.hp, uw.s, uw.s_factor, uw.gain_t, uw.innovation, uw.whitened
    groups = uw.groups
    groups[0] = 0.0
    groups[1] = 0.0
    groups[2] = math.nan
    groups[3] = math.nan
    n = x.shape[0]
    m = 0
    rejected = 0
    for c in range(N_CH):
        j = state_of_channel[c]
        if j < 0 or not np.isfinite(z[c]):
            continue
        q = aux_of[c]
        innov = z[c] - (aux_means[q] if q >= 0 else x[j])
        prior_var = aux_cov[q, q] if q >= 0 else P[j, j]
        if gate > 0.0 and innov * innov > gate * gate * (prior_var + r[c]):
            rejected += 1
            continue
        idx[m] = c
        y[m] = innov
        m += 1
    if m == 0:
        return 0.0, rejected
    _innovation_covariance(P, r, state_of_channel, idx, m, aux_of, aux_rows, aux_cov, HP, S)
    Sv = S[:m, :m]
    Lv = Sl[:m, :m]
    if not cholesky_lower(Sv, Lv):
        return math.nan, rejected
    # normalised innovation squared: |L^-1 y|^2
    nis = 0.0
    for a in range(m):
        s = y[a]
        for b in range(a):
            s -= Lv[a, b] * tmp[b]
        tmp[a] = s / Lv[a, a]
        nis += tmp[a] * tmp[a]
        if idx[a] == CH_I_A or idx[a] == CH_I_B:
            groups[0] += tmp[a] * tmp[a]
            groups[1] += 1.0
            groups[2 if idx[a] == CH_I_A else 3] = tmp[a]
    _solve_gain(Lv, HP, Kt, m, n)
    for i in range(n):
        if i == consider:
            continue
        acc = 0.0
        for a in range(m):
            acc += Kt[a, i] * y[a]
        x[i] += acc
    # P -= K S K^T = K (H P)
    for i in range(n):
        for j in range(i, n):
            if i == consider and j == consider:
                continue
            acc = 0.0
            for a in range(m):
                acc += Kt[a, i] * HP[a, j]
            v = P[i, j] - acc
            P[i, j] = v
            P[j, i] = v
    return nis, rejected


@njit(cache=True, error_model="numpy", inline="always")
def _solve_gain(Lv, HP, Kt, m, n):
    """K^T = S^-1 (H P) into Kt (m, n), S = Lv Lv^T: forward then back substitution, every
    column at once (the columns' sums are independent: the processor overlaps them), each sum
    in the order of one column alone."""
    for a in range(m):
        d = Lv[a, a]
        for j in range(n):
            s = HP[a, j]
            for b in range(a):
                s -= Lv[a, b] * Kt[b, j]
            Kt[a, j] = s / d
    for a in range(m - 1, -1, -1):
        d = Lv[a, a]
        for j in range(n):
            s = Kt[a, j]
            for b in range(a + 1, m):
                s -= Lv[b, a] * Kt[b, j]
            Kt[a, j] = s / d


@njit(cache=True, error_model="numpy", inline="always")
def _innovation_covariance(P, r, state_of_channel, idx, m, aux_of, aux_rows, aux_cov, HP, S):
    """H P (m, n) and S = H P H^T + R (m, m) of the m channels idx[:m], a channel measuring a
    state or an auxiliary one (linear_update's aux_*)."""
    n = P.shape[0]
    for a in range(m):
        qa = aux_of[idx[a]]
        if qa >= 0:
            for j in range(n):
                HP[a, j] = aux_rows[qa, j]
        else:
            ja = state_of_channel[idx[a]]
            for j in range(n):
                HP[a, j] = P[ja, j]
    for a in range(m):
        qa = aux_of[idx[a]]
        for b in range(m):
            qb = aux_of[idx[b]]
            if qb < 0:
                S[a, b] = HP[a, state_of_channel[idx[b]]]
            elif qa >= 0:
                S[a, b] = aux_cov[qa, qb]
            else:
                S[a, b] = aux_rows[qb, state_of_channel[idx[a]]]
        S[a, a] += r[idx[a]]


@njit(cache=True, error_model="numpy")
def held_state(x, p, fp):
    """The state an update holds as a consider state: the rotor resistance (compact) while the
    motor's torque is below F_RR_TORQUE, where R_r shows in nothing measured (no rotor current)
    and a correction would only absorb what else the model misses; -1: none."""
    if int(fp[F_FORM]) != COMPACT:
        return -1
    if abs(electric_torque(x[0], x[1], x[2], x[3], p)) < fp[F_RR_TORQUE]:
        return C_LOG_RR
    return -1


@njit(cache=True, error_model="numpy")
def guard_state(x, P, fp):
    """Keep mu0 in its physical range and its variance below the prior's; bound the load."""
    form = int(fp[F_FORM])
    im = ix_mu0(form)
    it = ix_t_load(form)
    lo = fp[F_MU_MIN]
    hi = fp[F_MU_MAX]
    if form == COMPACT:
        lo = math.log(lo)
        hi = math.log(hi)
        i_d = C_LOGIT_D
        if x[i_d] > 8.0:  # logit D: keep D in [3e-4, 1 - 3e-4]
            x[i_d] = 8.0
        elif x[i_d] < -8.0:
            x[i_d] = -8.0
        # R_r within what copper's temperature allows: -100 K .. +200 K about the file's (x 0.6 .. 1.8)
        if x[C_LOG_RR] > _LOG_RR_MAX:
            x[C_LOG_RR] = _LOG_RR_MAX
        elif x[C_LOG_RR] < _LOG_RR_MIN:
            x[C_LOG_RR] = _LOG_RR_MIN
    if x[im] < lo:
        x[im] = lo
    elif x[im] > hi:
        x[im] = hi
    var_max = fp[F_MU_VAR_MAX]
    if P[im, im] > var_max:
        s = math.sqrt(var_max / P[im, im])
        for j in range(P.shape[0]):
            P[im, j] *= s
            P[j, im] *= s
    tl_max = fp[F_TL_MAX]
    if x[it] > tl_max:
        x[it] = tl_max
    elif x[it] < -tl_max:
        x[it] = -tl_max


@njit(cache=True, error_model="numpy")
def model_variance(x, fp, p, torque_std):
    """What the rig file's uncertain creep curve leaves of ln mu0 at this state, in quadrature.
    The force per contact is F = F_N mu0 f(c gamma / (F_N mu0)): given the curve's slope c (the
    creep stiffness, Polach's k_A and k_S of contaminants), F_N and mu0 enter only through their
    product, so a relative error e of the normal force moves ln mu0 by e at every creepage. The
    force itself comes from the drive's torque: a relative error e of its scale (the torque
    constant) moves ln mu0 by e / (1 - eta), and one of the slope by e eta / (1 - eta), with
    eta = d ln F / d ln gamma the curve's local log-slope:
    var = sigma_FN^2 + (sigma_T^2 + sigma_C^2 eta^2) / (1 - eta)^2. Near the origin the curve
    is linear (eta -> 1) and does not tell mu0 at all (unexcited); at the peak eta = 0; past it
    (eta < 0) the force tells mu0 well. torque_std: sigma_T in effect (:func:`torque_std_of`)."""
    if fp[F_SLOPE_STD] <= 0.0 and fp[F_FN_STD] <= 0.0 and torque_std <= 0.0:
        return 0.0
    form = int(fp[F_FORM])
    w_m = x[ix_w_m(form)]
    w_r = x[ix_w_r(form)]
    gamma = abs(creepage_of(w_m, w_r, p))
    v = rolling_speed(w_m, w_r, p)
    mu0 = mu0_of(x, fp)
    d = residual_ratio_of(x, fp)
    eta = 1.0
    if gamma > 1e-5:
        f = abs(creep_force_of(gamma, v, mu0, d, p))
        f_up = abs(creep_force_of(gamma * _ETA_STEP, v, mu0, d, p))
        if f > 0.0 and f_up > 0.0:
            eta = math.log(f_up / f) / math.log(_ETA_STEP)
    flat = max(1.0 - eta, 1e-3)
    var = fp[F_FN_STD] ** 2 + (torque_std**2 + (fp[F_SLOPE_STD] * eta) ** 2) / (flat * flat)
    return min(var, fp[F_MU_VAR_MAX])


_ETA_STEP = 1.01  # the relative step of creepage over which the curve's log-slope is taken


@njit(cache=True, error_model="numpy")
def _shape_variance(x, fp, p):
    """The curve's shape in gross slip: the data fix mu(w) = mu0 ((1 - D) e^{-B w} + D) at the
    slip velocity w, so over the admissible D (F_D_LOW..F_D_HIGH) and B (/ and x F_B_SPREAD) the
    spread of ln mu0 = ln mu(w) - ln g(D, B), taken as +-2 sigma (nothing in adhesion, g -> 1)."""
    if not (fp[F_D_LOW] >= 0.0 or fp[F_B_SPREAD] > 1.0):
        return 0.0
    w = _slip_velocity(x, fp, p)
    d = residual_ratio_of(x, fp)
    b = p[P_B]
    ref = math.log((1.0 - d) * math.exp(-b * w) + d)
    spread = 0.0
    d_low = fp[F_D_LOW] if fp[F_D_LOW] >= 0.0 else d
    d_high = fp[F_D_HIGH] if fp[F_D_HIGH] >= 0.0 else d
    for dc in (d_low, d_high):
        for bc in (b / fp[F_B_SPREAD], b * fp[F_B_SPREAD]):
            s = abs(math.log((1.0 - dc) * math.exp(-bc * w) + dc) - ref)
            if s > spread:
                spread = s
    return 0.25 * spread * spread


@njit(cache=True, error_model="numpy")
def _own_log_variance(x, P, fp):
    """The filter's own variance of ln mu0 (by the delta method in the thesis formulation)."""
    form = int(fp[F_FORM])
    im = ix_mu0(form)
    var = max(P[im, im], 0.0)
    if form != COMPACT:
        mu0 = mu0_of(x, fp)
        var = var / max(mu0 * mu0, 1e-12)
    return var


@njit(cache=True, error_model="numpy")
def log_mu0_variance(x, P, fp, p, model_var):
    """The variance of ln mu0: the filter's own, with what the rig file cannot know added in
    quadrature: ``model_var``, the normal force, the torque scale and the curve's slope of
    :func:`model_variance` as the excitation memory keeps it (:func:`watch`); and in gross slip
    the curve's shape (D, B), which leaves mu0 ambiguous where mu(w) is known. At most the prior's."""
    var = _own_log_variance(x, P, fp) + model_var + _shape_variance(x, fp, p)
    return min(var, fp[F_MU_VAR_MAX])


@njit(cache=True, error_model="numpy")
def mu0_std_of(x, P, fp, p, model_var):
    """mu0 times linear_half_width of :func:`log_mu0_variance`: mu0 + 2 of it is the interval's
    upper end (what the re-adhesion controller's ceiling takes)."""
    return mu0_of(x, fp) * linear_half_width(log_mu0_variance(x, P, fp, p, model_var))


# an interval this near the prior's variance, or reaching mu0's range's top, is bounded above by
# nothing the data said
UNBOUNDED_VARIANCE_SHARE = 0.9


@njit(cache=True, error_model="numpy")
def write_interval(row, x, fp, p, log_var, torque_std):
    """The published interval of mu0 and the adhesion in use into ``row`` (after derived).

    mu_used = |F| / F_N at a contact, its sigma from the torque scale and the normal force. While
    the wheel adheres and as it slips, mu0 >= mu(w) >= mu_used (Polach's force never exceeds
    mu(w) F_N), so the interval's low end is never below mu_used - 2 sigma; its high end is the
    filter's mu0 e^(2 s), NaN where the variance is near the prior's or the end beyond mu0's range.
    torque_std: the torque scale's relative sigma in effect (:func:`torque_std_of`)."""
    mu_used = abs(row[O_CREEP_FORCE]) / p[P_FN]
    used_std = mu_used * math.sqrt(torque_std**2 + fp[F_FN_STD] ** 2)
    s = math.sqrt(max(log_var, 0.0))
    mu0 = mu0_of(x, fp)
    low = max(mu0 * math.exp(-2.0 * s), mu_used - 2.0 * used_std, 0.0)
    high = mu0 * math.exp(2.0 * s)
    if log_var >= UNBOUNDED_VARIANCE_SHARE * fp[F_MU_VAR_MAX] or high >= fp[F_MU_MAX]:
        high = math.nan
    elif high < low:
        high = low  # the filter's end below what the force in use proves: the fact stands
    row[O_MU0_LOW] = low
    row[O_MU0_HIGH] = high
    row[O_LOG_MU0_STD] = s
    row[O_MU_USED] = mu_used
    row[O_MU_USED_STD] = used_std


@njit(cache=True, error_model="numpy")
def _slip_velocity(x, fp, p):
    """|w| = |gamma V| [m/s] at state x."""
    form = int(fp[F_FORM])
    w_m = x[ix_w_m(form)]
    w_r = x[ix_w_r(form)]
    return abs(creepage_of(w_m, w_r, p) * rolling_speed(w_m, w_r, p))


@njit(cache=True, error_model="numpy")
def mu_std_of(x, P, fp, p, model_var):
    """Standard deviation of mu(w), the friction at the operating slip velocity (the adhesion
    available there): ln mu = ln mu0 + ln g(D, w) with the filter's covariance of ln mu0 and
    logit D (compact) and the model term, but not the curve's shape, which mu(w) does not depend
    on where the data fix it (gross slip)."""
    form = int(fp[F_FORM])
    var = _own_log_variance(x, P, fp)
    w = _slip_velocity(x, fp, p)
    d = residual_ratio_of(x, fp)
    if form == COMPACT:
        decay = math.exp(-p[P_B] * w)
        g = (1.0 - d) * decay + d
        a = (1.0 - decay) * d * (1.0 - d) / g  # d ln g / d logit D
        im = ix_mu0(form)
        var = max(var + 2.0 * a * P[im, C_LOGIT_D] + a * a * P[C_LOGIT_D, C_LOGIT_D], 0.0)
    var += model_var
    if var > fp[F_MU_VAR_MAX]:
        var = fp[F_MU_VAR_MAX]
    return friction_coefficient(mu0_of(x, fp), d, p[P_B], w) * linear_half_width(var)


@njit(cache=True, error_model="numpy")
def linear_half_width(log_var):
    """A standard deviation of q from the variance of ln q, per unit q: the upper half of the
    log-normal's 2-sigma interval, (e^(2 s) - 1) / 2, so that q +- 2 sigma covers q e^(2 s) (a
    wide interval in ln q is lopsided, and its upper end is what a plain q s leaves out); s
    itself when small."""
    s = math.sqrt(max(log_var, 0.0))
    return 0.5 * math.expm1(2.0 * s)


# the consistency monitor and excitation memory of one filter (FilterParts.mon); MON_HOLD: s
# before an inconsistency raised by mu0 at a bound of its range may clear; MON_NIS_E, MON_NIS_M,
# MON_DETUNED: the currents' and the other channels' windows, and the currents' flag; MON_BIAS_D,
# MON_BIAS_Q: the mean of the currents' whitened innovation in the rotor flux's frame (watch)
# MON_USE_NOW, MON_USE_LAST, MON_USE_AGE: the least bound of use in the current window of F_NIS_WINDOW
# and in the last, and the current one's age [s] (watch, write_output); MON_POST: the filter's
# variance of mu0 after the last step, MON_UNTOLD: s since the data last told it (_count_untold)
(MON_NIS, MON_BAD, MON_MODEL, MON_QUIET, MON_HOLD, MON_NIS_E, MON_NIS_M, MON_DETUNED, MON_BIAS_D, MON_BIAS_Q,
 MON_USE_NOW, MON_USE_LAST, MON_USE_AGE, MON_POST, MON_UNTOLD, N_MON) = range(16)  # fmt: skip
# mu0 at a bound of its range is the data pushing it beyond anything physical only where they
# tell it: its variance below this share of the prior's (its std half the prior's). Where they do
# not (near zero creepage), the random walk may take it to the bound, and the estimate is
# unknown, not inconsistent
BOUND_TOLD_VARIANCE = 0.25


def new_monitor(fp) -> np.ndarray:
    mon = np.zeros(N_MON)
    reset_monitor(mon, fp)
    return mon


def reset_monitor(mon, fp, memory_only: bool = False, quiet: float = 0.0) -> None:
    """Forget what an excitation taught (the model term's memory at its largest); and, unless
    ``memory_only``, the innovations' history, judging them again only after ``quiet`` s (a
    start's transient is no inconsistency)."""
    mon[MON_MODEL] = fp[F_MU_VAR_MAX]
    if not memory_only:
        mon[MON_NIS] = 1.0
        mon[MON_NIS_E] = 1.0
        mon[MON_NIS_M] = 1.0
        mon[MON_BAD] = 0.0
        mon[MON_DETUNED] = 0.0
        mon[MON_BIAS_D] = 0.0
        mon[MON_BIAS_Q] = 0.0
        mon[MON_USE_NOW] = math.inf
        mon[MON_USE_LAST] = math.inf
        mon[MON_USE_AGE] = 0.0
        mon[MON_QUIET] = quiet
        mon[MON_HOLD] = 0.0
        mon[MON_POST] = math.nan
        mon[MON_UNTOLD] = 0.0


@njit(cache=True, error_model="numpy")
def watch(x, P, z, soc, nis, rejected, fault, dt, fp, p, mon, electrical):
    """After a step: the consistency monitor and the excitation memory, on ``mon`` (N_MON).

    - The NIS per measured channel, averaged over F_NIS_WINDOW (exponentially), in two groups:
      the currents' own (``electrical``: their share of nis and their count, linear_update's
      uw.groups) and the other channels' given the currents (the speeds, the load). Each is
      about 1 while the model explains its data (a chi-square of m channels has mean m).
    - MON_NIS, the window judged: the groups' mean over all channels, the currents' taken at
      most at their expectation (1 per channel), so that their excess is judged apart (below)
      and the rest exactly as the mean of every channel was before the split.
    - MON_NIS beyond F_NIS_HIGH makes the filter ``inconsistent`` until it falls
      below F_NIS_LOW; while it is, the variance of ln mu0 grows at F_INFLATE per second, so
      the estimate shows what the innovations say: the model no longer explains the data.
      mu0 held at a bound of its range (the guard) while the data tell it (BOUND_TOLD_VARIANCE)
      is inconsistent too: they push it beyond anything physical; that clears only once mu0
      has been off the bound for F_NIS_WINDOW (MON_HOLD), so an estimate that grazes the bound
      is one inconsistency, not one per touch. Neither is judged in the quiet time after a
      start (MON_QUIET, the warm-up).
    - A persistent misfit of the currents is a drive the motor model does not explain
      (``detuned``): another motor's parameters, a detuned slip estimate, flux off its rating
      leave a current error that stands still in the rotor flux's frame. Its mean there (the
      whitened innovation turned into that frame, averaged over F_NIS_WINDOW) squared, per
      channel, beyond F_NIS_HIGH - 1 (the excess the monitor allows any channel; cleared below
      F_NIS_LOW - 1) makes the torque, from which the force comes, trusted only to
      F_DETUNED_STD (:func:`torque_std_of`), and what an excitation taught with the trusted
      torque is forgotten. A white excess (the inverter's updates between slow samples: the
      currents' NIS per channel 1.4 at 2 kHz, 4 at 500 Hz beside a 10 kHz inverter) averages
      out there and biases no torque. With F_DETUNED_STD 0 every channel is one group.
    - The model term of the interval as the filter learnt it: min(memory + rate dt, the term
      now). It is a bias of what the excitation taught, not a drift: the filter's own variance
      of ln mu0 already grows by its random walk after the excitation and is summed with it, so
      the memory grows only at F_MEMORY_RATE (default 0); a restart forgets it at once."""
    if fault == 1 or fault == 3:
        mon[MON_MODEL] = fp[F_MU_VAR_MAX]
    m = 0
    for c in range(soc.shape[0]):
        if soc[c] >= 0 and np.isfinite(z[c]):
            m += 1
    m -= rejected
    # mu0 held at a bound of its range while the data tell it: they push it beyond anything physical
    mu0 = mu0_of(x, fp)
    form = int(fp[F_FORM])
    im = ix_mu0(form)
    at_bound = False
    if mon[MON_QUIET] > 0.0:
        mon[MON_QUIET] -= max(dt, 0.0)
    else:
        at_bound = (mu0 <= fp[F_MU_MIN] * 1.001 or mu0 >= fp[F_MU_MAX] * 0.999) and P[
            im, im
        ] < BOUND_TOLD_VARIANCE * fp[F_MU_VAR_MAX]
        if dt > 0.0 and np.isfinite(nis) and m > 0:
            _average_groups(x, nis, m, electrical, dt, fp, mon)
    if at_bound:
        mon[MON_HOLD] = fp[F_NIS_WINDOW]
    elif mon[MON_HOLD] > 0.0:
        mon[MON_HOLD] -= max(dt, 0.0)
    if mon[MON_BAD] == 0.0:
        if mon[MON_NIS] > fp[F_NIS_HIGH] or at_bound:
            mon[MON_BAD] = 1.0
    elif mon[MON_NIS] < fp[F_NIS_LOW] and mon[MON_HOLD] <= 0.0:
        mon[MON_BAD] = 0.0
    bias = 0.5 * (mon[MON_BIAS_D] ** 2 + mon[MON_BIAS_Q] ** 2)  # per channel, in the innovations' variance
    if mon[MON_DETUNED] == 0.0:
        if bias > fp[F_NIS_HIGH] - 1.0:
            mon[MON_DETUNED] = 1.0
            mon[MON_MODEL] = fp[F_MU_VAR_MAX]  # taught with a torque now in doubt
    elif bias < fp[F_NIS_LOW] - 1.0:
        mon[MON_DETUNED] = 0.0
    _roll_use_window(dt, fp, mon)
    if mon[MON_BAD] != 0.0 and dt > 0.0 and fp[F_INFLATE] > 0.0:
        # in ln mu0 (compact) or mu0 itself (thesis: the rate times mu0^2); never past the prior's
        # variance, and never down (a diagonal entry lowered alone leaves P indefinite)
        scale = 1.0 if form == COMPACT else mu0 * mu0
        grown = min(P[im, im] + fp[F_INFLATE] * scale * dt, fp[F_MU_VAR_MAX])
        if grown > P[im, im]:
            P[im, im] = grown
    _count_untold(P[im, im], dt, fp, mon)
    now = model_variance(x, fp, p, torque_std_of(fp, mon))
    grown = mon[MON_MODEL] + fp[F_MEMORY_RATE] * max(dt, 0.0)
    mon[MON_MODEL] = min(grown, now, fp[F_MU_VAR_MAX])


@njit(cache=True, error_model="numpy", inline="always")
def _count_untold(var, dt, fp, mon):
    """watch's clock of the time since the data last told mu0 (MON_UNTOLD): reset by a step
    whose update took at least half of what the random walk (F_MU_WALK per second) added since
    the last, counted on otherwise; ``var`` the filter's variance of mu0 after the step. Held
    while the model is inconsistent: the variance is inflated then (F_INFLATE), and the interval
    published is the bound of use alone, so that time is not counted twice."""
    walk = fp[F_MU_WALK] * max(dt, 0.0)
    if np.isfinite(mon[MON_POST]) and walk > 0.0 and mon[MON_BAD] == 0.0:
        if mon[MON_POST] + walk - var >= 0.5 * walk:
            mon[MON_UNTOLD] = 0.0
        else:
            mon[MON_UNTOLD] += dt
    mon[MON_POST] = var


@njit(cache=True, error_model="numpy", inline="always")
def untold_variance(fp, mon):
    """What the published interval adds to ln mu0's variance for the time the contact has not
    been told (MON_UNTOLD): F_UNTOLD_RATE per second. The filter's own random walk is its tracking
    prior, slow so that the curve's shape is learnt across operating points; a contaminant that
    begins or ends while the contact is not worked changes mu0 at once, and no data show it."""
    return fp[F_UNTOLD_RATE] * mon[MON_UNTOLD]


@njit(cache=True, error_model="numpy")
def published_model_variance(fp, mon):
    """The term the published interval adds to the filter's own variance of ln mu0 (before the
    curve's shape in gross slip): what the excitation taught (MON_MODEL) and the time untold."""
    return mon[MON_MODEL] + untold_variance(fp, mon)


@njit(cache=True, error_model="numpy", inline="always")
def _roll_use_window(dt, fp, mon):
    """watch's windows of the bounds of use (write_output): F_NIS_WINDOW each, the last one
    forgotten once a whole window has passed without a step."""
    mon[MON_USE_AGE] += max(dt, 0.0)
    if mon[MON_USE_AGE] >= fp[F_NIS_WINDOW]:
        mon[MON_USE_LAST] = mon[MON_USE_NOW] if mon[MON_USE_AGE] < 2.0 * fp[F_NIS_WINDOW] else math.inf
        mon[MON_USE_NOW] = math.inf
        mon[MON_USE_AGE] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _average_groups(x, nis, m, electrical, dt, fp, mon):
    """watch's windows: the NIS per channel of the currents (MON_NIS_E) and of the others given
    them (MON_NIS_M), and the one judged (MON_NIS); every channel in MON_NIS_M where the groups
    are not split (F_DETUNED_STD 0, or no current measured)."""
    a = min(1.0, dt / fp[F_NIS_WINDOW])
    m_e = int(electrical[1])
    nis_e = electrical[0]
    if fp[F_DETUNED_STD] <= 0.0 or m_e <= 0:
        m_e = 0
        nis_e = 0.0
    else:
        mon[MON_NIS_E] += a * (nis_e / m_e - mon[MON_NIS_E])
        _average_bias(x, electrical, a, mon)
    m_m = m - m_e
    if m_m > 0:
        mon[MON_NIS_M] += a * ((nis - nis_e) / m_m - mon[MON_NIS_M])
    mon[MON_NIS] = (m_m * mon[MON_NIS_M] + m_e * min(mon[MON_NIS_E], 1.0)) / m


@njit(cache=True, error_model="numpy", inline="always")
def _average_bias(x, electrical, a, mon):
    """The currents' whitened innovation (electrical[2:4], alpha and beta) turned into the frame
    of the state's rotor flux and averaged (weight a) into MON_BIAS_D, MON_BIAS_Q; nothing where
    a current was not taken or the motor holds no flux (no frame)."""
    w_a = electrical[2]
    w_b = electrical[3]
    m2 = x[2] * x[2] + x[3] * x[3]
    if not (np.isfinite(w_a) and np.isfinite(w_b) and m2 > FRAME_FLUX**2):
        return
    m = math.sqrt(m2)
    c = x[2] / m
    s = x[3] / m
    mon[MON_BIAS_D] += a * (c * w_a + s * w_b - mon[MON_BIAS_D])
    mon[MON_BIAS_Q] += a * (c * w_b - s * w_a - mon[MON_BIAS_Q])


@njit(cache=True, error_model="numpy")
def torque_std_of(fp, mon):
    """The torque scale's relative sigma in effect: F_TORQUE_STD, or F_DETUNED_STD where larger
    while the currents misfit the motor model (watch's MON_DETUNED)."""
    if mon[MON_DETUNED] != 0.0:
        return max(fp[F_TORQUE_STD], fp[F_DETUNED_STD])
    return fp[F_TORQUE_STD]


@njit(cache=True, error_model="numpy", inline="always")
def predict(kind, x, P, uu, dt, noise, weights, p, fp, ws):
    """The predict of an estimator kind (ESTIMATOR_KINDS); False if P could not be factored."""
    if kind == EKF:
        return ekf_predict(x, P, uu, dt, noise, weights, p, fp, ws)
    return ukf_predict(x, P, uu, dt, noise, weights, p, fp, ws)


@njit(cache=True, error_model="numpy", inline="always")
def step_state(x, P, x_safe, f, z, r, uu, dt, block, count, t_state):
    """Predict over dt (skipped when dt <= 0), update with z, guard; on the state (x, P, x_safe)
    with the rest of the filter from ``f`` (FilterParts). Returns (nis, rejected, fault).

    block, count, t_state : the ``count`` samples of ``block`` (Block) since the filter's last
    step at t_state, which a multi-rate step takes with this one (:func:`block_measurement`);
    count 0 for a step at every sample. block.z_used ends as the measurement updated with.

    fault: 0 none, 1 predict failed (P not factorable), 2 update failed (S not positive
    definite), 3 non-finite result. On 1 and 3 the filter restarts from the last sound state
    with the initial covariance; on 2 the prediction stands.
    """
    # inlined (as predict and _step are) into the batch loops: a call per sample with the work
    # tuples as arguments cost 15 % of a step (5.5 -> 6.3 us, bench_ukf); the parts go in as
    # locals, which measured faster than reading them from the tuple in place (5.6 against 5.9 us)
    return _step(x, P, x_safe, f.P0, f.kind, f.noise, f.weights, f.kp, f.p, f.fp, f.soc, f.ws, f.uw, z, r, uu, dt,
                 block, count, t_state)  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _step(x, P, x_safe, P0, kind, noise, weights, kp, p, fp, soc, ws, uw, z, r, uu, dt, block, count, t_state):
    fault = 0
    x_start = block.x_start
    if count > 0:
        for i in range(x.shape[0]):
            x_start[i] = x[i]
        for qa in range(N_MEAN):
            ja = mean_state(qa, fp)
            for qb in range(N_MEAN):
                jb = mean_state(qb, fp)
                block.p_start[qa, qb] = P[ja, jb] if ja >= 0 and jb >= 0 else 0.0
    if dt > 0.0:
        if not predict(kind, x, P, uu, dt, noise, weights, p, fp, ws):
            fault = 1
    zz = block.z_used
    block_measurement(
        x_start, x, P, ws.cross, z, r, dt, block, count, t_state, soc, uu, p, fp, ws.p_point, zz, block.r_used
    )
    nis = 0.0
    rejected = 0
    if fault == 0:
        nis, rejected = linear_update(x, P, zz, block.r_used, soc, kp[K_GATE], uw, held_state(x, p, fp),
                                      block.aux_of, block.aux_rows, block.aux_means, block.aux_cov)  # fmt: skip
        if not np.isfinite(nis):
            fault = 2
        guard_state(x, P, fp)
    if fault == 1 or not all_finite(x, P):
        if fault == 0:
            fault = 3
        n = x.shape[0]
        for i in range(n):
            x[i] = x_safe[i]
            for j in range(n):
                P[i, j] = P0[i, j]
        # restart from the latest measurements where they are states
        for c in range(soc.shape[0]):
            j = soc[c]
            if j >= 0 and np.isfinite(zz[c]):
                x[j] = zz[c]
    else:
        for i in range(x.shape[0]):
            x_safe[i] = x[i]
    return nis, rejected, fault


@njit(cache=True, error_model="numpy")
def block_measurement(x_start, x_end, P_end, cross, z, r, dt, block, count, t_state, soc, uu, p, fp, pw, zz, rr):
    """The measurement a multi-rate step updates with, into zz and rr (N_CH): z and r of its own
    sample, except where every sample of the block is taken, with the variance divided by the
    samples taken (as the filter would take them one by one):

    - MEAN_CHANNELS, the motor speed and the roller angle: the block's mean, and as its
      prediction the mean of the state at the samples' times on the straight line from before
      the step (x_start, block.p_start) to after it (x_end, P_end), with the cross-covariance
      ``cross`` of the predict (PredictWork.cross). So the mean is taken for what it is, not as
      the state at the step's end: linear_update's auxiliary channels (block.aux_*); over a
      millisecond the line is exact to a fraction of the sensors' resolution.
    - The currents, which turn at the stator frequency: the mean of the innovations of every
      sample against the prediction at its time (Hermite's cubic from x_start to x_end with
      the model's slopes of the currents at both ends, under the samples' voltages there,
      uu[4:8]: the parameters ``p`` with the state's rotor resistance, in the work array
      ``pw``) as the innovation at the step's end.
    """
    for c in range(N_CH):
        zz[c] = z[c]
        rr[c] = r[c]
        block.aux_of[c] = -1
    if count == 0 or not dt > 0.0:
        return
    _block_currents(x_start, x_end, z, r, dt, block, count, t_state, soc, uu, p, fp, pw, zz, rr)
    _block_means(x_start, x_end, P_end, cross, z, r, dt, block, count, t_state, soc, fp, zz, rr)


@njit(cache=True, error_model="numpy", inline="always")
def _current_slopes(x, u_a, u_b, p, fp, pw):
    """d/dt of the stator currents [A/s] at state x under the voltage (u_a, u_b) [V], the model's
    own (the state's rotor resistance; the thesis formulation's voltage states)."""
    form = int(fp[F_FORM])
    if form == THESIS:
        u_a = x[T_U_A]
        u_b = x[T_U_B]
    pp = rotor_resistance_into(x, p, fp, pw)
    di_a, di_b, _, _ = motor_derivatives(x[0], x[1], x[2], x[3], x[ix_w_m(form)], u_a, u_b, pp)
    return di_a, di_b


@njit(cache=True, error_model="numpy", inline="always")
def _block_currents(x_start, x_end, z, r, dt, block, count, t_state, soc, uu, p, fp, pw, zz, rr):
    """block_measurement's currents: the mean innovation of the block's samples, each against
    the cubic through the currents before and after the step with the model's slopes at both
    ends (Hermite's: a turn at the stator frequency and a current loop's ramp alike), under the
    samples' own voltages there (uu[4:8], loops.run_batch): the step's turn has the block's
    mean, not its ends."""
    ja = soc[CH_I_A]
    jb = soc[CH_I_B]
    if ja >= 0 and jb >= 0:
        d0a, d0b = _current_slopes(x_start, uu[4], uu[5], p, fp, pw)
        d1a, d1b = _current_slopes(x_end, uu[6], uu[7], p, fp, pw)
        sloped = np.isfinite(d0a) and np.isfinite(d0b) and np.isfinite(d1a) and np.isfinite(d1b)
        for c in (CH_I_A, CH_I_B):
            j = soc[c]
            # no voltage known yet at an end (a recording that starts without one): the chord
            d0 = d1 = x_end[j] - x_start[j]
            if sloped:
                d0 = dt * (d0a if c == CH_I_A else d0b)
                d1 = dt * (d1a if c == CH_I_A else d1b)
            acc = 0.0
            m = 0
            if np.isfinite(z[c]):
                acc += z[c] - x_end[j]
                m += 1
            for b in range(count):
                v = block.z[b, c]
                if not np.isfinite(v):
                    continue
                s = (block.t[b] - t_state) / dt
                q = 1.0 - s
                acc += v - (
                    (1.0 + 2.0 * s) * q * q * x_start[j]
                    + s * q * q * d0
                    + s * s * (3.0 - 2.0 * s) * x_end[j]
                    - s * s * q * d1
                )
                m += 1
            if m > 0:
                zz[c] = x_end[j] + acc / m
                rr[c] = r[c] / m


@njit(cache=True, error_model="numpy", inline="always")
def _block_means(x_start, x_end, P_end, cross, z, r, dt, block, count, t_state, soc, fp, zz, rr):
    """block_measurement's MEAN_CHANNELS: the block's means as auxiliary channels (block.aux_*)."""
    s_bar = block.s_bar
    for q in range(N_MEAN):
        c = MEAN_CHANNELS[q]
        j = soc[c]
        s_bar[q] = -1.0
        if j < 0 or mean_state(q, fp) != j:
            continue
        total = 0.0
        s_sum = 0.0
        m = 0
        changes = 0  # of the value between consecutive samples (in time order, the step's own last)
        last = math.nan
        for b in range(count + 1):
            v = block.z[b, c] if b < count else z[c]
            if np.isfinite(v):
                total += v
                s_sum += (block.t[b] - t_state) / dt if b < count else 1.0
                m += 1
                if np.isfinite(last) and v != last:
                    changes += 1
                last = v
        if m == 0:
            continue
        s_bar[q] = s_sum / m
        zz[c] = total / m
        # a mean of m samples with independent errors; but the roller angle is a count, whose
        # quantisation error stands still until the count moves: only as many errors as the block
        # has values are independent (a slow roller, 1.9 rad/s in gross slip on oil, moves 0.6
        # counts in a 2 kHz step, and r / m made its mean five times too certain)
        independent = m if c != CH_THETA_R else min(m, changes + 1)
        rr[c] = r[c] / independent
        block.aux_of[c] = q
        w0 = 1.0 - s_bar[q]
        for i in range(x_end.shape[0]):
            block.aux_rows[q, i] = w0 * cross[i, q] + s_bar[q] * P_end[i, j]
        block.aux_means[q] = w0 * x_start[j] + s_bar[q] * x_end[j]
    # the covariance of the means: (1 - s_a)(1 - s_b) P0[a, b] + (1 - s_a) s_b C(b_end, a_0) + ...
    for qa in range(N_MEAN):
        if s_bar[qa] < 0.0:
            continue
        ja = mean_state(qa, fp)
        for qb in range(N_MEAN):
            if s_bar[qb] < 0.0:
                continue
            jb = mean_state(qb, fp)
            sa = s_bar[qa]
            sb = s_bar[qb]
            block.aux_cov[qa, qb] = (
                (1.0 - sa) * (1.0 - sb) * block.p_start[qa, qb]
                + (1.0 - sa) * sb * cross[jb, qa]
                + sa * (1.0 - sb) * cross[ja, qb]
                + sa * sb * P_end[ja, jb]
            )


@njit(cache=True, error_model="numpy")
def mean_state(q, fp):
    """The state of MEAN_CHANNELS[q] in the filter's formulation (-1: none)."""
    form = int(fp[F_FORM])
    if q == 0:
        return ix_w_m(form)
    return C_THETA_R if form == COMPACT else -1


@njit(cache=True, error_model="numpy")
def filter_step(f, z, r, uu, dt, block):
    """One step of the filter ``f`` on its own state (see :func:`step_state`), then its monitor."""
    nis, rejected, fault = step_state(f.x, f.P, f.x_safe, f, z, r, uu, dt, block, 0, 0.0)
    watch(f.x, f.P, z, f.soc, nis, rejected, fault, dt, f.fp, f.p, f.mon, f.uw.groups)
    return nis, rejected, fault


@njit(cache=True, error_model="numpy")
def publish_interval(row, mon):
    """The interval of ``row`` (after write_interval) as published, with ``mon`` the monitor:
    the bound of use, mu_used - 2 sigma, kept at its least in the monitor's window; where the
    model does not explain the data its interval proves nothing, but the force in use still
    bounds mu0 below (mu0 >= mu(w) >= mu_used is the contact's, not the model's). Its estimate
    errs with the model (a wheelset's torsion at tens of hertz swings it both ways), so the
    least bound over the monitor's last window or two is the low end, and no high end."""
    bound = max(row[O_MU_USED] - 2.0 * row[O_MU_USED_STD], 0.0)
    if bound < mon[MON_USE_NOW]:
        mon[MON_USE_NOW] = bound
    if mon[MON_BAD] != 0.0:
        row[O_MU0_LOW] = min(bound, mon[MON_USE_NOW], mon[MON_USE_LAST])
        row[O_MU0_HIGH] = math.nan


@njit(cache=True, error_model="numpy")
def write_output(row, x, P, nis, rejected, fault, p, fp, scratch, mon):
    """One output row (OUTPUT_NAMES): the derived quantities, their standard deviations and the
    health (``mon``: the monitor of :func:`watch`, after this step)."""
    derived(x, p, fp, scratch)
    for j in range(N_DERIVED):
        row[j] = scratch[j]
    model_var = published_model_variance(fp, mon)
    log_var = log_mu0_variance(x, P, fp, p, model_var)
    row[O_MU0_STD] = mu0_of(x, fp) * linear_half_width(log_var)
    row[O_MU_STD] = mu_std_of(x, P, fp, p, model_var)
    write_interval(row, x, fp, p, log_var, torque_std_of(fp, mon))
    publish_interval(row, mon)
    row[O_NIS] = nis
    row[O_NIS_WINDOW] = mon[MON_NIS]
    row[O_INCONSISTENT] = mon[MON_BAD]
    row[O_DETUNED] = mon[MON_DETUNED]
    row[O_REJECTED] = rejected
    row[O_FAULT] = fault
