"""Compiled batch loops: one filter over a recording or a batch, and many axles in one loop."""

from __future__ import annotations

import numpy as np
from numba import njit

from adhesion.estimators.steps import N_DERIVED, step_state, watch, write_output


@njit(cache=True, error_model="numpy")
def hold_voltage(U, k, uu):
    """uu = [u_k-1 (the last finite one), u_k]: the voltages of the step into sample k."""
    if k > 0 and np.isfinite(U[k - 1, 0]) and np.isfinite(U[k - 1, 1]):
        uu[0] = U[k - 1, 0]
        uu[1] = U[k - 1, 1]
    uu[2] = U[k, 0]
    uu[3] = U[k, 1]


@njit(cache=True, error_model="numpy")
def run_batch(f, Z, R, U, T, out):
    """Run the filter ``f`` (steps.FilterParts) over samples: Z (N, N_CH) measurements (NaN =
    none), R (N, N_CH) their variances, U (N, 2) stator voltages (held from each sample to the
    next), T (N) times [s]. Writes N_OUT columns per sample into ``out``; f.x and f.P end as the
    final state. The first row is not predicted into (dt = 0)."""
    scratch = np.empty(N_DERIVED)
    uu = np.empty(4)
    uu[0] = U[0, 0]
    uu[1] = U[0, 1]
    for k in range(Z.shape[0]):
        dt = T[k] - T[k - 1] if k > 0 else 0.0
        hold_voltage(U, k, uu)
        nis, rejected, fault = step_state(f.x, f.P, f.x_safe, f, Z[k], R[k], uu, dt)
        watch(f.x, f.P, Z[k], f.soc, nis, rejected, fault, dt, f.fp, f.p, f.mon)
        write_output(out[k], f.x, f.P, nis, rejected, fault, f.p, f.fp, scratch, f.mon)


@njit(cache=True, error_model="numpy")
def run_batch_many(f, Z, R, U, T, X, PP, MON, out):
    """N independent filters (axles) of the same settings advanced sample by sample, as a train's
    estimator would: Z (A, N, N_CH), R (A, N, N_CH), U (A, N, 2), T (N), X (A, n), PP (A, n, n),
    MON (A, N_MON) their monitors (steps.watch); out (A, N, N_OUT). The work arrays of ``f``
    serve the axles in turn; f's own state is unused."""
    n_axles = X.shape[0]
    safe = X.copy()
    scratch = np.empty(N_DERIVED)
    uu = np.empty((n_axles, 4))  # per axle, the last finite voltage held as in run_batch
    for a in range(n_axles):
        uu[a, 0] = U[a, 0, 0]
        uu[a, 1] = U[a, 0, 1]
    for k in range(T.shape[0]):
        dt = T[k] - T[k - 1] if k > 0 else 0.0
        for a in range(n_axles):
            hold_voltage(U[a], k, uu[a])
            nis, rejected, fault = step_state(X[a], PP[a], safe[a], f, Z[a, k], R[a, k], uu[a], dt)
            watch(X[a], PP[a], Z[a, k], f.soc, nis, rejected, fault, dt, f.fp, f.p, MON[a])
            write_output(out[a, k], X[a], PP[a], nis, rejected, fault, f.p, f.fp, scratch, MON[a])
