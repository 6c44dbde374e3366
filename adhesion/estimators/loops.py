"""Compiled batch loops: one filter over a recording or a batch, and many axles in one loop."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from adhesion.borrowed import borrowed
from adhesion.estimators.model import F_INVERTER_RATE, turn_fraction
from adhesion.estimators.steps import MAX_BLOCK, N_DERIVED, O_FAULT, O_REJECTED, step_state, watch, write_output

# the filter's clock between batches (KalmanEstimator.clock): the time of its state and the stator
# voltage held from it; the last sample's time and the voltage held from that; the integral of the
# voltage since the state's time; the samples taken since (in the Block)
(CLOCK_T, CLOCK_UA, CLOCK_UB, CLOCK_T_LAST, CLOCK_VA, CLOCK_VB, CLOCK_SA, CLOCK_SB, CLOCK_COUNT, N_CLOCK) = range(10)
STEP_TOLERANCE = 1e-6  # of a filter period: sample times carry rounding


@njit(cache=True, error_model="numpy")
def hold_voltage(U, k, uu):
    """uu = [u_k-1 (the last finite one), u_k]: the voltages of the step into sample k."""
    if k > 0 and np.isfinite(U[k - 1, 0]) and np.isfinite(U[k - 1, 1]):
        uu[0] = U[k - 1, 0]
        uu[1] = U[k - 1, 1]
    uu[2] = U[k, 0]
    uu[3] = U[k, 1]


@njit(cache=True, error_model="numpy")
def interval_voltage(v_a, v_b, u_next, held, inverter_rate):
    """The mean stator voltage [V] between two samples: the first one's (v_a, v_b) held, where the
    inverter updates at the sample rate; where it updates N times between them, the mean of the
    turn model.stage_voltages makes from it toward the next one's ``u_next`` (by 1 - 1/N of the
    angle and the magnitude between them), so that a block's mean voltage is what a step of
    every sample would take. The mean of a turn through theta is u e^(i theta/2) sinc(theta/2)."""
    frac = turn_fraction(inverter_rate, held)
    m0 = math.sqrt(v_a * v_a + v_b * v_b)
    if not (np.isfinite(u_next[0]) and np.isfinite(u_next[1])) or frac == 0.0 or m0 == 0.0:
        return v_a, v_b
    phi = math.atan2(v_a * u_next[1] - v_b * u_next[0], v_a * u_next[0] + v_b * u_next[1])
    half = 0.5 * frac * phi
    m1 = math.sqrt(u_next[0] * u_next[0] + u_next[1] * u_next[1])
    # the magnitude moves linearly with the angle (stage_voltages): its mean over the turn, to
    # the first order in the turn, is the mean magnitude
    gain = (1.0 + 0.5 * frac * (m1 - m0) / m0) * (1.0 if abs(half) < 1e-9 else math.sin(half) / half)
    c = math.cos(half) * gain
    sn = math.sin(half) * gain
    return c * v_a - sn * v_b, sn * v_a + c * v_b


@njit(cache=True, error_model="numpy")
def block_voltages(clock, u_end, dt, inverter_rate, uu):
    """uu = [u_start, u_end] for a step over dt whose samples held other voltages between: the
    turn of model.stage_voltages from the voltage at the step's start toward ``u_end`` (angle
    Phi, the fraction frac of it over the step), with its start u0 chosen so that the turn's mean
    equals the voltage's mean over the step (its integral in the clock, :func:`interval_voltage`):
    the mean of a turn through theta = frac Phi is u0 e^(i theta/2) sinc(theta/2)."""
    m_a = clock[CLOCK_SA] / dt
    m_b = clock[CLOCK_SB] / dt
    ua = clock[CLOCK_UA]
    ub = clock[CLOCK_UB]
    frac = turn_fraction(inverter_rate, dt)
    if not (np.isfinite(u_end[0]) and np.isfinite(u_end[1])) or frac == 0.0 or ua * ua + ub * ub == 0.0:
        uu[0] = m_a
        uu[1] = m_b
        uu[2] = math.nan
        uu[3] = math.nan
        return
    phi = math.atan2(ua * u_end[1] - ub * u_end[0], ua * u_end[0] + ub * u_end[1])
    theta = frac * phi
    half = 0.5 * theta
    gain = 1.0 if abs(half) < 1e-9 else half / math.sin(half)
    c = math.cos(-half) * gain
    sn = math.sin(-half) * gain
    u0a = c * m_a - sn * m_b
    u0b = sn * m_a + c * m_b
    uu[0] = u0a
    uu[1] = u0b
    uu[2] = math.cos(phi) * u0a - math.sin(phi) * u0b
    uu[3] = math.sin(phi) * u0a + math.cos(phi) * u0b


@njit(cache=True, error_model="numpy")
def run_batch(f, Z, R, U, T, out, period, clock, last_row, block):
    """Run the filter ``f`` (steps.FilterParts) over samples: Z (N, N_CH) measurements (NaN =
    none), R (N, N_CH) their variances, U (N, 2) stator voltages (held from each sample to the
    next), T (N) times [s]. Writes N_OUT columns per sample into ``out``; f.x and f.P end as the
    state at the filter's last step.

    period : s, the least time between filter steps; 0 steps at every sample. A multi-rate
        filter steps at the first sample at least ``period`` after its last step (or when its
        block is full, steps.MAX_BLOCK): the voltage over the step is the samples' mean with
        the inverter's turn between (:func:`block_voltages`), the currents, motor speed and roller
        angle taken over the block (steps.block_measurement), the other channels this sample's.
        The rows between steps hold the last step's outputs (with no fault or rejection).
    clock : (N_CLOCK,) the filter's clock (CLOCK_*), carried from batch to batch; a NaN time
        makes the first sample the filter's first (updated, not predicted into).
    last_row : (N_OUT,) the outputs of the last step, carried likewise; block : steps.Block.
    """
    # the caller holds every array for the call: uncounted, they cost no atomic operations
    f, Z, R, U, T, out, clock, last_row, block = borrowed((f, Z, R, U, T, out, clock, last_row, block))
    scratch = np.empty(N_DERIVED)
    # the step's voltage (block_voltages: a turn from uu[0:2] toward uu[2:4]) and, for a block,
    # the samples' own at its ends: held from its start (uu[4:6]) and into its end (uu[6:8])
    uu = np.empty(8)
    tol = STEP_TOLERANCE * period
    inverter_rate = f.fp[F_INVERTER_RATE]
    for k in range(Z.shape[0]):
        t_state = clock[CLOCK_T]
        started = np.isfinite(t_state)
        dt = 0.0
        count = 0
        if started:
            held = T[k] - clock[CLOCK_T_LAST]
            m_a, m_b = interval_voltage(clock[CLOCK_VA], clock[CLOCK_VB], U[k], held, inverter_rate)
            clock[CLOCK_SA] += m_a * held
            clock[CLOCK_SB] += m_b * held
            clock[CLOCK_T_LAST] = T[k]
            dt = T[k] - t_state
            count = int(clock[CLOCK_COUNT])
            if dt < period - tol and count < MAX_BLOCK:
                for c in range(Z.shape[1]):
                    block.z[count, c] = Z[k, c]
                block.t[count] = T[k]
                clock[CLOCK_COUNT] = count + 1
                if np.isfinite(U[k, 0]) and np.isfinite(U[k, 1]):
                    clock[CLOCK_VA] = U[k, 0]
                    clock[CLOCK_VB] = U[k, 1]
                for j in range(out.shape[1]):
                    out[k, j] = last_row[j]
                out[k, O_REJECTED] = 0.0
                out[k, O_FAULT] = 0.0
                continue
            if count > 0 and dt > 0.0:
                block_voltages(clock, U[k], dt, inverter_rate, uu)
                uu[4] = clock[CLOCK_UA]
                uu[5] = clock[CLOCK_UB]
                uu[6] = clock[CLOCK_VA]
                uu[7] = clock[CLOCK_VB]
            else:  # one sample per step: its voltage held from the last (model.stage_voltages)
                uu[0] = clock[CLOCK_UA]
                uu[1] = clock[CLOCK_UB]
                uu[2] = U[k, 0]
                uu[3] = U[k, 1]
        nis, rejected, fault = step_state(f.x, f.P, f.x_safe, f, Z[k], R[k], uu, dt, block, count, t_state)
        watch(f.x, f.P, block.z_used, f.soc, nis, rejected, fault, dt, f.fp, f.p, f.mon, f.uw.groups)
        write_output(out[k], f.x, f.P, nis, rejected, fault, f.p, f.fp, scratch, f.mon)
        for j in range(out.shape[1]):
            last_row[j] = out[k, j]
        if (np.isfinite(U[k, 0]) and np.isfinite(U[k, 1])) or not started:
            clock[CLOCK_VA] = U[k, 0]
            clock[CLOCK_VB] = U[k, 1]
        clock[CLOCK_UA] = clock[CLOCK_VA]  # the voltage held from the step on: the last finite one
        clock[CLOCK_UB] = clock[CLOCK_VB]
        clock[CLOCK_T] = clock[CLOCK_T_LAST] = T[k]
        clock[CLOCK_SA] = clock[CLOCK_SB] = 0.0
        clock[CLOCK_COUNT] = 0


@njit(cache=True, error_model="numpy")
def run_batch_many(f, Z, R, U, T, X, PP, MON, out, block):
    """N independent filters (axles) of the same settings advanced sample by sample, as a train's
    estimator would: Z (A, N, N_CH), R (A, N, N_CH), U (A, N, 2), T (N), X (A, n), PP (A, n, n),
    MON (A, N_MON) their monitors (steps.watch); out (A, N, N_OUT). The work arrays of ``f``
    and ``block`` (steps.Block) serve the axles in turn; f's own state is unused."""
    # the caller holds every array for the call: uncounted, they cost no atomic operations (adhesion.borrowed)
    f, Z, R, U, T, X, PP, MON, out, block = borrowed((f, Z, R, U, T, X, PP, MON, out, block))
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
            nis, rejected, fault = step_state(X[a], PP[a], safe[a], f, Z[a, k], R[a, k], uu[a], dt, block, 0, 0.0)
            watch(X[a], PP[a], Z[a, k], f.soc, nis, rejected, fault, dt, f.fp, f.p, MON[a], f.uw.groups)
            write_output(out[a, k], X[a], PP[a], nis, rejected, fault, f.p, f.fp, scratch, MON[a])
