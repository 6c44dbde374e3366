import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from adhesion.sensors import (
    QuadratureError,
    count_to_angle,
    decode_quadrature,
    encoder_count,
    minimum_quadrature_rate,
    quadrature_signals,
    speed_from_counts,
)

PPR = 1024


def shaft(speed, rate, duration, start=0.3):
    t = np.arange(0, duration, 1 / rate)
    return start + speed * t


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_decoder_follows_the_shaft_both_ways(direction):
    # 30 pi rad/s: 15 360 pulses/s; sampled at 200 kHz (13 samples a pulse)
    angle = shaft(direction * 30 * math.pi, 200_000, 0.05)
    a, b = quadrature_signals(angle, PPR)
    counts = decode_quadrature(a, b)
    expected = np.floor(angle * 4 * PPR / (2 * math.pi))
    assert_allclose(counts - counts[0], expected - expected[0], atol=1)
    assert np.sign(counts[-1] - counts[0]) == direction
    assert abs(counts[-1] - counts[0]) == pytest.approx(abs(angle[-1] - angle[0]) * 4 * PPR / (2 * math.pi), abs=1)


def test_decoder_reverses_with_the_shaft():
    t = np.arange(0, 0.2, 1 / 100_000)
    angle = 0.02 * np.sin(2 * math.pi * 5 * t)  # back and forth over about 13 pulses
    a, b = quadrature_signals(angle, PPR)
    counts = decode_quadrature(a, b)
    expected = np.floor(angle * 4 * PPR / (2 * math.pi))
    assert_allclose(counts - counts[0], expected - expected[0], atol=1)
    assert counts.max() - counts.min() >= 25  # 2 x 0.02 rad x 4096 / (2 pi) quarter pulses


def test_decoder_reads_analogue_levels():
    angle = shaft(10.0, 100_000, 0.01)
    a, b = quadrature_signals(angle, PPR)
    volts_a, volts_b = 5.0 * a + 0.1, 5.0 * b + 0.1
    assert np.array_equal(decode_quadrature(volts_a, volts_b, threshold=2.5), decode_quadrature(a, b))


def test_sampled_too_slowly_is_an_error():
    speed = 30 * math.pi
    needed = minimum_quadrature_rate(speed, PPR)
    assert needed == pytest.approx(4 * 15 * 1024)  # 61 kHz of edges at 30 pi rad/s
    angle = shaft(speed, 10_000, 0.01)  # the estimator's rate is far too slow for A/B
    a, b = quadrature_signals(angle, PPR)
    with pytest.raises(QuadratureError, match=r"sample \d+: A and B both changed .* too slowly"):
        decode_quadrature(a, b)


def test_decoder_input_checks():
    with pytest.raises(QuadratureError, match="one length"):
        decode_quadrature(np.zeros(3, bool), np.zeros(4, bool))
    with pytest.raises(QuadratureError, match="sample 1: A/B level is not a number"):
        decode_quadrature(np.array([0.0, np.nan]), np.array([0.0, 0.0]))


def test_counts_angle_and_speed_quantum():
    assert encoder_count(2 * math.pi, PPR) == PPR
    assert count_to_angle(512, PPR) == pytest.approx(math.pi)
    dt, window = 1e-4, 100
    counts = encoder_count(shaft(20 * math.pi / 3, 10_000, 0.5), PPR)
    w = speed_from_counts(counts, dt, window, PPR)
    quantum = 2 * math.pi / (PPR * window * dt)
    assert quantum == pytest.approx(0.6136, rel=1e-3)  # RIG.md: 0.61 rad/s over 10 ms
    assert np.all(np.abs(w[window:] - 20 * math.pi / 3) <= quantum)
    assert w[0] == 0.0
