"""Tests of host.sensors (ADC, Hall current, torque and DC-link sensors)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from host.sensors import AdcSpec, DcLinkSensor, HallCurrentSensor, TorqueSensor

ADC = AdcSpec(16, -10.0, 10.0)


def test_adc_quantisation_and_clipping():
    lsb = 20.0 / 65536
    assert ADC.lsb == pytest.approx(lsb)
    assert ADC.to_counts(0.0) == 0
    assert ADC.to_counts(1.0) == round(1.0 / lsb)          # 3276.8 -> 3277
    assert ADC.to_counts(0.49 * lsb) == 0
    assert ADC.to_counts(0.5 * lsb) == 1                   # halves round up
    assert ADC.to_counts(-0.5 * lsb) == 0
    assert ADC.to_counts(-0.51 * lsb) == -1
    assert ADC.to_counts(10.0) == 32767                    # +full scale clips
    assert ADC.to_counts(1e9) == 32767
    assert ADC.to_counts(-10.0) == -32768
    assert ADC.to_counts(-math.inf) == -32768
    assert ADC.counts_to_volts(32767) == pytest.approx(10.0 - lsb)
    for v in np.linspace(-9.99, 9.99, 101):
        assert abs(ADC.counts_to_volts(ADC.to_counts(v)) - v) <= 0.5 * lsb + 1e-15
    uni = AdcSpec(12, 0.0, 3.3)                            # unipolar: mid-scale is code 0
    assert uni.to_counts(1.65) == 0 and uni.to_counts(0.0) == -2048
    assert uni.to_counts(3.3) == 2047


def test_hall_gain_offset_and_inverse():
    s = HallCurrentSensor(0.5, offset_v=0.1, adc=ADC)      # 0.5 V/A: +-20 A range
    assert s.measure(2.0) == ADC.to_counts(1.1)
    assert s.value_from_counts(s.measure(2.0)) == pytest.approx(2.0, abs=ADC.lsb / 0.5)
    assert s.measure(25.0) == 32767                        # over-range clips
    with pytest.raises(ValueError):
        HallCurrentSensor(0.5, noise_std_a=0.1)            # noise needs a seeded rng


def test_noise_seeded_reproducible_and_right_std():
    """Sample std of n Gaussian draws has relative s.e. 1/sqrt(2n) = 0.35 % at
    n = 40000: 4 s.e. tolerance is 1.4 %; the mean is within 4 sigma/sqrt(n)."""
    n, std = 40_000, 0.05

    def draws(seed):
        s = HallCurrentSensor(1.0, noise_std_a=std, rng=random.Random(seed), adc=ADC)
        return np.array([s.value_from_counts(s.measure(1.0)) for _ in range(n)])

    a, b, c = draws(7), draws(7), draws(8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # quantisation adds lsb^2/12 (lsb = 0.3 mA): negligible against 50 mA
    assert a.std() == pytest.approx(std, rel=4 / math.sqrt(2 * n))
    assert abs(a.mean() - 1.0) < 4 * std / math.sqrt(n)


def test_torque_ripple_once_per_revolution():
    s = TorqueSensor(1.0, ripple_nm=0.2, adc=ADC)          # 1 V/(N m)
    theta = np.linspace(0.0, 4 * 2 * math.pi, 4 * 360, endpoint=False)
    T = np.array([s.value_from_counts(s.measure(3.0, th)) for th in theta])
    assert T.max() == pytest.approx(3.2, abs=ADC.lsb) and T.min() == pytest.approx(
        2.8, abs=ADC.lsb)
    spec = np.abs(np.fft.rfft(T - T.mean())) / (len(T) / 2)
    assert np.argmax(spec) == 4                            # 4 revolutions: harmonic 1
    assert spec[4] == pytest.approx(0.2, rel=1e-3)
    assert s.measure(3.0, 0.3) == s.measure(3.0, 0.3 + 2 * math.pi)
    s2 = TorqueSensor(1.0, ripple_nm=0.2, ripple_harmonic=2, adc=ADC)
    assert s2.measure(3.0, math.pi / 4) == ADC.to_counts(3.2)


def test_torque_and_dc_link_offsets_and_noise():
    t = TorqueSensor(0.8, offset_v=-0.2, adc=ADC)
    assert t.measure(5.0, 0.0) == ADC.to_counts(3.8)
    d = DcLinkSensor(0.01, offset_v=0.05, adc=ADC)         # 1000 V full scale
    assert d.measure(540.0) == ADC.to_counts(5.45)
    assert d.value_from_counts(d.measure(540.0)) == pytest.approx(540.0, abs=0.04)
    dn = DcLinkSensor(0.01, noise_std_v=2.0, rng=random.Random(1), adc=ADC)
    v = np.array([dn.value_from_counts(dn.measure(540.0)) for _ in range(20_000)])
    assert v.std() == pytest.approx(2.0, rel=4 / math.sqrt(2 * 20_000))
