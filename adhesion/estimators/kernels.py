"""Compiled filter steps: unscented and extended Kalman predict, the linear measurement update,
and batch loops over a whole recording (one axle or many).

The UKF follows filterpy 2.0's ``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints``
exactly (sigma points from the Cholesky factor of (n + lambda) P, prior from the unscented
transform plus Q); the measurement functions of every formulation select states, so the
update is the linear one, which equals filterpy's unscented update. Guards that filterpy does
not have keep long runs sound: P symmetrised, a failed Cholesky retried with jitter and, if
that fails too, the filter re-initialised; mu0 projected into its physical range; non-finite
results discarded; innovations far beyond their covariance rejected (optional gate).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from adhesion.estimators.model import (
    COMPACT,
    F_FORM,
    F_MU_MAX,
    F_MU_MIN,
    F_MU_VAR_MAX,
    F_TL_MAX,
    MAX_SUBSTEPS,
    N_CH,
    _index,
    derived,
    n_active,
    passive_gain,
    process,
    stage_voltages,
    substeps,
)

UKF, EKF = 0, 1

# filter constants vector
K_ALPHA, K_BETA, K_KAPPA, K_GATE, N_K = range(5)
# per-sample outputs of the batch runner
(
    O_MU0,
    O_MU,
    O_CREEPAGE,
    O_CREEP_FORCE,
    O_T_E,
    O_T_LOAD,
    O_OMEGA_ROLLER,
    O_OMEGA_MOTOR,
    O_MU0_STD,
    O_NIS,
    O_REJECTED,
    O_FAULT,
    N_OUT,
) = range(13)


@njit(cache=True, error_model="numpy")
def cholesky_lower(a, out):
    """Lower Cholesky factor of a symmetric matrix into ``out``; False if not positive definite."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= out[j, k] * out[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        out[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= out[i, k] * out[j, k]
            out[i, j] = s / d
        for i in range(j):
            out[i, j] = 0.0
    return True


@njit(cache=True, error_model="numpy")
def merwe_weights(n, alpha, beta, kappa, wm, wc):
    """Weights of Van der Merwe's scaled sigma points; returns lambda."""
    lam = alpha * alpha * (n + kappa) - n
    c = 0.5 / (n + lam)
    for i in range(2 * n + 1):
        wm[i] = c
        wc[i] = c
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + (1.0 - alpha * alpha + beta)
    return lam


@njit(cache=True, error_model="numpy")
def symmetrise(P):
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v


@njit(cache=True, error_model="numpy")
def robust_factor(P, scaled, L, lam):
    """Cholesky of (n + lam) P, with jitter on failure. Returns False if P is beyond repair."""
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            scaled[i, j] = (n + lam) * P[i, j]
    if cholesky_lower(scaled, L):
        return True
    symmetrise(P)
    big = 0.0
    for i in range(n):
        big = max(big, abs(P[i, i]))
    # jitter up to 1e-6 of the largest variance: enough for rounding, not enough to pass off
    # a covariance that is really broken (that one is reported, and the filter restarts)
    jitter = 1e-12 * max(big, 1e-12)
    for _ in range(4):
        for i in range(n):
            P[i, i] += jitter
        for i in range(n):
            for j in range(n):
                scaled[i, j] = (n + lam) * P[i, j]
        if cholesky_lower(scaled, L):
            return True
        jitter *= 100.0
    return False


@njit(cache=True, error_model="numpy")
def _add_process_noise(P, dt, q_step, q_rate, q_rate2):
    n = P.shape[0]
    for i in range(n):
        P[i, i] += q_step[i] + q_rate[i] * dt + q_rate2[i] * dt * dt


@njit(cache=True, error_model="numpy")
def ukf_predict(x, P, uu, dt, q_step, q_rate, q_rate2, wm, wc, lam, p, fp, ws):
    """Unscented predict over dt; x, P updated in place. Returns False if P could not be factored.

    uu = [u_a, u_b, u_a_next, u_b_next]: the stator voltage at the start and the end of the step."""
    sig, sig_f, scaled, L, xp, d6, k1, k2, k3, k4, xs, wdev, us = ws
    n = x.shape[0]
    m = 2 * n + 1
    if not robust_factor(P, scaled, L, lam):
        return False
    n_sub = substeps(x, dt, p, fp)
    stage_voltages(uu, dt, n_sub, fp, us)
    for j in range(n):
        sig[0, j] = x[j]
    for k in range(n):
        for j in range(n):
            sig[k + 1, j] = x[j] + L[j, k]
            sig[n + k + 1, j] = x[j] - L[j, k]
    na = n_active(fp)
    gain = passive_gain(fp)
    for s in range(2 * n + 1):
        k = (s - 1) % n  # the column of L this sigma point stands on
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
        process(xs, us, dt, n_sub, p, fp, xp, d6, k1, k2, k3, k4)
        for j in range(n):
            sig_f[j, s] = xp[j]
    # the transform, state-major so the inner loops run over contiguous sigma points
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
        for j in range(i, n):
            row = sig_f[j]
            acc = 0.0
            for s in range(m):
                acc += wrow[s] * row[s]
            P[i, j] = acc
            P[j, i] = acc
    _add_process_noise(P, dt, q_step, q_rate, q_rate2)
    return True


@njit(cache=True, error_model="numpy")
def ekf_predict(x, P, uu, dt, q_step, q_rate, q_rate2, p, fp, ws):
    """Extended Kalman predict: the Jacobian of the same process function by central differences."""
    sig, sig_f, F, L, xp, d6, k1, k2, k3, k4, xs, _, us = ws
    n = x.shape[0]
    n_sub = substeps(x, dt, p, fp)
    stage_voltages(uu, dt, n_sub, fp, us)
    process(x, us, dt, n_sub, p, fp, xp, d6, k1, k2, k3, k4)
    for j in range(n):
        sig_f[0, j] = xp[j]
    for k in range(n):
        h = 1e-6 * max(abs(x[k]), 1e-3)
        for j in range(n):
            xs[j] = x[j]
        xs[k] = x[k] + h
        process(xs, us, dt, n_sub, p, fp, xp, d6, k1, k2, k3, k4)
        for j in range(n):
            sig[0, j] = xp[j]
        xs[k] = x[k] - h
        process(xs, us, dt, n_sub, p, fp, xp, d6, k1, k2, k3, k4)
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
    _add_process_noise(P, dt, q_step, q_rate, q_rate2)
    return True


@njit(cache=True, error_model="numpy")
def linear_update(x, P, z, r, state_of_channel, gate, uw):
    """Joint update with the channels of z that are finite and map to a state.

    z, r : measurement and its variance per channel (N_CH); NaN in z = not measured.
    gate : reject a channel whose innovation exceeds gate standard deviations (0 = never).
    Returns (normalised innovation squared, channels rejected); NaN if S is not positive definite.
    """
    idx, HP, S, Sl, Kt, y, tmp = uw
    n = x.shape[0]
    m = 0
    rejected = 0
    for c in range(N_CH):
        j = state_of_channel[c]
        if j < 0 or not np.isfinite(z[c]):
            continue
        innov = z[c] - x[j]
        if gate > 0.0 and innov * innov > gate * gate * (P[j, j] + r[c]):
            rejected += 1
            continue
        idx[m] = c
        y[m] = innov
        m += 1
    if m == 0:
        return 0.0, rejected
    for a in range(m):
        ja = state_of_channel[idx[a]]
        for j in range(n):
            HP[a, j] = P[ja, j]
    for a in range(m):
        for b in range(m):
            S[a, b] = HP[a, state_of_channel[idx[b]]]
        S[a, a] += r[idx[a]]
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
    # K^T = S^-1 (H P), column by column: forward then back substitution with L
    for j in range(n):
        for a in range(m):
            s = HP[a, j]
            for b in range(a):
                s -= Lv[a, b] * Kt[b, j]
            Kt[a, j] = s / Lv[a, a]
        for a in range(m - 1, -1, -1):
            s = Kt[a, j]
            for b in range(a + 1, m):
                s -= Lv[b, a] * Kt[b, j]
            Kt[a, j] = s / Lv[a, a]
    for i in range(n):
        acc = 0.0
        for a in range(m):
            acc += Kt[a, i] * y[a]
        x[i] += acc
    # P -= K S K^T = K (H P)
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for a in range(m):
                acc += Kt[a, i] * HP[a, j]
            v = P[i, j] - acc
            P[i, j] = v
            P[j, i] = v
    return nis, rejected


@njit(cache=True, error_model="numpy")
def guard_state(x, P, fp):
    """Keep mu0 in its physical range and its variance below the prior's; bound the load."""
    form = int(fp[F_FORM])
    im = _index(form, 2)
    it = _index(form, 3)
    lo = fp[F_MU_MIN]
    hi = fp[F_MU_MAX]
    if form == COMPACT:
        lo = math.log(lo)
        hi = math.log(hi)
        if x[8] > 8.0:  # logit D: keep D in [3e-4, 1 - 3e-4]
            x[8] = 8.0
        elif x[8] < -8.0:
            x[8] = -8.0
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
def mu0_std_of(x, P, fp):
    """Standard deviation of mu0 (by the delta method from log mu0 in the compact formulation)."""
    form = int(fp[F_FORM])
    im = _index(form, 2)
    sd = math.sqrt(max(P[im, im], 0.0))
    if form == COMPACT:
        return math.exp(x[im]) * sd
    return sd


@njit(cache=True, error_model="numpy")
def all_finite(x, P):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
        for j in range(x.shape[0]):
            if not np.isfinite(P[i, j]):
                return False
    return True


def make_workspace(n: int):
    """Work arrays for one filter of n states (allocated once, reused every step)."""
    ws = (
        np.empty((2 * n + 1, n)),  # sigma points
        np.empty((n, 2 * n + 1)),  # propagated sigma points, state-major
        np.empty((n, n)),
        np.zeros((n, n)),
        np.empty(n),
        np.empty(6),
        np.empty(6),
        np.empty(6),
        np.empty(6),
        np.empty(6),
        np.empty(n),
        np.empty((n, 2 * n + 1)),  # weighted deviations
        np.empty((4 * MAX_SUBSTEPS, 2)),  # stage voltages
    )
    uw = (
        np.zeros(N_CH, dtype=np.int64),
        np.empty((N_CH, n)),
        np.empty((N_CH, N_CH)),
        np.zeros((N_CH, N_CH)),
        np.empty((N_CH, n)),
        np.empty(N_CH),
        np.empty(N_CH),
    )
    return ws, uw


@njit(cache=True, error_model="numpy")
def filter_step(kind, x, P, x_safe, P0, z, r, uu, dt, q_step, q_rate, q_rate2, wm, wc, lam, kp, p, fp, soc, ws, uw):
    """Predict over dt (skipped when dt <= 0), update with z, guard. Returns (nis, rejected, fault).

    fault: 0 none, 1 predict failed (P not factorable), 2 update failed (S not positive
    definite), 3 non-finite result. On 1 and 3 the filter restarts from the last sound state
    with the initial covariance; on 2 the prediction stands.
    """
    fault = 0
    if dt > 0.0:
        if kind == UKF:
            ok = ukf_predict(x, P, uu, dt, q_step, q_rate, q_rate2, wm, wc, lam, p, fp, ws)
        else:
            ok = ekf_predict(x, P, uu, dt, q_step, q_rate, q_rate2, p, fp, ws)
        if not ok:
            fault = 1
    nis = 0.0
    rejected = 0
    if fault == 0:
        nis, rejected = linear_update(x, P, z, r, soc, kp[K_GATE], uw)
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
            if j >= 0 and np.isfinite(z[c]):
                x[j] = z[c]
    else:
        for i in range(x.shape[0]):
            x_safe[i] = x[i]
    return nis, rejected, fault


@njit(cache=True, error_model="numpy")
def write_output(row, x, P, nis, rejected, fault, p, fp, d8):
    """One output row of the batch loops: the derived quantities, mu0_std and the health."""
    derived(x, p, fp, d8)
    for j in range(8):
        row[j] = d8[j]
    row[O_MU0_STD] = mu0_std_of(x, P, fp)
    row[O_NIS] = nis
    row[O_REJECTED] = rejected
    row[O_FAULT] = fault


@njit(cache=True, error_model="numpy")
def hold_voltage(U, k, uu):
    """uu = [u_k-1 (the last finite one), u_k]: the voltages of the step into sample k."""
    if k > 0 and np.isfinite(U[k - 1, 0]) and np.isfinite(U[k - 1, 1]):
        uu[0] = U[k - 1, 0]
        uu[1] = U[k - 1, 1]
    uu[2] = U[k, 0]
    uu[3] = U[k, 1]


@njit(cache=True, error_model="numpy")
def run_batch(kind, Z, R, U, T, x, P, P0, q_step, q_rate, q_rate2, kp, p, fp, soc, ws, uw, out):
    """Run a filter over a recording: Z (N, N_CH) measurements (NaN = none), R (N, N_CH) their
    variances, U (N, 2) stator voltages (held from each sample to the next), T (N) times.
    Writes N_OUT columns per sample into ``out``; x and P end as the final state."""
    n = x.shape[0]
    wm = np.empty(2 * n + 1)
    wc = np.empty(2 * n + 1)
    lam = merwe_weights(n, kp[K_ALPHA], kp[K_BETA], kp[K_KAPPA], wm, wc)
    x_safe = x.copy()
    d8 = np.empty(8)
    uu = np.empty(4)
    uu[0] = U[0, 0]
    uu[1] = U[0, 1]
    for k in range(Z.shape[0]):
        dt = T[k] - T[k - 1] if k > 0 else 0.0
        hold_voltage(U, k, uu)
        nis, rejected, fault = filter_step(
            kind, x, P, x_safe, P0, Z[k], R[k], uu, dt, q_step, q_rate, q_rate2, wm, wc, lam, kp, p, fp, soc, ws, uw
        )
        write_output(out[k], x, P, nis, rejected, fault, p, fp, d8)


@njit(cache=True, error_model="numpy")
def run_batch_many(kind, Z, R, U, T, X, PP, P0, q_step, q_rate, q_rate2, kp, p, fp, soc, ws, uw, out):
    """N independent filters (axles) advanced sample by sample, as a train's estimator would:
    Z (A, N, N_CH), R (A, N, N_CH), U (A, N, 2), T (N), X (A, n), PP (A, n, n); out (A, N, N_OUT).
    ws, uw : one workspace (make_workspace), shared by the axles in turn."""
    n_axles = X.shape[0]
    n = X.shape[1]
    wm = np.empty(2 * n + 1)
    wc = np.empty(2 * n + 1)
    lam = merwe_weights(n, kp[K_ALPHA], kp[K_BETA], kp[K_KAPPA], wm, wc)
    safe = X.copy()
    d8 = np.empty(8)
    uu = np.empty((n_axles, 4))  # per axle, the last finite voltage held as in run_batch
    for a in range(n_axles):
        uu[a, 0] = U[a, 0, 0]
        uu[a, 1] = U[a, 0, 1]
    for k in range(T.shape[0]):
        dt = T[k] - T[k - 1] if k > 0 else 0.0
        for a in range(n_axles):
            hold_voltage(U[a], k, uu[a])
            nis, rejected, fault = filter_step(
                kind, X[a], PP[a], safe[a], P0, Z[a, k], R[a, k], uu[a], dt,
                q_step, q_rate, q_rate2, wm, wc, lam, kp, p, fp, soc, ws, uw,
            )  # fmt: skip
            write_output(out[a, k], X[a], PP[a], nis, rejected, fault, p, fp, d8)
