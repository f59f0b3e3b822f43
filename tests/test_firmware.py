"""Tests of the target firmware model (firmware_model/): modulation, PI, encoder speed,
current-model flux observer, FOC + state machine in closed loop with the plant, runtime
parameters and board profiles.

The plant (host/) is used only to generate true trajectories and sensor readings; the
firmware never sees it except through ADC counts and the encoder register.
"""

from __future__ import annotations

import cmath
import math
import random

import pytest

from firmware_model.app import (
    FLUXING,
    OFF,
    RUN,
    SAFE,
    TARGET_PARAMS,
    TargetApplication,
    TargetConfig,
)
from firmware_model.boards import BOARDS, get_board
from firmware_model.estimators.current_model import CurrentModelObserver
from firmware_model.foc import FocConfig
from firmware_model.machine_model import MotorModel
from firmware_model.modulation import duties_to_voltage, svpwm_duties
from firmware_model.pi import PIController
from firmware_model.speed_sensor import EncoderSpeed
from host.encoder import QuadratureEncoder
from host.inverter import AveragedInverter
from host.motor import InductionMotor
from host.motor_params import MotorParams, get_motor
from host.sensors import AdcSpec, DcLinkSensor, HallCurrentSensor

TWO_PI = 2.0 * math.pi
SQRT3 = math.sqrt(3.0)


def firmware_model_of(mp: MotorParams, **factors: float) -> MotorModel:
    """The firmware's MotorModel with the plant's parameters, optionally detuned by factors."""
    m = MotorModel(mp.R_s, mp.L_sigma, mp.L_M, mp.R_R, mp.p, mp.J, mp.F)
    return m.with_changes(**{k: getattr(m, k) * f for k, f in factors.items()})


# =========================================================================================
# Space-vector modulation
# =========================================================================================

U_DC_VALUES = (24.0, 300.0, 560.0, 800.0)
ANGLES = [TWO_PI * n / 97 for n in range(97)] + [math.pi / 6 * n for n in range(12)]
FRACTIONS = (0.0, 1e-6, 0.1, 0.37, 0.5, 0.8, 0.99, 0.999999, 1.0)   # of u_dc/sqrt(3)


@pytest.mark.parametrize("u_dc", U_DC_VALUES)
def test_svpwm_reproduces_the_voltage_in_the_linear_range(u_dc):
    # Tolerance 1e-12 of u_dc/sqrt(3): the duties are a few float operations away from the
    # exact inverse Clarke transform, so only rounding (~1e-16 relative) remains; any
    # wrong coefficient or a clipped duty inside the linear range is >> 1e-12.
    u_lin = u_dc / SQRT3
    worst = 0.0
    for frac in FRACTIONS:
        for th in ANGLES:
            u = frac * u_lin * cmath.exp(1j * th)
            d = svpwm_duties(u.real, u.imag, u_dc)
            assert all(0.0 <= x <= 1.0 for x in d), (frac, th, d)
            # min-max zero sequence: the duties are centred in the period
            assert max(d) + min(d) == pytest.approx(1.0, abs=1e-12)
            worst = max(worst, abs(duties_to_voltage(*d, u_dc) - u) / u_lin)
    assert worst < 1e-12


def test_svpwm_linear_range_reaches_u_dc_over_sqrt3():
    # At |u| = u_dc/sqrt(3) and the angles between two active vectors (30 deg + k 60 deg)
    # the line voltage amplitude equals u_dc: one duty is 1 and another 0 (to rounding),
    # i.e. the whole DC link is used, which plain sine PWM (limit u_dc/2) does not do.
    u_dc = 560.0
    for k in range(6):
        u = u_dc / SQRT3 * cmath.exp(1j * (math.pi / 6 + k * math.pi / 3))
        d = svpwm_duties(u.real, u.imag, u_dc)
        assert max(d) == pytest.approx(1.0, abs=1e-12)
        assert min(d) == pytest.approx(0.0, abs=1e-12)


def test_svpwm_zero_vector_gives_half_duties():
    for u_dc in U_DC_VALUES:
        assert svpwm_duties(0.0, 0.0, u_dc) == (0.5, 0.5, 0.5)


def line_voltage_amplitude(u: complex) -> float:
    """Largest line-to-line voltage the vector u needs: sqrt(3) |u| max_k |cos(arg u + 30 deg
    + k 120 deg)| (independent of the modulator's phase arithmetic)."""
    th = cmath.phase(u)
    return SQRT3 * abs(u) * max(abs(math.cos(th + math.pi / 6 + k * TWO_PI / 3)) for k in range(3))


@pytest.mark.parametrize("frac", [1.01, 1.1, 1.1547, 1.2, 1.5, 3.0, 100.0])
def test_svpwm_beyond_the_linear_range(frac):
    # Between the inscribed circle (u_dc/sqrt(3)) and the hexagon (2/3 u_dc at the active
    # vectors) the min-max modulator is still exact (1e-12 as above); outside the hexagon
    # the line voltage needs more than u_dc: the highest duty clips at 1, the lowest at 0,
    # and the applied vector lies on the hexagon.
    u_dc = 560.0
    n_clipped = 0
    for th in ANGLES:
        u = frac * u_dc / SQRT3 * cmath.exp(1j * th)
        d = svpwm_duties(u.real, u.imag, u_dc)
        assert all(0.0 <= x <= 1.0 for x in d), (frac, th, d)
        u_out = duties_to_voltage(*d, u_dc)
        need = line_voltage_amplitude(u)
        if need <= u_dc * (1 - 1e-9):
            assert abs(u_out - u) < 1e-12 * u_dc
        elif need > u_dc * (1 + 1e-9):
            n_clipped += 1
            assert max(d) == 1.0 and min(d) == 0.0
            assert line_voltage_amplitude(u_out) == pytest.approx(u_dc, rel=1e-12)
            assert u_dc / SQRT3 * (1 - 1e-12) <= abs(u_out) <= 2.0 / 3.0 * u_dc * (1 + 1e-12)
            assert abs(u_out) < abs(u)
    assert n_clipped > 0


def test_duties_to_voltage_matches_the_bench_inverter():
    # The firmware's reconstruction of the applied voltage must be the plant's averaged
    # inverter (same Clarke transform); 1e-12 relative = rounding only.
    rng = random.Random(3)
    inv = AveragedInverter(560.0)
    for _ in range(200):
        d = (rng.random(), rng.random(), rng.random())
        assert abs(duties_to_voltage(*d, 560.0) - inv.voltage(*d)) < 1e-12 * 560.0


# =========================================================================================
# PI controller
# =========================================================================================


def run_first_order_plant(pi: PIController, r_of_t, n: int, K: float = 2.0, tau: float = 0.05,
                          d: float = 0.3):
    """Discrete (exact ZOH) plant tau y' = -y + K (u + d): returns the y and u sequences.
    The constant input disturbance d makes a pure P controller miss the setpoint."""
    a = math.exp(-pi.T_s / tau)
    y = 0.0
    ys, us = [], []
    for k in range(n):
        u = pi.step(r_of_t(k * pi.T_s) - y)
        ys.append(y)
        us.append(u)
        y = a * y + (1.0 - a) * K * (u + d)
    return ys, us


def test_pi_integral_action_reaches_the_setpoint():
    # k_p = 2, k_i = 40 (closed-loop time constant ~25 ms): after 2 s (80 time constants)
    # the error is at rounding level; 1e-9 leaves a wide margin. A pure P controller with
    # the same plant keeps an error of (r - K d)/(1 + K k_p) = 0.08: the test can tell.
    T_s = 1e-3
    pi = PIController(2.0, 40.0, T_s, -10.0, 10.0)
    ys, _ = run_first_order_plant(pi, lambda t: 1.0, 2000)
    assert abs(ys[-1] - 1.0) < 1e-9
    p_only = PIController(2.0, 0.0, T_s, -10.0, 10.0)
    ys, _ = run_first_order_plant(p_only, lambda t: 1.0, 2000)
    assert abs(ys[-1] - 1.0) > 0.05


def test_pi_unsaturated_is_proportional_plus_integral():
    # Inside the limits u_k = k_p e_k + k_i T_s sum(e) + ff, with the sum over the samples
    # before k or up to k (either discretization is fine): tolerance one sample's
    # integral increment (k_i T_s |e|) plus rounding.
    pi = PIController(1.5, 20.0, 1e-3, -100.0, 100.0)
    rng = random.Random(5)
    s = 0.0
    for _ in range(500):
        e = rng.uniform(-1, 1)
        ff = rng.uniform(-2, 2)
        u = pi.step(e, ff)
        lo = 1.5 * e + ff + 20.0 * 1e-3 * min(s, s + e)
        hi = 1.5 * e + ff + 20.0 * 1e-3 * max(s, s + e)
        assert lo - 1e-12 <= u <= hi + 1e-12
        s += e


def test_pi_output_respects_limits():
    rng = random.Random(7)
    pi = PIController(3.0, 300.0, 1e-4, -2.0, 5.0)
    for k in range(20000):
        e = rng.gauss(0.0, 10.0) + (50.0 if (k // 2000) % 2 else -50.0)
        u = pi.step(e, rng.uniform(-20.0, 20.0))
        assert -2.0 <= u <= 5.0
    # Limits changed at run time (the FOC does this every sample) are respected at once.
    pi.u_min, pi.u_max = -0.5, 0.5
    assert -0.5 <= pi.step(1e6) <= 0.5
    assert -0.5 <= pi.step(-1e6) <= 0.5


def _time_to_leave_saturation(pi: PIController) -> tuple[float, float]:
    """Closed loop with an unreachable setpoint for 2 s, then a reachable one; returns
    (time from the sign change of the error to the first unsaturated output, integrator
    at the end of the saturation)."""
    T_s = pi.T_s
    a = math.exp(-T_s / 0.05)
    y = 0.0
    k_change = round(2.0 / T_s)
    I_end = None
    for k in range(round(8.0 / T_s)):
        r = 5.0 if k < k_change else 0.5      # plant can reach at most K u_max = 2
        e = r - y
        if k == k_change:
            I_end = pi.I
        u = pi.step(e)
        if k >= k_change and e < 0.0 and u < pi.u_max:
            return (k - k_change) * T_s, I_end
        y = a * y + (1.0 - a) * 2.0 * u
    return math.inf, I_end


def test_pi_anti_windup_leaves_saturation_promptly():
    # After 2 s at the upper limit the back-calculating PI leaves saturation within a few
    # samples of the error changing sign (its integrator was held near u_max); a naive
    # integrator (same PI, back-calculation gain 0) wound up to ~k_i * 4 * 2 s = 80 and
    # needs seconds to unwind. Bounds: <= 5 ms (5 samples) vs >= 1 s.
    T_s = 1e-3
    aw = PIController(1.0, 10.0, T_s, -1.0, 1.0)
    t_aw, I_aw = _time_to_leave_saturation(aw)
    naive = PIController(1.0, 10.0, T_s, -1.0, 1.0)
    naive.k_t = 0.0
    t_naive, I_naive = _time_to_leave_saturation(naive)
    assert t_aw <= 5e-3
    assert I_aw <= 1.0 + 1e-6           # never wound beyond what the limit lets through
    assert t_naive >= 1.0
    assert I_naive > 50.0               # the comparison really is against a wound-up integrator


# =========================================================================================
# Encoder speed
# =========================================================================================

LINES = 2048


def run_encoder(w: float, T_s: float, bits: int, c0: int, t_end: float):
    """Shaft at constant speed w starting in the middle of unwrapped count c0; returns
    (EncoderSpeed, resolution q, raw registers, [(true angle - start, w_m, w_raw, theta_m)])."""
    enc = QuadratureEncoder(LINES, bits)
    cpr = enc.counts_per_rev
    sp = EncoderSpeed(LINES, bits, T_s)          # default 2 ms window, 2 ms filter
    th0 = (c0 + 0.37) * TWO_PI / cpr
    raws, out = [], []
    for k in range(round(t_end / T_s)):
        th = th0 + w * k * T_s
        raw = enc.count(th)
        raws.append(raw)
        sp.step(raw)
        out.append((th - th0, sp.w_m, sp.w_raw, sp.theta_m))
    q = TWO_PI / (4 * LINES * sp.n_window * T_s)
    return sp, q, raws, out


def _check_speed(w, T_s, sp, q, out, t_settle=0.03):
    # After the window has filled and the 2 ms filter has forgotten its zero start
    # (30 ms = window + 14 tau: 150 rad/s * e^-14 = 1e-4 rad/s), every raw window speed
    # and every filtered speed is within the M-method resolution q of the true speed:
    # the window count difference is floor(x_k) - floor(x_{k-n}), within one count of the
    # true n w T_s / count, and the filter output is a convex mix of those raw values.
    k0 = round(t_settle / T_s)
    err_f = max(abs(o[1] - w) for o in out[k0:])
    err_r = max(abs(o[2] - w) for o in out[sp.n_window:])
    assert err_r <= q * (1 + 1e-9), (err_r, q)
    assert err_f <= q * (1 + 1e-9), (err_f, q)
    # The mean of the raw speed telescopes: its error is at most q n_window / N.
    raw = [o[2] for o in out[k0:]]
    assert abs(sum(raw) / len(raw) - w) <= q * sp.n_window / len(raw) * 2 + 1e-9
    # The angle (relative to the first sample) is within one count of the true angle.
    k_rad = TWO_PI / (4 * LINES)
    assert max(abs(o[3] - o[0]) for o in out) < k_rad * (1 + 1e-9)


@pytest.mark.parametrize("board", ["DS1103", "DS1104"])
@pytest.mark.parametrize("w", [0.5, 3.7, 50.0, 157.3, -2.2, -20.0, -150.0])
def test_encoder_speed_converges_within_resolution(board, w):
    T_s = BOARDS[board].T_s
    sp, q, _, out = run_encoder(w, T_s, 24, 1000, 0.3)
    assert sp.n_window == round(2e-3 / T_s)
    assert q == pytest.approx(TWO_PI / (4 * LINES * 2e-3))      # 0.38 rad/s at both rates
    _check_speed(w, T_s, sp, q, out)


@pytest.mark.parametrize("bits", [24, 16])
@pytest.mark.parametrize("w", [150.0, -150.0, 7.0, -7.0])
def test_encoder_speed_has_no_spike_at_counter_wrap(bits, w):
    # Start the register 0.1 s worth of counts before its wrap (up through 2^bits - 1 -> 0
    # for w > 0, down through 0 -> 2^bits - 1 for w < 0), after the filter has settled.
    T_s = 1e-4
    cpr = 4 * LINES
    dc = round(abs(w) * 0.1 * cpr / TWO_PI)
    c0 = (1 << bits) - dc if w > 0 else dc
    sp, q, raws, out = run_encoder(w, T_s, bits, c0, 0.5)
    jumps = [k for k in range(1, len(raws)) if abs(raws[k] - raws[k - 1]) >= 1 << (bits - 1)]
    assert jumps, "the run did not cross the counter wrap"
    assert jumps[0] * T_s > 0.03                  # the wrap happens after settling
    _check_speed(w, T_s, sp, q, out)


# =========================================================================================
# Current-model flux observer
# =========================================================================================


def run_current_model(model: MotorModel, direction: float = 1.0, theta_offset: float = 0.0,
                      T_L: float = 0.0, t_end: float = 1.0, t_check: float = 0.2) -> float:
    """Open-loop V/f start of the alonge2014 motor (0 -> 50 Hz in 0.4 s, 20 V boost + 6.4
    V/Hz; load T_L from 0.6 s), the observer fed with the true currents, voltage, speed and
    shaft angle (+ a constant offset, like an encoder zeroed at power-up). Returns the
    largest |psi_hat - psi_true| / |psi_true| from t_check on."""
    mp = get_motor("alonge2014")
    T_s = 1e-4
    mot = InductionMotor(mp, T_s)
    obs = CurrentModelObserver(model, T_s)
    phase = 0.0
    worst = 0.0
    for k in range(round(t_end / T_s)):
        t = k * T_s
        f = 50.0 * min(1.0, t / 0.4)
        w_s = direction * TWO_PI * f
        U = 20.0 + 300.0 * f / 50.0
        i = mot.i_s
        u = U * cmath.exp(1j * (phase + 0.5 * w_s * T_s))
        obs.step(i.real, i.imag, u.real, u.imag, mot.w_m, mot.theta_m + theta_offset)
        if t >= t_check:
            psi_hat = complex(obs.psi_alpha, obs.psi_beta)
            worst = max(worst, abs(psi_hat - mot.psi_R) / abs(mot.psi_R))
        assert obs.w_m_hat == mot.w_m           # the current model passes the measured speed
        phase += w_s * T_s
        mot.step(u, T_L if t >= 0.6 else 0.0)
    assert abs(mot.w_m) > 140.0                 # the V/f start did pull the motor up to speed
    return worst


@pytest.mark.parametrize(("direction", "theta_offset", "T_L"),
                         [(1.0, 0.0, 0.0), (1.0, 1.234, 2.0), (-1.0, 0.0, -2.0)])
def test_current_model_tracks_the_true_flux(direction, theta_offset, T_L):
    # Tolerance 1 % of |psi|: with the exact parameters the only errors are the sampling of
    # the current at t_k while the ZOH voltage makes it ripple within the sample (~0.1 %
    # here); a missing pole-pair factor, a wrong rotation sign or a wrong gain is >> 1 %.
    # From 0.2 s on (|psi| > 0.3 Wb); both plant and observer start de-energized, so there
    # is no initial-condition transient to wait for.
    mp = get_motor("alonge2014")
    assert run_current_model(firmware_model_of(mp), direction, theta_offset, T_L) < 0.01


def test_current_model_depends_on_the_rotor_resistance():
    # With R_R x1.5 the rotor time constant is wrong: the flux is misestimated whenever
    # there is slip (acceleration, load). Observed ~16 % vs ~0.1 % tuned; bounds 5 % and
    # 10x the tuned error leave margin both ways.
    mp = get_motor("alonge2014")
    tuned = run_current_model(firmware_model_of(mp), T_L=2.0)
    detuned = run_current_model(firmware_model_of(mp, R_R=1.5), T_L=2.0)
    assert tuned < 0.01
    assert detuned > 0.05
    assert detuned > 10.0 * tuned


# =========================================================================================
# Closed loop: TargetApplication (FOC on the encoder) + plant, no bus
# =========================================================================================

_SQRT3_2 = SQRT3 / 2.0


class ClosedLoop:
    """The target's task and the plant in a plain loop with the one-period computation
    delay: the duties computed from the samples of t_k are applied over [t_k+1, t_k+2]."""

    def __init__(self, motor: str = "alonge2014", board: str = "DS1103", u_dc: float = 560.0,
                 **cfg_kw) -> None:
        self.mp = mp = get_motor(motor)
        b = BOARDS[board]
        self.T_s = b.T_s
        self.app = TargetApplication(TargetConfig(board=b, model=firmware_model_of(mp),
                                                  feedback=cfg_kw.pop("feedback", "encoder"),
                                                  **cfg_kw))
        adc = AdcSpec(16, -10.0, 10.0)
        self.sensor_a = HallCurrentSensor(1.0, adc=adc)
        self.sensor_b = HallCurrentSensor(1.0, adc=adc)
        self.vdc = DcLinkSensor(0.01, adc=adc)
        self.encoder = QuadratureEncoder(2048, b.encoder_counter_bits)
        self.inverter = AveragedInverter(u_dc)
        self.motor = InductionMotor(mp, self.T_s)
        self.active = (0.5, 0.5, 0.5, 0)      # duties in force over the coming period
        self.k = 0
        self.T_L = 0.0                        # active load torque on the shaft, N m
        self.log: list[tuple] = []

    def run(self, t: float) -> None:
        app, mot, inv = self.app, self.motor, self.inverter
        sa, sb, sv, enc = self.sensor_a, self.sensor_b, self.vdc, self.encoder
        log = self.log
        for _ in range(round(t / self.T_s)):
            i = mot.i_s
            psi_true = abs(mot.psi_R)
            w_true = mot.w_m
            app.step(sa.measure(i.real), sb.measure(-0.5 * i.real + _SQRT3_2 * i.imag),
                     enc.count(mot.theta_m), 0, sv.measure(inv.u_dc))
            obs = app.flux_observer
            log.append((self.k, app.state, app.enable, app.d_a, app.d_b, app.d_c, w_true,
                        psi_true, math.hypot(obs.psi_alpha, obs.psi_beta)))
            d_a, d_b, d_c, en = self.active
            if en:
                mot.step(inv.voltage(d_a, d_b, d_c), self.T_L)
            else:
                mot.step_open(self.T_L)
            self.active = (app.d_a, app.d_b, app.d_c, app.enable)
            self.k += 1


@pytest.fixture(scope="module")
def speed_run():
    """RUN at 50 rad/s, 1 Wb from standstill for 1.75 s, then mode OFF for 20 ms."""
    cl = ClosedLoop()
    assert cl.app.state == OFF
    cl.app.set_reference(2, 50.0, 1.0, 0.0)
    cl.run(1.75)
    foc = cl.app.foc
    before_off = {n: getattr(foc, n).I for n in ("pi_d", "pi_q", "pi_psi", "pi_w")}
    cl.app.set_reference(0, 50.0, 1.0, 0.0)
    n_run = len(cl.log)
    cl.run(0.02)
    return cl, n_run, before_off


def test_closed_loop_state_sequence(speed_run):
    cl, n_run, _ = speed_run
    states = [r[1] for r in cl.log[:n_run]]
    assert states[0] == FLUXING                      # OFF -> FLUXING at the first sample
    k_run = states.index(RUN)
    assert set(states[:k_run]) == {FLUXING}
    assert set(states[k_run:]) == {RUN}              # no chatter back to FLUXING
    # The flux (1 Wb, 30 rad/s flux loop, current limit 6 A) is ready after ~30 ms, so the
    # minimum fluxing time (0.5 s) is what ends FLUXING: within one sample of it.
    fluxing_time = cl.app.cfg.fluxing_time
    assert fluxing_time <= k_run * cl.T_s <= fluxing_time + cl.T_s + 1e-12
    assert cl.log[k_run][8] >= cl.app.cfg.flux_ready * 1.0
    assert all(r[2] == 1 for r in cl.log[:n_run])    # PWM on while FLUXING / RUN


def test_closed_loop_flux_and_speed(speed_run):
    cl, n_run, _ = speed_run
    log = cl.log[:n_run]
    k_run = [r[1] for r in log].index(RUN)
    # During FLUXING the speed loop is open (torque reference 0): the shaft stays put.
    assert max(abs(r[6]) for r in log[:k_run]) < 0.5
    # True (plant) flux at 1 Wb within 2 % at the end of fluxing and throughout the last
    # 0.5 s; the observer has the exact parameters, so only the flux loop's regulation
    # and the 1-Wb reference matter (2 % is the brief's tolerance; observed ~0.01 %).
    assert abs(log[k_run][7] - 1.0) < 0.02
    tail = log[-round(0.5 / cl.T_s):]
    assert max(abs(r[7] - 1.0) for r in tail) < 0.02
    # Speed: settles to 50 +- 0.5 rad/s (about one encoder resolution, 0.38 rad/s) within
    # 1.0 s of RUN and stays there until the end (0.25 s more). Observed ~0.22 s.
    bad = [r[0] for r in log[k_run:] if abs(r[6] - 50.0) > 0.5]
    assert bad, "the speed never left the band: the step did not happen"
    t_settle = (bad[-1] + 1 - k_run) * cl.T_s
    assert t_settle <= 1.0, t_settle
    assert (n_run - k_run) * cl.T_s - t_settle >= 0.2   # in the band for at least 0.2 s


def test_mode_off_disables_pwm_and_resets_controllers(speed_run):
    cl, n_run, before_off = speed_run
    # The integrators held something before OFF (magnetizing current, friction torque),
    # so the reset is observable.
    assert abs(before_off["pi_psi"]) > 1.0 and abs(before_off["pi_w"]) > 0.01
    for r in cl.log[n_run:]:
        assert r[1] == OFF
        assert r[2] == 0
        assert (r[3], r[4], r[5]) == (0.5, 0.5, 0.5)
    foc = cl.app.foc
    for pi in (foc.pi_d, foc.pi_q, foc.pi_psi, foc.pi_w):
        assert pi.I == 0.0
    assert foc.i_d_ref == foc.i_q_ref == foc.T_e_ref == 0.0
    assert cl.app.u_next == 0j                # estimators are told no voltage is applied
    assert cl.motor.i_s == 0j                 # and the plant coasts with the gates off


def test_closed_loop_steady_state_under_load_matches_the_model():
    # 2 N m load from 0.1 s into RUN, steady state after 0.6 s more. With exact parameters
    # and the decoupling feed-forward, the current PIs' integrators hold only the resistive
    # drop (R_s + R_R) i (the feed-forward supplies -omega_s L_sigma i_q - a22 |psi| and
    # omega_s L_sigma i_d + omega |psi|), and the torque reference equals the plant's torque
    # (i_q = T / (1.5 p |psi|)). Observed errors < 0.3 %; tolerance 1 %. A wrong sign or a
    # missing term in the feed-forward, or a k_T without p, moves these by >> 10 %: the
    # integrators would hide it from the speed and flux checks above.
    cl = ClosedLoop(fluxing_time=0.2)
    cl.app.set_reference(2, 50.0, 1.0, 0.0)
    cl.run(0.3)
    assert cl.app.state == RUN
    cl.T_L = 2.0
    cl.run(0.6)
    foc, mp, mot = cl.app.foc, cl.mp, cl.motor
    tail = cl.log[-round(0.1 / cl.T_s):]
    assert max(abs(r[6] - 50.0) for r in tail) < 0.5
    assert max(abs(r[7] - 1.0) for r in tail) < 0.02
    R = mp.R_s + mp.R_R
    assert foc.pi_d.I == pytest.approx(R * foc.i_d, rel=0.01)
    assert foc.pi_q.I == pytest.approx(R * foc.i_q, rel=0.01)
    assert foc.T_e_ref == pytest.approx(mot.T_e, rel=0.01)
    assert mot.T_e == pytest.approx(2.0 + mp.F * mot.w_m, rel=0.01)
    assert foc.i_d == pytest.approx(1.0 / mp.L_M, rel=0.01)       # magnetizing current


def test_fluxing_ends_only_when_the_flux_is_ready():
    # With a minimum fluxing time of 10 ms, shorter than the ~30 ms the flux needs to reach
    # 0.9 Wb, RUN starts at the first sample whose estimated flux is >= 0.9 psi_ref.
    cl = ClosedLoop(fluxing_time=0.01)
    cl.app.set_reference(2, 50.0, 1.0, 0.0)
    cl.run(0.1)
    states = [r[1] for r in cl.log]
    k_run = states.index(RUN)
    assert k_run * cl.T_s > 0.015
    assert cl.log[k_run][8] >= 0.9
    assert all(r[8] < 0.9 for r in cl.log[:k_run])
    # and with a current limit that cannot make 0.9 Wb (1.5 A * L_M = 0.72 Wb) it never runs
    cl = ClosedLoop(foc=FocConfig(i_max=1.5), fluxing_time=0.01)
    cl.app.set_reference(2, 50.0, 1.0, 0.0)
    cl.run(0.4)
    assert {r[1] for r in cl.log} == {FLUXING}
    assert 0.6 < cl.log[-1][7] < 0.75


def test_safe_state_latches_until_reset_fault():
    cl = ClosedLoop()
    cl.app.set_reference(2, 50.0, 1.0, 0.0)
    cl.run(0.05)
    assert cl.app.state == FLUXING and cl.app.enable == 1
    cl.app.safe_state(5)
    assert cl.app.state == SAFE and cl.app.enable == 0 and cl.app.fault == 5
    assert (cl.app.d_a, cl.app.d_b, cl.app.d_c) == (0.5, 0.5, 0.5)
    foc = cl.app.foc
    assert all(pi.I == 0.0 for pi in (foc.pi_d, foc.pi_q, foc.pi_psi, foc.pi_w))
    n = len(cl.log)
    cl.run(0.02)                                   # mode is still RUN: stays SAFE
    cl.app.set_reference(0, 0.0, 0.0, 0.0)
    cl.run(0.005)                                  # OFF does not unlatch either
    cl.app.set_reference(2, 50.0, 1.0, 0.0)
    cl.run(0.02)
    for r in cl.log[n:]:
        assert r[1] == SAFE and r[2] == 0 and (r[3], r[4], r[5]) == (0.5, 0.5, 0.5)
    assert cl.app.fault == 5
    cl.app.reset_fault()
    assert cl.app.state == OFF and cl.app.fault == 0
    cl.run(cl.T_s)
    assert cl.app.state == FLUXING and cl.app.enable == 1


# =========================================================================================
# Runtime parameters
# =========================================================================================


def make_app(**kw) -> TargetApplication:
    return TargetApplication(TargetConfig(board=BOARDS["DS1103"],
                                          model=firmware_model_of(get_motor("alonge2014")), **kw))


def test_set_param_changes_the_estimators_model_only():
    """est.* detunes the estimator plug-ins; the controller's own flux observer (the sensored
    drive's orientation) and its tuning keep the model compiled at start-up."""
    app = make_app(estimators=("current_model",))
    est = app.estimators[0]
    nominal = app.model
    assert app.set_param("est.R_s", 20.0) is True
    assert est.model.R_s == 20.0
    assert app.model is nominal and app.flux_observer.model is nominal
    e_before = est.e
    assert app.set_param("est.R_R", 2.0 * nominal.R_R) is True   # the estimator's pole moves
    assert est.e == pytest.approx(math.exp(-est.model.a22 * app.T_s), rel=1e-15)
    assert est.e < e_before
    assert app.flux_observer.e == e_before                 # the controller's observer did not move
    assert app.set_param("ctrl.speed_kp", 0.5) is True and app.foc.pi_w.k_p == 0.5
    assert app.set_param("ctrl.speed_ki", 7.0) is True and app.foc.pi_w.k_i == 7.0


@pytest.mark.parametrize("pid", ["motor.R_s", "inverter.u_dc", "fault.ia_gain", "est.J", "ctrl", "", "16"])
def test_set_param_unknown_id_is_refused(pid):
    assert pid not in TARGET_PARAMS
    app = make_app()
    model = app.model
    assert app.set_param(pid, 1.0) is False
    assert app.model is model


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("pid", sorted(TARGET_PARAMS))
def test_set_param_non_finite_is_refused(pid, value):
    app = make_app(estimators=("current_model",))
    model, kp, ki = app.model, app.foc.pi_w.k_p, app.foc.pi_w.k_i
    assert app.set_param(pid, value) is False
    assert app.model is model and app.flux_observer.model is model
    assert app.estimators[0].model == model
    assert (app.foc.pi_w.k_p, app.foc.pi_w.k_i) == (kp, ki)


@pytest.mark.parametrize(("pid", "value"), [("est.L_M", 0.0), ("est.R_R", -1.0), ("est.R_s", -5.0),
                                            ("est.L_sigma", 0.0)])
def test_set_param_refuses_non_physical_model_values(pid, value):
    # A float32 Param_Value of 0 or < 0 is a legal CAN frame; the target must not crash
    # (TargetNode.handle only catches FrameDecodeError) nor run with a negative resistance.
    app = make_app(estimators=("current_model",))
    model = app.model
    assert app.set_param(pid, value) is False
    assert app.model is model


def test_speed_gain_change_keeps_anti_windup():
    # PIController documents k_t = k_i/k_p, "so the integrator never winds up beyond what
    # the limits let through": in saturation I -> u_max. With k_p lowered from 0.336 to 0.05
    # and the stale k_t = 15 1/s, I -> u_max + (k_i/k_t - k_p) e = 6 + 0.29 * 50 = 20 N m.
    app = make_app()
    assert app.set_param("ctrl.speed_kp", 0.05) is True
    pi = app.foc.pi_w
    for _ in range(20000):                       # 2 s at a 50 rad/s speed error
        pi.step(50.0)
    assert pi.I <= pi.u_max + 1e-6


# =========================================================================================
# Boards and configuration
# =========================================================================================


def test_board_profiles():
    b3, b4 = BOARDS["DS1103"], BOARDS["DS1104"]
    assert (b3.f_s, b3.f_pwm) == (10_000.0, 10_000.0) and b3.T_s == pytest.approx(1e-4)
    assert (b4.f_s, b4.f_pwm) == (4_000.0, 4_000.0) and b4.T_s == pytest.approx(2.5e-4)
    for b in (b3, b4):
        assert b.adc.lsb == 20.0 / 65536
        assert b.adc.volts(0) == 0.0
        assert b.adc.volts(32767) == pytest.approx(10.0 - 20.0 / 65536)
        assert b.adc.volts(-32768) == -10.0
        assert b.encoder_counter_bits == 24
        # the firmware's ADC model and the bench's ADC agree code for code
        assert b.adc.lsb == AdcSpec(16, -10.0, 10.0).lsb
        assert get_board(b.name) is b


def test_get_board_unknown_names_the_known_boards():
    with pytest.raises(KeyError) as exc:
        get_board("X")
    msg = str(exc.value)
    assert "'X'" in msg and "DS1103" in msg and "DS1104" in msg


def test_feedback_must_be_a_running_estimator():
    with pytest.raises(ValueError, match="'eckf' is neither 'encoder' nor a running estimator"):
        make_app(feedback="eckf")
    # the internal flux observer does not count: it must be listed to be a feedback source
    with pytest.raises(ValueError, match="'current_model' is neither"):
        make_app(feedback="current_model")
    with pytest.raises(ValueError, match=r"'hgo' is neither .*current_model"):
        make_app(estimators=("current_model",), feedback="hgo")
    app = make_app(estimators=("current_model",), feedback="current_model")
    assert app.fb is app.estimators[0]
    assert app.telemetry_slots() == ("current_model",)
    with pytest.raises(ValueError, match=r"unknown estimator 'nonexistent'; known: .*current_model"):
        make_app(estimators=("nonexistent",))
