"""Tests of host.inverter.AveragedInverter (averaged VSI, amplitude-invariant Clarke)."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from host.inverter import AveragedInverter


def test_equal_duties_give_zero_vector():
    inv = AveragedInverter(540.0)
    for d in (0.0, 0.3, 0.5, 1.0):
        assert abs(inv.voltage(d, d, d)) < 1e-12  # common mode removed


@pytest.mark.parametrize("theta", np.linspace(0.0, 2 * math.pi, 13))
def test_sinusoidal_duties_give_the_rotating_vector(theta):
    """d_x = 0.5 + m/2 cos(theta - x 2pi/3) -> u_s = m u_dc/2 exp(j theta)."""
    u_dc, mod = 540.0, 0.8
    d = [0.5 + 0.5 * mod * math.cos(theta - x * 2 * math.pi / 3) for x in range(3)]
    u = AveragedInverter(u_dc).voltage(*d)
    assert abs(u - 0.5 * mod * u_dc * cmath.exp(1j * theta)) < 1e-9


def test_against_the_clarke_definition_and_dc_link_change():
    rng = np.random.default_rng(3)
    a = cmath.exp(2j * math.pi / 3)
    inv = AveragedInverter(300.0)
    for _ in range(50):
        d = rng.uniform(0, 1, 3)
        inv.u_dc = rng.uniform(100, 700)
        ref = 2 / 3 * inv.u_dc * (d[0] + a * d[1] + a * a * d[2])
        assert abs(inv.voltage(*d) - ref) < 1e-9
    # single phase fully on: 2/3 u_dc along alpha
    inv.u_dc = 600.0
    assert inv.voltage(1.0, 0.0, 0.0) == pytest.approx(400.0 + 0j)
    assert inv.voltage(0.0, 1.0, 1.0) == pytest.approx(-400.0 + 0j)
    assert inv.u_max_linear == pytest.approx(600.0 / math.sqrt(3))


def test_clamping():
    inv = AveragedInverter(400.0, d_min=0.05, d_max=0.95)
    assert inv.voltage(1.7, -0.3, 0.5) == inv.voltage(0.95, 0.05, 0.5)
    assert inv.voltage(0.95, 0.05, 0.5) == pytest.approx(
        complex(400 * (2 * 0.95 - 0.05 - 0.5) / 3, 400 * (0.05 - 0.5) / math.sqrt(3)))
    with pytest.raises(ValueError):
        AveragedInverter(400.0, d_min=0.6, d_max=0.4)
