"""Sensors of the rig: incremental encoders (A/B quadrature), speed from counts, the Hall clamp.

The simulator samples these inside its compiled loop; the functions here are the same
models for recordings and for the rig path (``services.sources``): a quadrature decoder
for A/B channels sampled by a DAQ (thesis 3.4, Figure 3-13), the count of an encoder, the
speed differenced over a window, the generator current seen through the clamp.
"""

from __future__ import annotations

import math

import numpy as np


class QuadratureError(ValueError):
    """The A/B channels cannot be decoded (sampled too slowly, or not two-level signals)."""


# position within one pulse cycle for each (A, B) level pair; forward rotation walks 0, 1, 2, 3
# with A leading B by a quarter cycle: (1,0) -> (1,1) -> (0,1) -> (0,0)
_PHASE_OF_AB = np.array([3, 2, 0, 1])  # index = 2 A + B


def quadrature_signals(angle, pulses_per_rev: int):
    """Channels A and B (booleans) of an incremental encoder at shaft angles ``angle`` [rad].

    A is high for the first half of each pulse cycle, B lags A by a quarter cycle.
    """
    cycles = np.asarray(angle, dtype=float) * pulses_per_rev / (2.0 * math.pi)
    quarter = np.floor(4.0 * (cycles - np.floor(cycles))).astype(np.int64) % 4
    a = (quarter == 0) | (quarter == 1)
    b = (quarter == 1) | (quarter == 2)
    return a, b


def decode_quadrature(a, b, threshold: float = 0.5, initial_count: int = 0):
    """Count quadrature edges (x4 decoding, direction included) from sampled A/B channels.

    a, b : array_like
        The two channels, booleans or analogue levels (volts) compared with ``threshold``.
    threshold : float
        Level between low and high for analogue input. [V]
    initial_count : int
        Count at the first sample. [quarter pulses]

    Returns an int64 array of counts in quarter pulses (4 per pulse; 4 * 1024 a revolution
    for the rig's encoders): position = 2 pi count / (4 pulses_per_rev). Raises
    :class:`QuadratureError` naming the first sample where both channels changed at once,
    i.e. the channels were sampled slower than four samples a pulse and the direction is lost.
    """
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape or a.ndim != 1:
        raise QuadratureError(f"A and B must be 1-D arrays of one length, got shapes {a.shape} and {b.shape}")
    if a.size == 0:
        return np.zeros(0, dtype=np.int64)
    if a.dtype != bool:
        if not np.all(np.isfinite(a)) or not np.all(np.isfinite(b)):
            bad = int(np.flatnonzero(~(np.isfinite(a) & np.isfinite(b)))[0])
            raise QuadratureError(f"sample {bad}: A/B level is not a number")
        a = a > threshold
        b = b > threshold
    phase = _PHASE_OF_AB[2 * a.astype(np.int64) + b.astype(np.int64)]
    step = (np.diff(phase) % 4).astype(np.int64)
    skipped = np.flatnonzero(step == 2)
    if skipped.size:
        i = int(skipped[0]) + 1
        raise QuadratureError(
            f"sample {i}: A and B both changed since sample {i - 1}; the channels are sampled too "
            "slowly to follow the pulses (need more than 4 samples per pulse, e.g. well above "
            "20 kHz for a 1024-pulse encoder at 30 pi rad/s)"
        )
    delta = np.where(step == 3, -1, step)
    counts = np.empty(a.size, dtype=np.int64)
    counts[0] = initial_count
    np.cumsum(delta, out=counts[1:])
    counts[1:] += initial_count
    return counts


def minimum_quadrature_rate(speed: float, pulses_per_rev: int) -> float:
    """Lowest A/B sampling rate [Hz] that can decode a shaft turning at ``speed`` [rad/s]:
    four samples per pulse (one per edge)."""
    return 4.0 * abs(speed) * pulses_per_rev / (2.0 * math.pi)


def encoder_count(angle, pulses_per_rev: int):
    """Whole-pulse count of an encoder at shaft angle ``angle`` [rad] (pulses_per_rev a revolution)."""
    return np.floor(np.asarray(angle, dtype=float) * pulses_per_rev / (2.0 * math.pi)).astype(np.int64)


def count_to_angle(count, pulses_per_rev: int):
    """Shaft angle [rad] of an encoder count (docs/recording.md: 2 pi count / 1024)."""
    return 2.0 * math.pi * np.asarray(count, dtype=float) / pulses_per_rev


def speed_from_counts(count, sample_period: float, window: int, pulses_per_rev: int):
    """Shaft speed [rad/s] from counts differenced over ``window`` samples.

    Early samples use the history available (the first is 0). The speed quantum is
    2 pi / (pulses_per_rev window sample_period): 0.61 rad/s for 1024 pulses over 10 ms.
    """
    c = np.asarray(count, dtype=float)
    if window < 1:
        raise ValueError(f"window must be at least one sample, got {window}")
    out = np.zeros(c.size)
    if c.size > 1:
        lag = np.minimum(np.arange(c.size), window)
        idx = np.arange(c.size)
        ok = lag > 0
        out[ok] = (c[idx[ok]] - c[idx[ok] - lag[ok]]) * 2.0 * math.pi / (pulses_per_rev * lag[ok] * sample_period)
    return out


def hall_clamp_reading(current, gain_error: float = 0.0, offset: float = 0.0, noise=0.0):
    """What the clamp reports for a current [A]: I (1 + gain_error) + offset + noise [A].

    The rig's clamp is specified as 1 % of reading +- 2 mA: the simulator draws gain_error and
    offset once per run within those bounds and adds white noise of half the offset bound.
    """
    return np.asarray(current, dtype=float) * (1.0 + gain_error) + offset + noise
