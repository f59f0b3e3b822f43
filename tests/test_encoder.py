"""Tests of host.encoder.QuadratureEncoder (x4 decoding, wrapping counter)."""

from __future__ import annotations

import math

import pytest

from host.encoder import QuadratureEncoder

TWO_PI = 2 * math.pi


def at_count(n: float, cpr: int = 8192) -> float:
    """Angle in the middle of count n (away from edges)."""
    return (n + 0.5) * TWO_PI / cpr


def test_known_angles_x4():
    enc = QuadratureEncoder()
    assert enc.counts_per_rev == 8192
    assert enc.count(0.0) == 0
    assert enc.count(at_count(0)) == 0
    assert enc.count(at_count(1)) == 1
    assert enc.count(math.pi / 2) == 2048         # a quarter turn: 2048 x4 edges
    assert enc.count(at_count(8191)) == 8191
    assert enc.count(TWO_PI * 3 + at_count(5)) == 3 * 8192 + 5   # no wrap per turn
    assert QuadratureEncoder(quadrature=1).count(math.pi) == 1024  # lines only


def test_negative_rotation_and_offset():
    enc = QuadratureEncoder()
    mod = 1 << 24
    assert enc.count(-1e-9) == mod - 1                # just below zero: -1
    assert enc.count(at_count(-3)) == mod - 3
    assert enc.count(-TWO_PI) == mod - 8192
    enc0 = QuadratureEncoder(theta0=1.0)
    assert enc0.count(1.0 + at_count(7)) == 7
    assert enc0.count(1.0 - 1e-9) == mod - 1


@pytest.mark.parametrize("bits", [24, 16])
def test_wrap_around_and_delta(bits):
    enc = QuadratureEncoder(counter_bits=bits)
    mod = 1 << bits
    turns = mod // 8192                               # register spans this many turns
    c_before = enc.count(at_count(mod - 2))
    c_after = enc.count(at_count(mod + 1))
    assert c_before == mod - 2 and c_after == 1
    assert enc.count(turns * TWO_PI + at_count(3)) == 3
    d = QuadratureEncoder.counts_delta(c_after, c_before, bits)
    assert d == 3
    assert QuadratureEncoder.counts_delta(c_before, c_after, bits) == -3
    assert QuadratureEncoder.counts_delta(5, 5, bits) == 0
    # largest representable steps either way (two's complement)
    assert QuadratureEncoder.counts_delta(mod // 2 - 1, 0, bits) == mod // 2 - 1
    assert QuadratureEncoder.counts_delta(mod // 2, 0, bits) == -(mod // 2)


def test_speed_from_deltas_along_a_trajectory():
    """Counting deltas every 100 us reconstructs the unwrapped angle exactly
    (to one count) across many register wraps, forwards and backwards."""
    enc = QuadratureEncoder(counter_bits=16)
    T_s, w = 1e-4, 300.0                              # 300 rad/s: 39 counts/sample
    acc, old = 0, enc.count(0.0)
    for k in range(1, 20_001):
        theta = w * k * T_s if k <= 10_000 else w * (20_000 - k) * T_s - 0.4
        new = enc.count(theta)
        acc += QuadratureEncoder.counts_delta(new, old, 16)
        old = new
        assert acc == math.floor(theta * 8192 / TWO_PI)
    assert acc < 0


def test_angle_inverse():
    enc = QuadratureEncoder(theta0=0.2)
    assert enc.angle(2048) == pytest.approx(0.2 + math.pi / 2)
