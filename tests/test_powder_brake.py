"""Tests of host.powder_brake and of the brake acting on the motor shaft."""

from __future__ import annotations

import cmath
import math

import pytest
from scipy.optimize import brentq

from host.motor import InductionMotor
from host.motor_params import get_motor
from host.powder_brake import PowderBrake


def step_response(t: float, tau_1: float, tau_2: float) -> float:
    """Unit step response of two lags in series (distinct time constants)."""
    return 1.0 - (tau_1 * math.exp(-t / tau_1) - tau_2 * math.exp(-t / tau_2)) / (
        tau_1 - tau_2)


def crossing(level: float, tau_1: float = 0.06, tau_2: float = 0.14) -> float:
    return brentq(lambda t: step_response(t, tau_1, tau_2) - level, 1e-12, 10.0)


def test_analytic_response_figures():
    """The defaults (60 ms coil, 140 ms torque): t10 = 49.5 ms, t63 = 210 ms
    (about tau_coil + tau_torque = 0.2 s, the mean delay), t90 = 399 ms,
    10-90 % rise 350 ms. Computed once here, asserted against the brake below."""
    assert crossing(0.1) == pytest.approx(0.04954, abs=1e-5)
    assert crossing(1 - math.exp(-1)) == pytest.approx(0.2099, abs=1e-4)
    assert crossing(0.9) - crossing(0.1) == pytest.approx(0.3498, abs=1e-4)


@pytest.mark.parametrize("T_s", [1e-4, 2.5e-4])
def test_step_response_is_the_exact_two_lag_response(T_s):
    b = PowderBrake(T_s)
    T_cmd = 5.0
    t10 = t63 = t90 = None
    for k in range(1, round(1.5 / T_s) + 1):
        T_c = b.step(T_cmd)
        t = k * T_s
        # exact ZOH discretisation: the samples are the continuous response
        assert b.T_brake == pytest.approx(T_cmd * step_response(t, 0.06, 0.14), abs=1e-12)
        assert T_c == b.T_drag + b.T_brake
        y = b.T_brake / T_cmd
        if t10 is None and y >= 0.1:
            t10 = t
        if t63 is None and y >= 1 - math.exp(-1):
            t63 = t
        if t90 is None and y >= 0.9:
            t90 = t
    # first sample at or past each level: within one sample of the analytic time
    for t_meas, level in ((t10, 0.1), (t63, 1 - math.exp(-1)), (t90, 0.9)):
        assert 0.0 <= t_meas - crossing(level) < T_s
    assert t90 - t10 == pytest.approx(0.3498, abs=T_s + 1e-4)
    # i_coil in A: 0.9 A rated at T_max = 7.5 N m, so 5 N m needs 0.6 A
    assert b.i_coil == pytest.approx(0.6, rel=1e-9)
    assert b.T_brake == pytest.approx(5.0 * step_response(1.5, 0.06, 0.14), rel=1e-12)


def test_clamping_drag_and_release():
    b = PowderBrake(1e-3)
    for _ in range(5000):
        T_c = b.step(100.0)          # clamped to T_max
    assert T_c == pytest.approx(7.5 + 0.04, rel=1e-9)
    assert b.i_coil == pytest.approx(0.9, rel=1e-9)
    for _ in range(5000):
        T_c = b.step(-3.0)           # clamped to 0: decays to the drag
        assert 0.04 <= T_c <= 7.54 + 1e-12
    assert T_c == pytest.approx(0.04, abs=1e-9)
    b.reset()
    assert b.T_c == 0.04 and b.i_coil == 0.0


def test_equal_time_constants_limit():
    tau, T_s = 0.1, 1e-3
    b = PowderBrake(T_s, tau_coil=tau, tau_torque=tau, k_T=5.0)
    assert b.i_coil_rated == pytest.approx(1.5)
    for k in range(1, 1001):
        b.step(1.0)
        t = k * T_s
        assert b.T_brake == pytest.approx(1 - (1 + t / tau) * math.exp(-t / tau), abs=1e-12)


def _coasting_motor(w0: float, T_s: float) -> InductionMotor:
    m = InductionMotor(get_motor("alonge2014"), T_s)
    m.reset(w_m=w0)  # unexcited: T_e stays 0 with u_s = 0
    return m


def test_brake_stops_a_spinning_shaft_without_chatter_and_holds_it():
    T_s = 1e-4
    m = _coasting_motor(100.0, T_s)
    b = PowderBrake(T_s)
    stopped_at = None
    for k in range(round(4.0 / T_s)):
        T_c = b.step(2.0)
        m.step(0j, 0.0, T_c)
        assert m.w_m >= 0.0                  # never reverses
        if stopped_at is None and m.w_m == 0.0:
            stopped_at, theta = k, m.theta_m
        if stopped_at is not None:
            assert m.w_m == 0.0 and m.theta_m == theta   # no creep, no restart
    # J w0 = 0.56 N m s is taken by ~2 N m after the ~0.2 s lag: stop near 0.4-0.6 s
    assert stopped_at is not None and 0.3 < stopped_at * T_s < 0.7


def test_brake_holds_a_driven_shaft_until_the_drive_exceeds_it():
    """Electrical torque at standstill below T_c: held exactly for seconds;
    command less brake torque: the shaft moves when T_c falls below T_e."""
    mp = get_motor("alonge2014")
    T_s, w_s, U = 1e-4, 2.0 * math.pi * 3.0, 30.0  # T_e ~ 1.5 N m at rest
    m = InductionMotor(mp, T_s)
    b = PowderBrake(T_s)
    for _ in range(round(1.0 / T_s)):       # brake engaged before the drive
        b.step(3.0)
    k = 0
    for k in range(round(3.0 / T_s)):       # drive on, brake at 3 N m: held
        m.step(U * cmath.exp(1j * w_s * (k + 0.5) * T_s), 0.0, b.step(3.0))
        assert m.w_m == 0.0 and m.theta_m == 0.0
    T_hold = m.T_e
    assert 1.0 < T_hold < 2.5
    broke = None
    k0 = k + 1
    for k in range(k0, k0 + round(2.0 / T_s)):
        T_c = b.step(0.5)
        m.step(U * cmath.exp(1j * w_s * (k + 0.5) * T_s), 0.0, T_c)
        if broke is None and m.w_m != 0.0:
            broke = (T_c, m.T_e)
    assert broke is not None and m.w_m > 0.0
    T_c_at_break, T_e_at_break = broke
    # breakaway in the first sample where T_e - T_L > T_c (checked at the
    # substep start, so within one sample's change of T_c, ~1e-3 N m)
    assert T_e_at_break > T_c_at_break - 2e-3
    assert T_c_at_break < T_hold + 2e-3
