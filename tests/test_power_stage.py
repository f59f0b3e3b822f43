"""The bench's power stage as built (host.power_stage, host.drive_kernel): the averaged inverter
with non-linearities, the switching inverter, zero-current clamping, the DC link, saturation,
energy balance; and the thermal model (host.thermal)."""

from __future__ import annotations

import cmath
import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from host.drive_kernel import DEAD, LOW, UP, _edges, _leg_mode, _leg_window
from host.motor import InductionMotor
from host.motor_params import get_motor
from host.power_stage import DcLinkSpec, InverterSpec, PowerStage, SaturationSpec
from host.thermal import ThermalModel, ThermalSpec

T_S = 1e-4
U_DC = 620.0
A = cmath.exp(2j * math.pi / 3)


def stage(inv: InverterSpec, *, dc: DcLinkSpec | None = None, sat: SaturationSpec | None = None,
          J: float | None = None, w_m: float = 0.0, T_s: float = T_S) -> PowerStage:
    dc, sat = dc or DcLinkSpec(), sat or SaturationSpec()
    p = get_motor("alonge2014")
    if J is not None:
        p = p.with_changes(J=J)
    m = InductionMotor(p, T_s)
    m.reset(w_m=w_m)
    return PowerStage(m, T_s, U_DC, p.psi_R_rated, inv, dc, sat)


def sine_duties(k: int, f: float, amp: float, T_s: float = T_S) -> list[float]:
    th = 2 * math.pi * f * k * T_s
    return [0.5 + amp * math.cos(th - x * 2 * math.pi / 3) for x in range(3)]


def phases(i: complex) -> tuple[float, float, float]:
    return i.real, (i * A.conjugate()).real, (i * A).real


# -- averaged inverter with non-linearities --------------------------------------------------
def test_dead_time_error_is_the_analytic_square_wave_away_from_zero_current():
    """u_avg - u_ideal = -(2/3) V_dc t_d f sum_x a_x sign(i_x) whenever no phase current is near
    zero (the averaged model: exactly; the switching model: within 0.5 %)."""
    t_d = 2e-6
    V_dt = U_DC * t_d / T_S
    for model, tol in (("averaged", 1e-9), ("switching", 5e-3)):
        ps = stage(InverterSpec(model=model, dead_time=t_d), J=1e3, w_m=0.0)
        m = ps.motor
        worst, n = 0.0, 0
        for k in range(3000):
            d = sine_duties(k, 5.0, 0.1)
            i0 = m.i_s
            ps.step(*d, 1, 0.0, 0.0)
            u_ideal = 2 / 3 * U_DC * (d[0] + A * d[1] + A * A * d[2])
            i_x = phases(i0)
            i_x1 = phases(m.i_s)
            if k > 1000 and min(abs(x) for x in i_x) > 0.3 and all(
                    (a > 0) == (b > 0) for a, b in zip(i_x, i_x1, strict=True)):
                e_ref = -2 / 3 * V_dt * sum(math.copysign(1.0, x) * a for x, a in zip(i_x, (1, A, A * A),
                                                                                      strict=True))
                worst = max(worst, abs((ps.u_avg - u_ideal) - e_ref) / abs(e_ref))
                n += 1
        assert n > 500
        assert worst < tol, (model, worst)


def test_clamping_at_zero_current_then_conduction_beyond_the_dead_time_window():
    """Standstill, no flux, a DC command across phase a against b and c: below the dead-time
    window (d_a - d_b < 2 t_d f) the currents stay exactly zero, the dead time deciding the
    voltage; above it a DC current flows, I = (2/3)(d_a - d_b - 2 t_d f) V_dc / R_s."""
    t_d = 2e-6
    tdf = t_d / T_S
    p = get_motor("alonge2014")
    for dd, expect_zero in ((0.5 * 2 * tdf, True), (0.9 * 2 * tdf, True), (3.0 * 2 * tdf, False)):
        ps = stage(InverterSpec(dead_time=t_d), J=1e3)
        for _ in range(20000):      # 2 s: many rotor time constants
            ps.step(0.5 + 2 * dd / 3, 0.5 - dd / 3, 0.5 - dd / 3, 1, 0.0, 0.0)
        i = ps.motor.i_s
        if expect_zero:
            assert i == 0j and ps.stk == 7
            assert abs(ps.u_avg) < 1e-9          # the phases float at the back-EMF: zero
        else:
            I = 2 / 3 * (dd - 2 * tdf) * U_DC / p.R_s
            assert i.real == pytest.approx(I, rel=1e-6) and abs(i.imag) < 1e-9 * I


def test_device_drops_give_the_conduction_losses():
    """A DC current I through phase a (and back through b, c): the inverter's loss is
    P = sum_x (v_x |i_x| + r_on i_x^2) with v_x the drop of the device that conducts for the
    duty's share: d v_on + (1-d) v_d for a positive current, d v_d + (1-d) v_on for a negative."""
    v_on, v_d, r_on = 1.5, 1.2, 0.05
    ps = stage(InverterSpec(v_on=v_on, v_on_diode=v_d, r_on=r_on), J=1e3)
    d_a, d_b = 0.53, 0.485
    for _ in range(30000):
        ps.step(d_a, d_b, d_b, 1, 0.0, 0.0)
    E0 = ps.acc
    for _ in range(1000):
        ps.step(d_a, d_b, d_b, 1, 0.0, 0.0)
    P_inv = (ps.acc[1] - E0[1]) / (1000 * T_S)
    I = ps.motor.i_s.real
    assert I > 1.0
    P_ref = (d_a * v_on + (1 - d_a) * v_d) * I + r_on * I * I + 2 * (
        (d_b * v_d + (1 - d_b) * v_on) * I / 2 + r_on * (I / 2) ** 2)
    assert P_inv == pytest.approx(P_ref, rel=1e-6)


def test_min_pulse_drops_short_pulses():
    """A duty whose on or off time is shorter than min_pulse is 0 or 1: no switching."""
    ps = stage(InverterSpec(min_pulse=4e-6))      # 4 % of the period
    ps.step(0.03, 0.5, 0.97, 1, 0.0, 0.0)
    assert ps.u_avg == pytest.approx(2 / 3 * U_DC * (0.0 + A * 0.5 + A * A * 1.0), abs=1e-9)


# -- the switching inverter --------------------------------------------------------------------
def test_gate_pattern_is_centre_aligned_with_dead_time_on_every_turn_on():
    T_c, t_d = 1e-4, 2e-6
    d = 0.3
    t1, t2, t3, t4 = _edges(d, T_c, t_d)
    assert (t1, t3) == pytest.approx((0.35e-4, 0.65e-4))
    assert (t2 - t1, t4 - t3) == pytest.approx((t_d, t_d))
    modes = [_leg_mode(t, d, t1, t2, t3, t4, 1) for t in (0.0, t1 + 1e-7, t2 + 1e-7, t3 + 1e-7, t4 + 1e-7)]
    assert modes == [LOW, DEAD, UP, DEAD, LOW]
    assert _leg_mode(5e-5, d, t1, t2, t3, t4, 0) == DEAD       # gates off: the diodes alone
    assert _leg_window(UP, 1.5, 1.2) == (1.0, -1.5, 1.0, 1.2)


@pytest.mark.parametrize("t_d", [0.0, 2e-6])
def test_switching_against_averaged_same_fundamental_current_and_mean_torque(t_d):
    """The same duty sequence (an open-loop 20 Hz drive at 0.9 of synchronous speed, the speed
    held by a large inertia) gives the same fundamental current and mean torque within 1 %."""
    f, amp = 20.0, 0.12
    w_m = 0.9 * 2 * math.pi * f / 2
    out = {}
    for model in ("averaged", "switching"):
        ps = stage(InverterSpec(model=model, dead_time=t_d), J=1e3, w_m=w_m)
        m = ps.motor
        n0, n1 = 5000, 10000             # settle 0.5 s, then 10 electrical periods
        i_f, T_e = 0j, 0.0
        for k in range(n1):
            ps.step(*sine_duties(k, f, amp), 1, 0.0, 0.0)
            if k >= n0:
                i_f += m.i_s * cmath.exp(-2j * math.pi * f * (k + 1) * T_S)
                T_e += m.T_e
        out[model] = (i_f / (n1 - n0), T_e / (n1 - n0))
    (ia, Ta), (isw, Tsw) = out["averaged"], out["switching"]
    assert abs(isw - ia) < 0.01 * abs(ia)
    assert Tsw == pytest.approx(Ta, rel=0.01)
    assert abs(Ta) > 0.5


def _current_within_period(ps: PowerStage, d: list[float], n: int = 50) -> np.ndarray:
    """The stator current at n instants across the period from now (state unchanged)."""
    out = []
    saved = ps.adc_delay
    for j in range(n):
        ps.adc_delay = (j + 0.5) * T_S / n
        out.append(ps.current_at_adc(*d, 1, 0.0, 0.0))
    ps.adc_delay = saved
    return np.array(out)


def test_the_sampled_current_is_the_period_average_within_the_ripple_bound():
    """Sampled at the carrier's valley (the middle of the zero vector), the current is the
    mean of its ripple: within a tenth of the ripple's peak-to-peak of the period average."""
    ps = stage(InverterSpec(model="switching", dead_time=2e-6), J=1e3, w_m=0.9 * math.pi * 20)
    for k in range(5000):
        ps.step(*sine_duties(k, 20.0, 0.3), 1, 0.0, 0.0)
    worst = 0.0
    for k in range(5000, 5200):
        d = sine_duties(k, 20.0, 0.3)
        i_t = _current_within_period(ps, d)
        i_k = ps.motor.i_s
        ps.step(*d, 1, 0.0, 0.0)
        # the period's mean against the samples at both ends (the fundamental moves over it)
        mean = i_t.mean()
        ripple = max(np.ptp(i_t.real), np.ptp(i_t.imag))
        err = abs(0.5 * (i_k + ps.motor.i_s) - mean)
        worst = max(worst, err / ripple)
        assert ripple > 0.01
    assert worst < 0.1


def _ref_rhs(p, u: complex):
    """An independent right-hand side: the inverse-Gamma model written from DESIGN.md sec. 3."""
    def f(t, y):
        i = complex(y[0], y[1])
        psi = complex(y[2], y[3])
        w = p.p * y[4]
        di = -(p.R_s + p.R_R) / p.L_sigma * i + (p.R_R / p.L_M - 1j * w) * psi / p.L_sigma + u / p.L_sigma
        dpsi = p.R_R * i - (p.R_R / p.L_M - 1j * w) * psi
        T_e = 1.5 * p.p * (psi.conjugate() * i).imag
        return [di.real, di.imag, dpsi.real, dpsi.imag, (T_e - p.F * y[4]) / p.J]
    return f


def test_integration_over_the_switching_intervals_is_exact():
    """One carrier period with dead time and no current zero crossing, against solve_ivp
    (DOP853, rtol 1e-12) over each interval between switching instants with the phase voltages
    the gates and the current signs give: within 1e-9 relative (the issue asks 1e-6)."""
    p = get_motor("alonge2014")
    t_d = 2e-6
    ps = stage(InverterSpec(model="switching", dead_time=t_d), w_m=60.0)
    m = ps.motor
    m.reset(i_s=3.0 + 1.2j, psi_R=0.4 + 0.9j, w_m=60.0)
    ps._st[8] = 0
    d = [0.71, 0.38, 0.22]
    y = np.array([m.i_s.real, m.i_s.imag, m.psi_R.real, m.psi_R.imag, m.w_m])
    edges = [_edges(x, T_S, t_d) for x in d]
    times = sorted({0.0, T_S, *[e for ed in edges for e in ed]})
    for t0, t1 in itertools.pairwise(times):
        if t1 - t0 <= 0:
            continue
        tm = 0.5 * (t0 + t1)
        i = complex(y[0], y[1])
        u_pole = []
        for x, ed in enumerate(edges):
            mode = _leg_mode(tm, d[x], *ed, 1)
            ix = phases(i)[x]
            u_pole.append(U_DC if mode == UP or (mode == DEAD and ix < 0) else 0.0)
        u = 2 / 3 * (u_pole[0] + A * u_pole[1] + A * A * u_pole[2])
        y = solve_ivp(_ref_rhs(p, u), (t0, t1), y, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    ps.step(*d, 1, 0.0, 0.0)
    got = np.array([m.i_s.real, m.i_s.imag, m.psi_R.real, m.psi_R.imag, m.w_m])
    assert ps.stk == 0           # no zero crossing in this period (the premise)
    rel = np.abs(got - y) / np.maximum(np.abs(y), 1e-3)
    assert rel.max() < 1e-9, rel


def test_adc_delay_samples_inside_the_next_period():
    """With an ADC delay the current is the one at t_k + delay under the period's own duties."""
    ps = stage(InverterSpec(model="switching", dead_time=2e-6, adc_delay=3e-6), J=1e3, w_m=30.0)
    for k in range(2000):
        ps.step(*sine_duties(k, 20.0, 0.3), 1, 0.0, 0.0)
    d = sine_duties(2000, 20.0, 0.3)
    i_delayed = ps.current_at_adc(*d, 1, 0.0, 0.0)
    i_now = ps.motor.i_s
    ref = stage(InverterSpec(model="switching", dead_time=2e-6), J=1e3, w_m=30.0, T_s=T_S)
    ref.motor.reset(i_now, ps.motor.psi_R, ps.motor.w_m, ps.motor.theta_m)
    ref._st[:] = ps._st
    ref.adc_delay = 3e-6
    assert ref.current_at_adc(*d, 1, 0.0, 0.0) == i_delayed
    assert abs(i_delayed - i_now) > 1e-4                # the ripple moved it
    assert ps.motor.i_s == i_now                        # the state is not touched


# -- DC link, saturation, energy -------------------------------------------------------------
def test_dc_link_sags_by_the_source_resistance_drop():
    """Steady state with a finite DC link: v = u_src - R_src i_dc, i_dc = P_dc / v."""
    R_src = 0.5
    ps = stage(InverterSpec(), dc=DcLinkSpec(capacitance=1e-3, r_source=R_src), J=1e3)
    for _ in range(30000):
        ps.step(0.56, 0.47, 0.47, 1, 0.0, 0.0)
    E0 = ps.acc[0]
    for _ in range(100):
        ps.step(0.56, 0.47, 0.47, 1, 0.0, 0.0)
    i_dc = (ps.acc[0] - E0) / (100 * T_S) / ps.v
    assert i_dc > 0.1          # 1.5 R_s I^2 = 132 W at 620 V
    assert ps.v == pytest.approx(U_DC - R_src * i_dc, rel=1e-6)


def test_saturated_no_load_flux_lies_on_the_saturation_curve():
    """A DC magnetising current i: the steady flux solves psi = L_M(psi) i, with L_M(psi_rated)
    the motor set's L_M and L_M(0) = L_M0_ratio times it."""
    p = get_motor("alonge2014")
    sat = SaturationSpec(enabled=True, L_M0_ratio=1.25, S=7.0)
    assert sat.L_M(p.L_M, p.psi_R_rated, p.psi_R_rated) == pytest.approx(p.L_M)
    assert sat.L_M(p.L_M, 0.0, p.psi_R_rated) == pytest.approx(1.25 * p.L_M)
    for dd in (0.03, 0.07, 0.11):     # i = (2/3) dd V_dc / R_s: 0.8, 1.8, 2.9 A
        ps = stage(InverterSpec(), sat=sat, J=1e3)
        for _ in range(20000):
            ps.step(0.5 + 2 * dd / 3, 0.5 - dd / 3, 0.5 - dd / 3, 1, 0.0, 0.0)
        i = ps.motor.i_s.real
        psi = abs(ps.motor.psi_R)
        assert psi == pytest.approx(sat.L_M(p.L_M, psi, p.psi_R_rated) * i, rel=1e-6)
    assert psi > p.psi_R_rated          # the last one is beyond rated flux: saturated


@pytest.mark.parametrize("model", ["averaged", "switching"])
def test_energy_balance_with_inverter_and_copper_losses(model):
    """Start-up of a loaded drive (open-loop V/f ramp, a 1.5 N m load): the energy drawn from
    the DC link equals inverter losses + stator and rotor copper losses + mechanical output +
    the change of magnetic energy (saturated), within 1e-3."""
    ps = stage(InverterSpec(model=model, dead_time=2e-6, v_on=1.5, v_on_diode=1.2, r_on=0.05,
                            min_pulse=1e-6),
               dc=DcLinkSpec(capacitance=1e-3, r_source=0.5), sat=SaturationSpec(enabled=True))
    E_mag0 = ps.stored_energy() - 0.5e-3 * ps.v ** 2
    th = 0.0
    for k in range(6000):
        f = min(25.0, 5.0 + 50.0 * k * T_S)
        th += 2 * math.pi * f * T_S
        amp = 0.03 + 0.14 * f / 25.0
        d = [0.5 + amp * math.cos(th - x * 2 * math.pi / 3) for x in range(3)]
        ps.step(*d, 1, 1.5 if k > 2000 else 0.0, 0.0)
    E_dc, E_inv, E_cus, E_cur, E_mech, _ = ps.acc
    E_mag = ps.stored_energy() - 0.5e-3 * ps.v ** 2 - E_mag0
    assert E_inv > 0.01 * E_dc and E_cus > 0 and E_cur > 0 and E_mech > 0
    assert E_dc == pytest.approx(E_inv + E_cus + E_cur + E_mech + E_mag, rel=1e-3)


def test_bad_values_name_the_key():
    with pytest.raises(ValueError, match="dead_time"):
        InverterSpec(dead_time=-1e-6).check(1e4)
    with pytest.raises(ValueError, match="dead_time"):
        InverterSpec(dead_time=6e-5).check(1e4)
    with pytest.raises(ValueError, match="f_pwm"):
        InverterSpec(f_pwm=15e3).check(1e4)
    with pytest.raises(ValueError, match="model"):
        InverterSpec(model="ideal").check(1e4)
    with pytest.raises(ValueError, match="r_source"):
        DcLinkSpec(capacitance=1e-3).check(1e-4)
    assert InverterSpec(f_pwm=20e3).check(1e4) == 20e3


# -- thermal -----------------------------------------------------------------------------------
def test_thermal_steady_state_and_time_constant_are_the_analytic_ones():
    spec = ThermalSpec(enabled=True, T_ambient=25.0, R_th_stator=0.5, C_th_stator=2400.0)
    th = ThermalModel(spec)
    P = 160.0
    tau = spec.R_th_stator * spec.C_th_stator
    for _ in range(round(tau / 10.0)):
        th.step(10.0, P, 0.0)
    assert th.T_stator == pytest.approx(20.0 + (25.0 + P * 0.5 - 20.0) * (1 - math.exp(-1)), rel=1e-9)
    for _ in range(round(20 * tau / 10.0)):
        th.step(10.0, P, 50.0)
    assert (th.T_stator, th.T_rotor) == pytest.approx(th.steady_state(P, 50.0), rel=1e-9)
    assert th.T_stator == pytest.approx(25.0 + P * 0.5)
    f_s, _f_r = th.factors
    assert f_s == pytest.approx(1 + 3.93e-3 * (th.T_stator - 20.0))


def test_bench_resistances_follow_the_winding_temperature():
    """On the bench: a motor warm at start runs with R_s(T) and R_R(T), (T2)."""
    from host.bench import Bench, BenchConfig
    p = get_motor("alonge2014")
    cfg = BenchConfig(motor=p, T_s=T_S, thermal=ThermalSpec(enabled=True, T_stator_init=70.0,
                                                             T_rotor_init=80.0))
    b = Bench(cfg)
    assert b.motor.params.R_s == pytest.approx(p.R_s * (1 + 3.93e-3 * 50.0))
    assert b.motor.params.R_R == pytest.approx(p.R_R * (1 + 3.93e-3 * 60.0))
    for _ in range(200):            # 20 ms, two thermal updates: cools towards 20 degC
        b.advance(0.5, 0.5, 0.5, 1, 0.0)
    assert b.thermal.T_stator < 70.0 and b.motor.params.R_s < p.R_s * (1 + 3.93e-3 * 50.0)


@pytest.mark.parametrize("model", ["averaged", "switching"])
def test_every_period_is_integrated_whole_through_clamping_events(model):
    """A low-amplitude drive whose currents clamp at zero over and over: the shaft angle (speed
    held by a huge inertia) still advances by w_m T_s every sample, so no part of a period is lost
    to the event handling; and phases do clamp."""
    ps = stage(InverterSpec(model=model, dead_time=2e-6, v_on=1.5, v_on_diode=1.2), J=1e9, w_m=20.0)
    m = ps.motor
    clamped = 0
    for k in range(2000):
        th0, w0 = m.theta_m, m.w_m
        ps.step(*sine_duties(k, 15.0, 0.03), 1, 0.0, 0.0)
        assert m.theta_m - th0 == pytest.approx(0.5 * (w0 + m.w_m) * T_S, rel=1e-9)
        clamped += ps.stk != 0
    assert clamped > 100
