"""Small dense linear algebra for the compiled filters: Cholesky with jitter, sigma-point weights.

Written out rather than taken from numpy.linalg: inside a numba kernel these run on work
arrays allocated once, with no allocation and no exception per step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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
def all_finite(x, P):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
        for j in range(x.shape[0]):
            if not np.isfinite(P[i, j]):
                return False
    return True
